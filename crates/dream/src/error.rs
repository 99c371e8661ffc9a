//! Errors of mask extraction, the object bank and dreaming.
//!
//! Every message says what to change: the usual reader has just run `bank create` on a new
//! recording and needs to know which threshold or which file to fix.

use std::path::PathBuf;

/// Errors from `dreamitate-dream`.
#[derive(Debug, thiserror::Error)]
pub enum DreamError {
    /// A shared-format problem (missing or unreadable PNG, bad JSON…); names the file.
    #[error(transparent)]
    Core(#[from] dreamitate_core::CoreError),
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Background subtraction found a different number of objects than labels were given.
    #[error(
        "found {found} object(s) but {expected} label(s) were given ({labels}); \
         {hint}"
    )]
    LabelCount {
        found: usize,
        expected: usize,
        labels: String,
        hint: String,
    },
    /// A pixel seed (`label@x,y`) does not lie on any found object.
    #[error("seed for '{label}' at ({x}, {y}) is not on any found object; {hint}")]
    SeedMissed {
        label: String,
        x: u32,
        y: u32,
        hint: String,
    },
    /// Background subtraction found nothing at all.
    #[error(
        "no objects found (the frame looks like the background: is it a frame of the empty \
         scene?); lower --colour-threshold (now {colour_threshold}), --depth-threshold (now \
         {depth_threshold} m) or --noise-sigmas, or --min-area-fraction (least area now \
         {min_area} px)"
    )]
    NoObjects {
        colour_threshold: f32,
        depth_threshold: f32,
        min_area: usize,
    },
    /// An object mask reaches the image border, so its crop is probably cut off.
    #[error(
        "the mask of '{label}' touches the image border (box {bbox:?}), so the object is \
         probably cut off; move it into view, or accept truncated crops explicitly (--allow-border)"
    )]
    TouchesBorder { label: String, bbox: [f32; 4] },
    #[error("the object bank is empty (no labelled crops)")]
    EmptyBank,
    #[error("label '{0}' has no crop in the object bank")]
    LabelWithoutCrop(String),
    #[error("the mask for '{0}' is empty")]
    EmptyMask(String),
    #[error("sizes differ: {0}")]
    SizeMismatch(String),
    #[error("invalid dream configuration: {0}")]
    Config(String),
    #[error("{}: invalid object bank: {message}", path.display())]
    Bank { path: PathBuf, message: String },
    #[error("{}: invalid dataset: {message}", path.display())]
    Dataset { path: PathBuf, message: String },
    #[error("invalid RLE: {0}")]
    Rle(String),
    #[error("{0}")]
    Invalid(String),
}

impl DreamError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}

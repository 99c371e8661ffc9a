//! One error type for every file and data problem in the shared formats.
//!
//! Each variant names the file involved, because the person reading the message usually has a
//! directory of hundreds of PNGs and needs to know which one is wrong.

use std::path::PathBuf;

/// Errors from reading, writing or validating the shared data formats.
#[derive(Debug, thiserror::Error)]
pub enum CoreError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: not a readable PNG image ({source})", path.display())]
    Image {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
    #[error("{}: cannot encode the animation ({source})", path.display())]
    Animation {
        path: PathBuf,
        #[source]
        source: png::EncodingError,
    },
    #[error("{}: invalid JSON ({source})", path.display())]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("{}: format version {found} is not supported (this build reads version {supported})", path.display())]
    UnsupportedVersion {
        path: PathBuf,
        /// As read: a version too large for the format's own type is still reported as is.
        found: u64,
        supported: u32,
    },
    #[error("{}: image is {found_w}x{found_h}, expected {expected_w}x{expected_h}", path.display())]
    SizeMismatch {
        path: PathBuf,
        expected_w: u32,
        expected_h: u32,
        found_w: u32,
        found_h: u32,
    },
    #[error("{}: frame is missing", path.display())]
    MissingFrame { path: PathBuf },
    #[error("{}: already exists (refusing to overwrite)", path.display())]
    AlreadyExists { path: PathBuf },
    #[error("{}: another process is writing this output (it holds {})", path.display(), lock.display())]
    Busy { path: PathBuf, lock: PathBuf },
    #[error("{}: the output would overwrite the input {}", output.display(), input.display())]
    OutputOverlapsInput { output: PathBuf, input: PathBuf },
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
    #[error("{0}")]
    Data(String),
}

/// Result with [`CoreError`].
pub type Result<T> = std::result::Result<T, CoreError>;

impl CoreError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn invalid(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::Invalid {
            path: path.into(),
            message: message.into(),
        }
    }
}

//! Errors of the embedding stage.
//!
//! Every variant says what was being computed and for which object or file, because a state
//! vector is assembled from many frames and objects and "NaN somewhere" is not actionable.

use std::path::PathBuf;

/// Errors from perception, the state φ(x), the reward and the time-contrastive network.
#[derive(Debug, thiserror::Error)]
pub enum EmbedError {
    #[error(transparent)]
    Core(#[from] dreamitate_core::CoreError),
    /// A centroid could not be computed: the mask had no pixel with a depth reading.
    #[error("object '{label}': no pixel of its mask has a valid depth reading")]
    NoDepth { label: String },
    /// Mask, depth or image sizes disagree.
    #[error("{0}")]
    Size(String),
    /// An object of the task was never observed, so there is no estimate to keep.
    #[error("object '{label}' is not observed in any frame of {what}")]
    NeverObserved { label: String, what: String },
    /// A configuration value is out of its valid range.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// Two states that are compared do not have the same layout.
    #[error("state layouts differ: {0}")]
    Layout(String),
    /// Not enough frames to draw a triplet with the configured windows.
    #[error("{0}")]
    NotEnoughData(String),
    /// The caller's progress callback stopped the training (see `train::Progress`).
    #[error("the training was stopped at step {step} of {steps}")]
    Stopped { step: usize, steps: usize },
    /// A model directory is missing a file or holds an unusable one.
    #[error("{}: {message}", path.display())]
    Model { path: PathBuf, message: String },
}

/// Result with [`EmbedError`].
pub type Result<T> = std::result::Result<T, EmbedError>;

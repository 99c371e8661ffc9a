//! Errors of the detector: each names the file or the step involved, so a failed run says what
//! to look at.

use std::path::PathBuf;

/// Everything that can go wrong while training, loading, running or evaluating a detector.
#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    #[error(transparent)]
    Core(#[from] dreamitate_core::CoreError),
    #[error("{}: not a model directory ({message})", path.display())]
    NotAModel { path: PathBuf, message: String },
    #[error("{}: invalid model config: {message}", path.display())]
    BadConfig { path: PathBuf, message: String },
    #[error("{}: weights do not match the model config ({message})", path.display())]
    BadWeights { path: PathBuf, message: String },
    #[error("{}: cannot resume: {message}", path.display())]
    Resume { path: PathBuf, message: String },
    #[error(
        "{}: the training that wrote this model stopped at step {step} of {}; finish it with \
         `detector train --resume`, or accept it as it is (--allow-incomplete)",
        path.display(),
        total_steps.map_or("an unknown number".to_string(), |t| t.to_string())
    )]
    Incomplete {
        path: PathBuf,
        step: u64,
        total_steps: Option<u64>,
    },
    #[error("training loss became {value} at step {step}; the last good checkpoint is kept")]
    NonFiniteLoss { step: u64, value: f32 },
    #[error(
        "the weight '{tensor}' became NaN or infinite by step {step} (lower the learning \
         rate); the last good checkpoint is kept"
    )]
    NonFiniteWeights { step: u64, tensor: String },
    #[error("invalid training setup: {0}")]
    Setup(String),
    #[error("sample source: {0}")]
    Source(String),
    #[error("evaluation: {0}")]
    Eval(String),
    #[error("{}: {message}", path.display())]
    Io { path: PathBuf, message: String },
}

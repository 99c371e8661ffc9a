//! One error type for everything that can be wrong with a recording.
//!
//! Every variant names the file, and where it applies the topic or message, because a real
//! recording is gigabytes of messages and the person reading the error needs to find the one
//! that is wrong.

use std::path::PathBuf;

/// Errors from reading a recording or writing the episode made from it.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The input's layout or container is broken (truncated bag, bad MCAP record, bad line).
    #[error("{}: {message}", path.display())]
    Corrupt { path: PathBuf, message: String },
    /// One message could not be decoded.
    #[error("{}: topic {topic}, message {index}: {message}", path.display())]
    Message {
        path: PathBuf,
        topic: String,
        index: usize,
        message: String,
    },
    /// An image encoding (or compressed format) this importer does not read.
    #[error("{}: topic {topic}: unsupported image encoding '{encoding}' (colour: rgb8, bgr8, rgba8, bgra8, mono8, PNG or JPEG; depth: 16UC1, mono16, 32FC1, compressedDepth PNG)", path.display())]
    UnknownEncoding {
        path: PathBuf,
        topic: String,
        encoding: String,
    },
    /// Depth that is not registered to the colour image.
    #[error("{}: depth is not registered to colour: {message}", path.display())]
    NotRegistered { path: PathBuf, message: String },
    /// The recording has no intrinsics and none were given.
    #[error("{}: no camera intrinsics: {message}", path.display())]
    MissingIntrinsics { path: PathBuf, message: String },
    /// A topic to import could not be chosen or does not exist.
    #[error("{}: {message}", path.display())]
    Topic { path: PathBuf, message: String },
    /// The input's format could not be recognised.
    #[error("{}: {message}", path.display())]
    UnknownFormat { path: PathBuf, message: String },
    /// Nothing to import after association and resampling.
    #[error("{}: no frames to import: {message}", path.display())]
    NoFrames { path: PathBuf, message: String },
    /// Options that contradict each other or the recording.
    #[error("{0}")]
    Options(String),
    /// Reading or writing the episode itself.
    #[error(transparent)]
    Episode(#[from] dreamitate_core::CoreError),
}

/// Result with [`ImportError`].
pub type Result<T> = std::result::Result<T, ImportError>;

impl ImportError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn corrupt(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::Corrupt {
            path: path.into(),
            message: message.into(),
        }
    }
}

//! One error type for the pipeline: each library's error, or what a stage found wrong.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error(transparent)]
    Core(#[from] dreamitate_core::CoreError),
    #[error(transparent)]
    Record(#[from] dreamitate_sim::record::RecordError),
    #[error(transparent)]
    Dream(#[from] dreamitate_dream::DreamError),
    #[error(transparent)]
    Detect(#[from] dreamitate_detect::DetectError),
    #[error(transparent)]
    Embed(#[from] dreamitate_embed::EmbedError),
    #[error(transparent)]
    Imitate(#[from] dreamitate_imitate::ImitateError),
    /// A stage failed; `source` says why.
    #[error("stage {stage} ({title}) failed: {source}")]
    Stage {
        stage: String,
        title: String,
        #[source]
        source: Box<PipelineError>,
    },
    /// A stage's completion marker cannot be read.
    #[error(
        "stage {stage}: its completion marker {} is unreadable ({reason}); delete it to run the \
         stage again",
        path.display()
    )]
    Marker {
        stage: String,
        path: PathBuf,
        reason: String,
    },
    /// A stage's figures that do not have the shape of its type: a `stage.json` of another
    /// build, or figures that cannot be written as JSON.
    #[error(
        "stage {stage}: its figures do not read as this build's ({reason}); delete the stage's \
         folder to run it again"
    )]
    Figures { stage: String, reason: String },
    /// A recipe file that does not parse or names something unknown.
    #[error("recipe {name}: {message}")]
    Recipe { name: String, message: String },
    /// Settings or inputs that cannot work, said in words.
    #[error("{0}")]
    Invalid(String),
    /// The caller's stop flag was set (see [`crate::artefacts::DetectorInputs::stop`]).
    #[error("stopped by the caller")]
    Stopped,
    /// A failure of a caller's own stage run through [`crate::Stages`].
    #[error("{0}")]
    Other(Box<dyn std::error::Error + Send + Sync>),
}

pub type Result<T> = std::result::Result<T, PipelineError>;

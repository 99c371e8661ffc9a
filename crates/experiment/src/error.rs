//! One error type for the experiment: each library's error, or what a job or the merge found
//! wrong, said in words.

#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    #[error(transparent)]
    Core(#[from] dreamitate_core::CoreError),
    #[error(transparent)]
    Record(#[from] dreamitate_sim::record::RecordError),
    #[error(transparent)]
    Dream(#[from] dreamitate_dream::DreamError),
    #[error(transparent)]
    Imitate(#[from] dreamitate_imitate::ImitateError),
    #[error(transparent)]
    Pipeline(#[from] dreamitate_pipeline::PipelineError),
    #[error(transparent)]
    Plot(#[from] dreamitate_plot::PlotError),
    /// Settings that cannot work, a job id the experiment does not have, or a job started
    /// before the jobs it needs finished.
    #[error("{0}")]
    Invalid(String),
}

pub type Result<T> = std::result::Result<T, ExperimentError>;

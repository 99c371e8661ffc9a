//! The paper's imitation experiments (IV.B) in simulation, as a list of independent,
//! deterministic jobs and a merge of their folders into one report.
//!
//! An experiment compares methods of perceiving the scene over learning seeds and detector
//! seeds: per method and seed, PILQR learns from one demonstration, and the training rollouts'
//! success per iteration and the final controller's success on held-out starts are recorded;
//! the merge gives the mean and spread over seeds as JSON, CSV, PNG plots (like the paper's
//! Figs. 7–8) and a report.
//!
//! The work splits into jobs that a cluster can run on different machines sharing the output
//! folder ([`jobs`]): one job builds what every run shares (the demonstration, the object
//! bank, the frame-wide embedding), one per detector seed builds that detector and its object
//! embedding, one per (method, detector seed, learning seed) learns and evaluates. Each job
//! writes only its own folder and a completion marker, and starts only once the jobs it needs
//! left theirs, so the jobs of one phase run in any order, at once or one by one, with the same
//! figures. [`merge`] reads the folders and writes the report; a one-machine run
//! ([`run_all`]) is the jobs in order followed by the same merge.
//!
//! This is evaluation, not a pipeline stage: the `truth` method and the perception diagnostic
//! read the simulator's ground truth, and success is the simulator's physical test. The
//! artefacts themselves are built by [`dreamitate_pipeline::artefacts`], which reads none.

pub mod config;
pub mod error;
pub mod jobs;
pub mod merge;

pub use config::{ExperimentConfig, Method, RunSettings, TrackingByPerception};
pub use error::{ExperimentError, Result};
pub use jobs::{Job, JobKind, jobs, run_all, run_job};
pub use merge::{Merged, merge};

//! The method's pipeline, from what a user records to the artefacts imitation learns from,
//! without ground truth.
//!
//! The method gets one RGB-D demonstration video, a few frames of the empty scene and of the
//! objects standing apart, the objects' names (or a click per object) and its own robot's log.
//! Every stage here reads its episodes as [`dreamitate_core::Recording`]s, the episode type
//! that has no ground truth in it, and records its simulated inputs camera-only, so a stage
//! that reached for instance images or object poses would not compile, and would find nothing
//! on disk if it tried. Ground truth is read by evaluation alone (the detector's AP, the
//! centroid error, the simulator's success tests), outside these stages.
//!
//! - [`stages`]: the resumable stage runner;
//! - [`plan`]: per-task recipes (data files in `recipes/`) and budgets;
//! - [`bank`]: the object bank from background subtraction, with its naming overlay;
//! - [`artefacts`]: the stage functions, from recording to the embeddings;
//! - [`figures`]: what each stage's `stage.json` reports, one type per stage;
//! - [`progress`]: how long work reports progress.

pub mod artefacts;
pub mod bank;
pub mod error;
pub mod figures;
pub mod plan;
pub mod progress;
pub mod stages;

pub use error::{PipelineError, Result};
pub use plan::{Recipe, TaskPlan};
pub use progress::{Progress, Silent};
pub use stages::{StageRecord, Stages, time_table};

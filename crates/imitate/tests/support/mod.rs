//! What the Block-on-Block learning tests share: a recorded demonstration and the run
//! specification of ground-truth segmentation with spatial φ and a Kalman track.

use dreamitate_embed::state::StateConfig;
use dreamitate_embed::track::{TrackerConfig, Tracking};
use dreamitate_imitate::agent::Starts;
use dreamitate_imitate::learn::LearnConfig;
use dreamitate_imitate::run::{PerceptionKind, RunSpec};
use dreamitate_sim::env::EnvConfig;
use dreamitate_sim::record::{RecordConfig, record_demo};
use dreamitate_sim::tasks::TaskKind;
use std::path::Path;

/// A run on `demo` with the segmentation's spatial φ, starts within `start_radius` drawn as
/// `starts`, and `learn`'s budget.
pub fn spec(demo: &Path, start_radius: f64, starts: Starts, learn: LearnConfig) -> RunSpec {
    RunSpec {
        task: TaskKind::BlockOnBlock,
        demo: demo.to_owned(),
        view: 0,
        fused_views: Vec::new(),
        perception: PerceptionKind::Gt,
        detector: None,
        embedding: None,
        state: StateConfig {
            appearance: false,
            tracking: Tracking::Kalman(TrackerConfig::default()),
            ..StateConfig::default()
        },
        start_radius,
        starts,
        learn,
        options: None,
        appearance_components: None,
        scene: None,
        start_xy: None,
        blob_colours: None,
    }
}

/// Records the seed-0 Block-on-Block demonstration into `dir`; it must succeed.
pub fn record(dir: &Path) {
    let s = record_demo(
        TaskKind::BlockOnBlock,
        &EnvConfig::default(),
        0,
        &RecordConfig::default(),
        dir,
        &|_, _| {},
    )
    .unwrap();
    assert_eq!(s.success, Some(true));
}

//! What an experiment compares and with which budgets: the settings every job and the merge
//! read, so that each of them, on whichever machine, derives the same job list.

use crate::error::{ExperimentError, Result};
use dreamitate_embed::track::Tracking;
use dreamitate_imitate::agent::Split;
use dreamitate_imitate::learn::LearnConfig;
use dreamitate_imitate::run::PerceptionKind;
use dreamitate_imitate::wide::LocalConfig;
use dreamitate_pipeline::TaskPlan;
use dreamitate_sim::tasks::TaskKind;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// A way of perceiving the scene, as compared in the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// The detector, the object time-contrastive embedding and 3D centroids (the paper's).
    Ours,
    /// The detector and 3D centroids, without the embedding's appearance entries (the state
    /// truth and blob have).
    OursSpatial,
    /// The frame-wide time-contrastive embedding (the paper's TCN baseline): whole frames at
    /// the object crops' scale, 100 warped views of the demonstration, the embedding reduced
    /// to its leading components as ours' appearance (`pipeline::artefacts::frame_embedding`).
    Tcn,
    /// Colour blobs and 3D centroids (the paper's colour baseline).
    Blob,
    /// Simulator segmentation and 3D centroids: a diagnostic upper bound on perception (reads
    /// ground truth: a copy of the demonstration recorded with it, and the live simulator's).
    Truth,
}

impl Method {
    pub const ALL: [Method; 5] = [
        Self::Ours,
        Self::OursSpatial,
        Self::Tcn,
        Self::Blob,
        Self::Truth,
    ];

    /// The name on the command line, in folder names and in the tables.
    pub fn name(self) -> &'static str {
        match self {
            Self::Ours => "ours",
            Self::OursSpatial => "ours-spatial",
            Self::Tcn => "tcn",
            Self::Blob => "blob",
            Self::Truth => "truth",
        }
    }

    /// Whether the method perceives through a detector (and so runs once per detector seed).
    pub fn uses_detector(self) -> bool {
        matches!(self, Self::Ours | Self::OursSpatial)
    }
}

impl std::str::FromStr for Method {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = Self::ALL.iter().map(|m| m.name()).collect();
                format!("unknown method '{s}' (one of {})", names.join(", "))
            })
    }
}

/// Success-rate targets of the issue, per task (reported next to the figures).
pub fn target(task: TaskKind) -> f64 {
    match task {
        TaskKind::BlockOnBlock => 0.95,
        TaskKind::BlockInBowl => 0.90,
        TaskKind::RingOnTower => 0.80,
    }
}

/// How φ follows objects, per perception: the command line builds one tracker per kind of
/// perception, as the detector's boxes are noisier than the segmentation's or the blobs'.
#[derive(Debug, Clone)]
pub struct TrackingByPerception {
    pub detector: Tracking,
    pub segmentation: Tracking,
    pub blob: Tracking,
}

impl TrackingByPerception {
    /// The setting of `perception`.
    pub fn of(&self, perception: PerceptionKind) -> Tracking {
        match perception {
            PerceptionKind::Detector => self.detector,
            PerceptionKind::Blob => self.blob,
            _ => self.segmentation,
        }
    }
}

/// The learner's settings of every run.
#[derive(Debug, Clone)]
pub struct RunSettings {
    /// Weight of φ's appearance entries in the cost relative to the spatial ones (ours).
    pub appearance_weight: f64,
    /// Principal components of φ's appearance entries kept in the state (ours, and the
    /// frame-wide TCN's embedding, reduced the same way; 0 keeps all).
    pub appearance_components: usize,
    /// Weight of the frame-wide TCN's embedding entries in its cost (the method `tcn`): its φ
    /// has no spatial entries, so the weight sets the imitation cost against the learner's
    /// action cost.
    pub frame_weight: f64,
    /// Detections scoring below this count as missed (ours).
    pub min_score: f32,
    /// Weight of the imitation cost's last steps relative to the others.
    pub final_weight: f64,
    /// The learner's other settings (optimiser, KL bound, initial controller, …); every run
    /// takes its iterations, rollouts, seed and `final_weight` from the experiment instead.
    pub learn: LearnConfig,
    pub tracking: TrackingByPerception,
    /// Other views of the demonstration fused with view 0 per object (a fixed rig of several
    /// cameras); empty: one camera.
    pub fused_views: Vec<usize>,
    /// Starts (training and held-out) put every object within this radius of its place in
    /// the demonstration's start (metres; the paper's 0.10).
    pub start_radius: f64,
    /// Learn local controllers over cells of the start region and evaluate the global policy
    /// distilled from them (`dreamitate_imitate::wide`) instead of one controller; `None`:
    /// one controller, as the paper.
    pub local: Option<LocalConfig>,
}

/// One experiment: the methods, the seeds, the budgets, the artefacts given as paths, and the
/// output folder every job writes under.
#[derive(Debug, Clone)]
pub struct ExperimentConfig {
    pub task: TaskKind,
    /// Methods to compare, in the order of the tables (repeats are dropped).
    pub methods: Vec<Method>,
    /// Learning seeds 0..seeds per method (and per detector).
    pub seeds: u64,
    /// Detectors trained here, seeds 0..detector_seeds; a given detector counts as one.
    pub detector_seeds: u64,
    /// PILQR iterations per run.
    pub iterations: usize,
    /// Rollouts per iteration.
    pub samples: usize,
    /// Held-out starts the final controller of every run is evaluated on.
    pub eval_starts: usize,
    pub split: Split,
    /// Given artefacts; `None` builds them under `out/artefacts`.
    pub demo: Option<PathBuf>,
    pub detector: Option<PathBuf>,
    pub embedding: Option<PathBuf>,
    pub frame_embedding: Option<PathBuf>,
    /// How the artefacts built here are made (detector seed 0; each detector job sets its own).
    pub plan: TaskPlan,
    pub runs: RunSettings,
    /// The folder every job writes under, and the merge reads.
    pub out: PathBuf,
}

impl ExperimentConfig {
    /// Refuses settings that leave nothing to run.
    pub fn validate(&self) -> Result<()> {
        if self.seeds == 0
            || self.iterations == 0
            || self.eval_starts == 0
            || self.methods.is_empty()
        {
            return Err(ExperimentError::Invalid(
                "--seeds, --iterations, --eval-starts and --methods must not be zero or empty"
                    .into(),
            ));
        }
        if self.needs_detector() && self.detector.is_none() && self.detector_seeds == 0 {
            return Err(ExperimentError::Invalid(
                "--detector-seeds must be at least 1 for a method that uses the detector (or give \
                 --detector)"
                    .into(),
            ));
        }
        if !(self.runs.start_radius.is_finite()
            && self.runs.start_radius > 0.0
            && self.runs.start_radius <= dreamitate_sim::tasks::MAX_START_RADIUS)
        {
            return Err(ExperimentError::Invalid(format!(
                "--start-radius must be within (0, {}] metres, got {}",
                dreamitate_sim::tasks::MAX_START_RADIUS,
                self.runs.start_radius
            )));
        }
        if let Some(l) = &self.runs.local {
            l.validate()
                .map_err(|e| ExperimentError::Invalid(e.to_string()))?;
        }
        if self.plan.task() != self.task {
            return Err(ExperimentError::Invalid(format!(
                "the plan is for {}, the experiment for {}",
                self.plan.task(),
                self.task
            )));
        }
        Ok(())
    }

    /// The methods in table order, each once.
    pub fn methods(&self) -> Vec<Method> {
        let mut seen = Vec::new();
        for &m in &self.methods {
            if !seen.contains(&m) {
                seen.push(m);
            }
        }
        seen
    }

    /// Whether any method needs the detector (and its embedding, for ours).
    pub fn needs_detector(&self) -> bool {
        self.methods.iter().any(|m| m.uses_detector())
    }

    /// The detector seeds of the detector methods' runs: `None` alone for a given detector.
    pub fn detector_instances(&self) -> Vec<Option<u64>> {
        if !self.needs_detector() {
            Vec::new()
        } else if self.detector.is_some() {
            vec![None]
        } else {
            (0..self.detector_seeds).map(Some).collect()
        }
    }
}

//! The learner's state x_t: the arm's proprioception followed by the object-centric φ(x_t).
//!
//! Layout (paper III.D, plus what PILQR's initial controller needs):
//! `[tcp x, y, z, yaw, Δx, Δy, Δz, Δyaw, joints…, φ…]`. The paper's state is joint angles,
//! end-effector position and φ; the tool yaw and the per-step change of the tool pose are
//! added because [`dreamitate_pilqr::LinearGaussianController::init_lqr`] expects the
//! controlled positions in the first dU entries and their velocities in the next dU (GPS's
//! convention), and our actions are changes of exactly those four quantities.

use crate::error::{ImitateError, Result};
use crate::perceive::ObjectSource;
use crate::robot::{ArmState, View};
use dreamitate_embed::model::Embedding;
use dreamitate_embed::perception::{ObjectObservation, best_of};
use dreamitate_embed::state::{
    AppearanceEncoder, CentroidSource, ObjectEstimate, State, StateBuilder, StateConfig,
    frame_state,
};
use dreamitate_embed::track::{CentroidTrack, TrackStatus, TrackerConfig};
use dreamitate_sim::world::wrap_angle;
use nalgebra::DVector;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Entries before the joints: tool position and yaw, then their change since the last step.
pub const POSE_DIMS: usize = 8;

/// Where each part of x_t lives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateLayout {
    pub n_joints: usize,
    /// Kind of each φ entry (`appearance`, `spatial`), in order, for per-kind reward weights.
    pub phi_kinds: Vec<String>,
}

impl StateLayout {
    pub fn dim(&self) -> usize {
        POSE_DIMS + self.n_joints + self.phi_kinds.len()
    }

    /// Index of the first φ entry.
    pub fn phi_start(&self) -> usize {
        POSE_DIMS + self.n_joints
    }

    /// x_t from proprioception, the previous tool pose (`None` at the first step: at rest) and φ.
    pub fn assemble(
        &self,
        arm: &ArmState,
        prev: Option<[f64; 4]>,
        phi: &[f64],
    ) -> Result<DVector<f64>> {
        if arm.joints.len() != self.n_joints || phi.len() != self.phi_kinds.len() {
            return Err(ImitateError::Config(format!(
                "state layout expects {} joints and {} φ entries, got {} and {}",
                self.n_joints,
                self.phi_kinds.len(),
                arm.joints.len(),
                phi.len()
            )));
        }
        let pose = tool_pose(arm);
        let vel = prev.map_or([0.0; 4], |p| {
            [
                pose[0] - p[0],
                pose[1] - p[1],
                pose[2] - p[2],
                wrap_angle(pose[3] - p[3]),
            ]
        });
        let x = DVector::from_iterator(
            self.dim(),
            pose.into_iter()
                .chain(vel)
                .chain(arm.joints.iter().copied())
                .chain(phi.iter().copied()),
        );
        if x.iter().all(|v| v.is_finite()) {
            Ok(x)
        } else {
            Err(ImitateError::Config("non-finite state".into()))
        }
    }
}

/// `[x, y, z, yaw]` of the tool.
pub fn tool_pose(arm: &ArmState) -> [f64; 4] {
    let p = arm.ee_position;
    [p[0], p[1], p[2], arm.ee_yaw]
}

/// What bridges a missed detection.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Tracking {
    /// The paper's rule: keep the last estimate.
    HoldLast,
    /// Constant-velocity Kalman filter on each centroid.
    Kalman(TrackerConfig),
}

/// Settings of φ: which objects, which parts, how gaps are bridged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PhiConfig {
    /// Task objects in task order (the first is the anchor).
    pub labels: Vec<String>,
    pub state: StateConfig,
    pub tracking: Tracking,
    /// The frame-wide baseline: φ is the encoder's embedding of the whole frame, with no
    /// objects, masks or centroids (the paper's TCN comparison).
    #[serde(default)]
    pub frame_wide: bool,
}

impl PhiConfig {
    /// φ of centroids alone (no appearance), Kalman-tracked: the state the imitation tests
    /// and diagnostics use with a perception that has no appearance encoder.
    pub fn spatial_only(labels: Vec<String>, tracker: TrackerConfig) -> Self {
        Self {
            labels,
            state: StateConfig {
                appearance: false,
                ..StateConfig::default()
            },
            tracking: Tracking::Kalman(tracker),
            frame_wide: false,
        }
    }
}

/// φ's measurement model: the configuration and the appearance encoder, shared by rollouts.
#[derive(Clone)]
pub struct PhiModel {
    config: PhiConfig,
    encoder: Option<Arc<Embedding>>,
}

/// φ of one frame and how each object's centroid was obtained (`state.missing` also flags a
/// carried-over appearance).
#[derive(Debug, Clone, PartialEq)]
pub struct PhiFrame {
    pub state: State,
    pub status: Vec<TrackStatus>,
    /// Per object: how this frame's centroid was measured, `None` where it was not or the
    /// track rejected the measurement (the track's `status` then says whether it coasts or
    /// holds).
    pub sources: Vec<Option<CentroidSource>>,
}

/// Per-episode memory of φ: one track and the last appearance per object.
#[derive(Debug, Clone)]
pub struct PhiTracker {
    tracks: Vec<CentroidTrack>,
    last_centroid: Vec<Option<[f64; 3]>>,
    /// How each object's last accepted centroid was measured (what a bridged centroid rests
    /// on, as embed's own state keeps it).
    last_source: Vec<Option<CentroidSource>>,
    gaps: Vec<usize>,
    appearance: Vec<Option<Vec<f32>>>,
    /// Whether each object has been measured at least once this episode.
    acquired: Vec<bool>,
}

impl PhiModel {
    /// Checks the configuration (appearance and the frame-wide baseline need an encoder; see
    /// [`StateBuilder::new`]).
    pub fn new(config: PhiConfig, encoder: Option<Arc<Embedding>>) -> Result<Self> {
        let model = Self { config, encoder };
        if model.config.frame_wide {
            if model.encoder.is_none() {
                return Err(ImitateError::Config(
                    "the frame-wide state needs a frame-wide embedding".into(),
                ));
            }
        } else {
            model.builder()?;
        }
        if let Tracking::Kalman(t) = model.config.tracking {
            t.validate()?;
        }
        Ok(model)
    }

    pub fn config(&self) -> &PhiConfig {
        &self.config
    }

    fn builder(&self) -> Result<StateBuilder<'_>> {
        self.builder_with(self.config.state.clone())
    }

    fn builder_with(&self, state: StateConfig) -> Result<StateBuilder<'_>> {
        let enc = self.encoder.as_deref().map(|e| e as &dyn AppearanceEncoder);
        Ok(StateBuilder::new(self.config.labels.clone(), state, enc)?)
    }

    /// Fresh memory for a new episode.
    pub fn tracker(&self) -> Result<PhiTracker> {
        let n = self.config.labels.len();
        let cfg = match self.config.tracking {
            Tracking::Kalman(c) => c,
            Tracking::HoldLast => TrackerConfig::default(),
        };
        Ok(PhiTracker {
            tracks: (0..n)
                .map(|_| CentroidTrack::new(cfg))
                .collect::<Result<_>>()?,
            last_centroid: vec![None; n],
            last_source: vec![None; n],
            gaps: vec![0; n],
            appearance: vec![None; n],
            acquired: vec![false; n],
        })
    }

    /// φ of the next frame: this frame's estimates where measured, the tracker's otherwise.
    pub fn step(
        &self,
        tracker: &mut PhiTracker,
        view: &View,
        observations: &[ObjectObservation],
    ) -> Result<PhiFrame> {
        if self.config.frame_wide
            && let Some(enc) = &self.encoder
        {
            return Ok(PhiFrame {
                state: frame_state(&view.frame, enc.as_ref() as &dyn AppearanceEncoder)?,
                status: Vec::new(),
                sources: Vec::new(),
            });
        }
        let spatial = self.config.state.spatial;
        let appearance = self.config.state.appearance;
        // With score weighting the tracker, not a threshold, judges detections between the
        // floor and full trust (see `ScoreWeighting`); it can only where it tracks centroids.
        let weighting = match self.config.tracking {
            Tracking::Kalman(TrackerConfig {
                score_weighting: Some(w),
                ..
            }) if spatial => Some(w),
            _ => None,
        };
        let min_score = weighting.map_or(self.config.state.min_score, |w| {
            w.floor.min(self.config.state.min_score)
        });
        let builder = self.builder_with(StateConfig {
            min_score,
            ..self.config.state.clone()
        })?;
        let mut estimates = builder.estimate(&view.frame, &view.camera, observations)?;
        let mut scores: Vec<f32> = self
            .config
            .labels
            .iter()
            .map(|l| best_of(observations, l, min_score).map_or(0.0, |o| o.score))
            .collect();
        // Beyond the paper: an object not measured yet this episode is acquired from its best
        // detection whatever the score. Held-out starts put objects where a detector trained
        // on dreamed data may score them below `min_score` in the first frame, and without a
        // first estimate there is no state at all (neither hold-last nor the tracker can
        // bridge a gap that starts the episode). Later misses stay misses.
        let unacquired = |i: usize, e: &Option<ObjectEstimate>| {
            !tracker.acquired[i] && e.as_ref().is_none_or(|e| e.centroid.is_none())
        };
        if estimates.iter().enumerate().any(|(i, e)| unacquired(i, e)) {
            let relaxed = self
                .builder_with(StateConfig {
                    min_score: 0.0,
                    ..self.config.state.clone()
                })?
                .estimate(&view.frame, &view.camera, observations)?;
            for (i, r) in relaxed.into_iter().enumerate() {
                if unacquired(i, &estimates[i]) {
                    estimates[i] = r;
                    // Acquisition takes the detection whatever its score.
                    scores[i] = 1.0;
                }
            }
        }
        // Acquired means every part the state needs was measured: an object seen only in
        // appearance still has no centroid, and must stay eligible for the relaxed acquisition.
        for (i, e) in estimates.iter().enumerate() {
            if e.as_ref().is_some_and(|e| {
                (!spatial || e.centroid.is_some()) && (!appearance || e.appearance.is_some())
            }) {
                tracker.acquired[i] = true;
            }
        }
        let mut full = Vec::with_capacity(estimates.len());
        let mut status = Vec::with_capacity(estimates.len());
        let mut missing = Vec::with_capacity(estimates.len());
        let mut sources = Vec::with_capacity(estimates.len());
        for (i, e) in estimates.into_iter().enumerate() {
            let label = &self.config.labels[i];
            let never = || ImitateError::NeverObserved {
                label: label.clone(),
            };
            let measured = e.as_ref().and_then(|e| e.centroid);
            let measured_source = e.as_ref().and_then(|e| e.centroid_source);
            let (centroid, st) = if !spatial {
                (None, TrackStatus::Measured)
            } else {
                let (c, st) = match self.config.tracking {
                    Tracking::Kalman(_) => tracker.tracks[i]
                        .step_scored(measured, scores[i])
                        .ok_or_else(never)?,
                    Tracking::HoldLast => {
                        if let Some(c) = measured {
                            tracker.gaps[i] = 0;
                            tracker.last_centroid[i] = Some(c);
                            (c, TrackStatus::Measured)
                        } else {
                            tracker.gaps[i] += 1;
                            let c = tracker.last_centroid[i].ok_or_else(never)?;
                            (c, TrackStatus::Held(tracker.gaps[i]))
                        }
                    }
                };
                (Some(c), st)
            };
            let accepted = measured.is_some() && !st.missing();
            if accepted {
                tracker.last_source[i] = measured_source;
            }
            // A weak detection the track rejected is a false one: its crop's appearance too.
            let weak_rejected = weighting.is_some_and(|w| scores[i] < w.full && !accepted);
            let app_now = e.and_then(|e| e.appearance).filter(|_| !weak_rejected);
            let app_missing = appearance && app_now.is_none();
            if let Some(a) = app_now {
                tracker.appearance[i] = Some(a);
            }
            if appearance && tracker.appearance[i].is_none() {
                return Err(never());
            }
            missing.push(st.missing() || app_missing);
            status.push(st);
            sources.push(measured_source.filter(|_| accepted));
            full.push(ObjectEstimate {
                appearance: tracker.appearance[i].clone(),
                centroid,
                centroid_source: centroid.and(tracker.last_source[i]),
            });
        }
        Ok(PhiFrame {
            state: builder.assemble(&full, missing),
            status,
            sources,
        })
    }

    /// φ of a view straight from a source (what one rollout step does; the frame-wide
    /// baseline never asks the source).
    pub fn observe(
        &self,
        tracker: &mut PhiTracker,
        source: &dyn ObjectSource,
        view: &View,
    ) -> Result<PhiFrame> {
        let obs = if self.config.frame_wide {
            Vec::new()
        } else {
            source.observe(view)?
        };
        self.step(tracker, view, &obs)
    }
}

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
    AppearanceEncoder, BlockKind, CentroidSource, ObjectEstimate, State, StateBuilder, StateConfig,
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
    /// Kind of each φ entry, in order, for per-kind reward weights.
    pub phi_kinds: Vec<BlockKind>,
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
    /// Per object: this frame's measured centroid before the track judged it (`None` where
    /// nothing was measured), what the diagnostics compare with the truth.
    pub measured: Vec<Option<[f64; 3]>>,
    /// Per object: the centroid φ uses (the track's estimate).
    pub centroids: Vec<Option<[f64; 3]>>,
    /// Per object: the score the track weighed the measurement with (0 where none).
    pub scores: Vec<f32>,
}

/// What the arm reports that moves the object it carries: where the tool is and whether the
/// gripper holds something.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grip {
    /// Tool centre point, world frame (metres).
    pub tool: [f64; 3],
    pub holding: bool,
}

impl Grip {
    pub fn of(arm: &ArmState) -> Self {
        Self {
            tool: arm.ee_position,
            holding: arm.holding,
        }
    }
}

/// How far from the tool a tracked object's centre may lie and still be the one the gripper
/// carries (the nearest within this): a held 5 cm cube's centre sits on the simulated tool's
/// centre point, and the other task objects stand at least a cube's width off.
pub const CARRY_RADIUS_M: f64 = 0.05;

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
    /// The arm at the last frame, where the caller reported it.
    last_grip: Option<Grip>,
}

impl PhiTracker {
    /// Per object, the tool's displacement since the last frame if the gripper held the object
    /// through it: the object whose track lies nearest the tool (within [`CARRY_RADIUS_M`])
    /// while the gripper held something in both frames.
    fn carried(&self, grip: Option<Grip>) -> Vec<Option<[f64; 3]>> {
        let mut out = vec![None; self.tracks.len()];
        let (Some(last), Some(now)) = (self.last_grip, grip) else {
            return out;
        };
        if !(last.holding && now.holding) {
            return out;
        }
        let dist = |p: [f64; 3]| {
            (0..3)
                .map(|a| (p[a] - last.tool[a]).powi(2))
                .sum::<f64>()
                .sqrt()
        };
        let nearest = self
            .tracks
            .iter()
            .enumerate()
            .filter_map(|(i, t)| t.position().map(|p| (i, dist(p))))
            .filter(|&(_, d)| d <= CARRY_RADIUS_M)
            .min_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((i, _)) = nearest {
            out[i] = Some([0, 1, 2].map(|a| now.tool[a] - last.tool[a]));
        }
        out
    }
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
            last_grip: None,
        })
    }

    /// φ of the next frame: this frame's estimates where measured, the tracker's otherwise.
    /// `grip` is the arm at this frame where known: a Kalman track with
    /// [`TrackerConfig::carried_std`] then moves the carried object with the tool.
    pub fn step(
        &self,
        tracker: &mut PhiTracker,
        view: &View,
        observations: &[ObjectObservation],
        grip: Option<Grip>,
    ) -> Result<PhiFrame> {
        if self.config.frame_wide
            && let Some(enc) = &self.encoder
        {
            return Ok(PhiFrame {
                state: frame_state(&view.frame, enc.as_ref() as &dyn AppearanceEncoder)?,
                status: Vec::new(),
                sources: Vec::new(),
                measured: Vec::new(),
                centroids: Vec::new(),
                scores: Vec::new(),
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
        let mut measured_all = Vec::with_capacity(estimates.len());
        let mut centroids = Vec::with_capacity(estimates.len());
        let carried = tracker.carried(grip);
        tracker.last_grip = grip;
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
                        .step_carried(measured, scores[i], carried[i])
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
            measured_all.push(measured);
            centroids.push(centroid);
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
            measured: measured_all,
            centroids,
            scores,
        })
    }

    /// φ of a view straight from a source (what one rollout step does; the frame-wide
    /// baseline never asks the source), with the arm at that frame where known (see
    /// [`Self::step`]).
    pub fn observe(
        &self,
        tracker: &mut PhiTracker,
        source: &dyn ObjectSource,
        view: &View,
        grip: Option<Grip>,
    ) -> Result<PhiFrame> {
        let obs = if self.config.frame_wide {
            Vec::new()
        } else {
            source.observe(view)?
        };
        self.step(tracker, view, &obs, grip)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tracker_at(centres: &[[f64; 3]]) -> PhiTracker {
        let model = PhiModel::new(
            PhiConfig::spatial_only(
                vec!["blue_cube".into(), "red_cube".into()],
                TrackerConfig::default(),
            ),
            None,
        )
        .unwrap();
        let mut t = model.tracker().unwrap();
        for (track, c) in t.tracks.iter_mut().zip(centres) {
            track.step(Some(*c));
        }
        t
    }

    #[test]
    fn the_object_nearest_the_holding_tool_is_carried() {
        let grip = |x: f64, holding: bool| {
            Some(Grip {
                tool: [x, 0.0, 0.1],
                holding,
            })
        };
        let mut t = tracker_at(&[[0.3, 0.0, 0.025], [0.01, 0.0, 0.1]]);
        // Before any arm report, nothing is carried.
        assert_eq!(t.carried(grip(0.04, true)), vec![None, None]);
        t.last_grip = grip(0.0, true);
        let c = t.carried(grip(0.03, true));
        assert!(c[0].is_none());
        let d = c[1].unwrap();
        assert!(
            (d[0] - 0.03).abs() < 1e-12 && d[1] == 0.0 && d[2] == 0.0,
            "{d:?}"
        );
        // Released in this frame, or not yet holding in the last: nothing moves with the tool.
        assert_eq!(t.carried(grip(0.03, false)), vec![None, None]);
        t.last_grip = grip(0.0, false);
        assert_eq!(t.carried(grip(0.03, true)), vec![None, None]);
        // Holding, but no track within the carry radius of the tool.
        t.last_grip = grip(0.0, true);
        let far = tracker_at(&[[0.3, 0.0, 0.025], [0.1, 0.0, 0.1]]);
        let far = PhiTracker {
            last_grip: t.last_grip,
            ..far
        };
        assert_eq!(far.carried(grip(0.03, true)), vec![None, None]);
    }
}

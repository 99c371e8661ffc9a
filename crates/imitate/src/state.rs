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
use dreamitate_embed::fuse::{ViewCentroid, from_world, fuse, to_world};
use dreamitate_embed::model::Embedding;
use dreamitate_embed::perception::{ObjectObservation, best_of};
use dreamitate_embed::state::{
    AppearanceEncoder, BlockKind, CentroidSource, ObjectEstimate, State, StateBuilder, StateConfig,
    frame_state,
};
use dreamitate_embed::track::{CentroidTrack, TrackStatus, TrackerConfig, Tracking};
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

/// Settings of φ: which objects, which parts, how gaps are bridged (`state.tracking`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PhiConfig {
    /// Task objects in task order (the first is the anchor).
    pub labels: Vec<String>,
    pub state: StateConfig,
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
                tracking: Tracking::Kalman(tracker),
                ..StateConfig::default()
            },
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
    /// Per object, the most visible pixels (summed over the views) it showed this episode
    /// (see [`TrackerConfig::min_visible_fraction`]).
    most_pixels: Vec<usize>,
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
        model.config.state.tracking.validate()?;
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
        let cfg = match self.config.state.tracking {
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
            most_pixels: vec![0; n],
        })
    }

    /// This frame's estimate and score of each object from every view: with one view exactly
    /// what the state builder measures in it; with several, each object's centroid fused in
    /// the world frame from the views that measured it ([`dreamitate_embed::fuse`]) and
    /// expressed as φ expresses centroids (the main view's camera frame where φ is in the
    /// camera frame). The appearance is the main view's crop's where it has one, the one
    /// expected alike in demonstration and rollouts, else that of the view seeing most of the
    /// object; the score is the best contributing view's.
    fn measure<'a>(
        &self,
        builder: &StateBuilder<'_>,
        views: &[View],
        observations: &'a [Vec<ObjectObservation>],
        min_score: f32,
    ) -> Result<(Vec<Option<ObjectEstimate>>, Vec<f32>)> {
        let labels = &self.config.labels;
        let best = |obs: &'a [ObjectObservation], l: &str| best_of(obs, l, min_score);
        if let ([view], [obs]) = (views, observations) {
            let estimates = builder.estimate(&view.frame, &view.camera, obs)?;
            let scores = labels
                .iter()
                .map(|l| best(obs, l).map_or(0.0, |o| o.score))
                .collect();
            return Ok((estimates, scores));
        }
        let main = views.first().ok_or_else(no_view)?;
        let frame = self.config.state.centroid.frame;
        let per_view: Vec<Vec<Option<ObjectEstimate>>> = views
            .iter()
            .zip(observations)
            .map(|(v, obs)| builder.estimate(&v.frame, &v.camera, obs))
            .collect::<std::result::Result<_, _>>()?;
        let mut estimates = Vec::with_capacity(labels.len());
        let mut scores = Vec::with_capacity(labels.len());
        for (i, l) in labels.iter().enumerate() {
            // Per view: its estimate of the object and the observation it came from.
            let seen: Vec<Option<(&ObjectEstimate, &ObjectObservation)>> = per_view
                .iter()
                .zip(observations)
                .map(|(est, obs)| est[i].as_ref().zip(best(obs, l)))
                .collect();
            let centroids: Vec<Option<ViewCentroid>> = seen
                .iter()
                .zip(views)
                .map(|(s, v)| {
                    let (e, o) = (*s)?;
                    let (c, source) = e.centroid.zip(e.centroid_source)?;
                    Some(ViewCentroid {
                        centroid: to_world(c, frame, &v.camera),
                        pixels: o.mask.area(),
                        score: o.score,
                        source,
                    })
                })
                .collect();
            let fused = fuse(&centroids);
            let weight = |o: &ObjectObservation| o.mask.area() as f64 * f64::from(o.score);
            let appearance = seen[0].and_then(|(e, _)| e.appearance.clone()).or_else(|| {
                seen.iter()
                    .flatten()
                    .filter(|(e, _)| e.appearance.is_some())
                    .max_by(|a, b| weight(a.1).total_cmp(&weight(b.1)))
                    .and_then(|(e, _)| e.appearance.clone())
            });
            let found = seen.iter().flatten().map(|(_, o)| o.score);
            scores.push(fused.map_or_else(|| found.fold(0.0, f32::max), |f| f.score));
            estimates.push(seen.iter().any(Option::is_some).then(|| ObjectEstimate {
                appearance,
                centroid: fused.map(|f| from_world(f.centroid, frame, &main.camera)),
                centroid_source: fused.map(|f| f.source),
            }));
        }
        Ok((estimates, scores))
    }

    /// φ of the next frame: this frame's estimates where measured, the tracker's otherwise.
    /// `views` are the cameras' frames at this moment, the main view (whose camera frame φ's
    /// centroids are in where φ is in the camera frame, and whose image the frame-wide
    /// baseline embeds) first, with each view's `observations`; several views are fused per
    /// object ([`dreamitate_embed::fuse`]). `grip` is the arm at this frame where known: a Kalman
    /// track with [`TrackerConfig::carried_std`] then moves the carried object with the tool.
    pub fn step(
        &self,
        tracker: &mut PhiTracker,
        views: &[View],
        observations: &[Vec<ObjectObservation>],
        grip: Option<Grip>,
    ) -> Result<PhiFrame> {
        let view = views.first().ok_or_else(no_view)?;
        if observations.len() != views.len() {
            return Err(ImitateError::Config(format!(
                "{} views but observations of {}",
                views.len(),
                observations.len()
            )));
        }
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
        let weighting = match self.config.state.tracking {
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
        let (mut estimates, mut scores) = self.measure(&builder, views, observations, min_score)?;
        // Beyond the paper: an object not measured yet this episode is acquired from its best
        // detection whatever the score. Held-out starts put objects where a detector trained
        // on dreamed data may score them below `min_score` in the first frame, and without a
        // first estimate there is no state at all (neither hold-last nor the tracker can
        // bridge a gap that starts the episode). Later misses stay misses.
        let unacquired = |i: usize, e: &Option<ObjectEstimate>| {
            !tracker.acquired[i] && e.as_ref().is_none_or(|e| e.centroid.is_none())
        };
        if estimates.iter().enumerate().any(|(i, e)| unacquired(i, e)) {
            let relaxed_builder = self.builder_with(StateConfig {
                min_score: 0.0,
                ..self.config.state.clone()
            })?;
            let (relaxed, _) = self.measure(&relaxed_builder, views, observations, 0.0)?;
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
        let min_visible = self
            .config
            .state
            .tracking
            .kalman()
            .and_then(|c| c.min_visible_fraction);
        for (i, e) in estimates.into_iter().enumerate() {
            let label = &self.config.labels[i];
            let never = || ImitateError::NeverObserved {
                label: label.clone(),
            };
            let measured = e.as_ref().and_then(|e| e.centroid);
            let measured_source = e.as_ref().and_then(|e| e.centroid_source);
            // Only with the rule on: the pixel count is a second pass over the observations.
            let sliver = min_visible.is_some_and(|f| {
                let pixels: usize = observations
                    .iter()
                    .filter_map(|obs| best_of(obs, label, min_score))
                    .map(|o| o.mask.area())
                    .sum();
                let most = tracker.most_pixels[i];
                tracker.most_pixels[i] = most.max(pixels);
                measured.is_some() && (pixels as f64) < f * most as f64
            });
            let (centroid, st) = if !spatial {
                (None, TrackStatus::Measured)
            } else {
                let (c, st) = match self.config.state.tracking {
                    Tracking::Kalman(_) => tracker.tracks[i]
                        .step_carried(measured.filter(|_| !sliver), scores[i], carried[i])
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
            // A sliver's crop shows as little of the object as its centroid does.
            let app_now = e
                .and_then(|e| e.appearance)
                .filter(|_| !weak_rejected && !sliver);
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

    /// φ of the views of one moment straight from a source, the same perception in every
    /// view (what one rollout step does; the frame-wide baseline never asks the source), with
    /// the arm at that frame where known (see [`Self::step`]).
    pub fn observe(
        &self,
        tracker: &mut PhiTracker,
        source: &dyn ObjectSource,
        views: &[View],
        grip: Option<Grip>,
    ) -> Result<PhiFrame> {
        let obs = if self.config.frame_wide {
            vec![Vec::new(); views.len()]
        } else {
            views
                .iter()
                .map(|v| source.observe(v))
                .collect::<Result<_>>()?
        };
        self.step(tracker, views, &obs, grip)
    }
}

fn no_view() -> ImitateError {
    ImitateError::Robot("no camera view to perceive".into())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perceive::SegmentationTruth;
    use crate::robot::Segmentation;
    use dreamitate_sim::objects::{ObjectShape, ObjectSpec, Role};
    use dreamitate_sim::render::Renderer;
    use dreamitate_sim::views::fixed_views;
    use dreamitate_sim::world::{EffectorKind, PhysicsConfig, World};
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    const LABELS: [&str; 2] = ["blue_cube", "red_cube"];

    /// Two 5 cm cubes on the table and, where `panel`, a tall panel 13 cm in front of the red
    /// one (towards the default camera) that hides it completely from that camera; with the
    /// red cube's true centre.
    fn scene(panel: bool) -> (World, [f64; 3]) {
        let mut world = World::new(EffectorKind::Hand, PhysicsConfig::default()).unwrap();
        let cube = ObjectShape::Box { half: [0.025; 3] };
        let at = |x: f64, y: f64, z: f64| {
            Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::identity())
        };
        world.add_object(
            ObjectSpec::new(LABELS[0], cube.clone(), [0.1, 0.2, 0.9]),
            &at(0.0, -0.1, 0.025),
        );
        world.add_object(
            ObjectSpec::new(LABELS[1], cube, [0.9, 0.1, 0.1]),
            &at(0.05, 0.1, 0.025),
        );
        if panel {
            let shape = ObjectShape::Box {
                half: [0.01, 0.06, 0.1],
            };
            world.add_object(
                ObjectSpec::new("occluder_0", shape, [0.35, 0.35, 0.4]).with_role(Role::Occluder),
                &at(0.18, 0.1, 0.1),
            );
        }
        (world, [0.05, 0.1, 0.025])
    }

    fn views(world: &World, n: usize) -> Vec<View> {
        fixed_views(160, 120, n)
            .unwrap()
            .into_iter()
            .map(|camera| {
                let r = world.render(&Renderer::default(), &camera);
                View {
                    camera,
                    frame: r.frame,
                    segmentation: Some(Segmentation {
                        image: r.instance,
                        labels: world.instances().clone(),
                    }),
                }
            })
            .collect()
    }

    fn model() -> PhiModel {
        let labels = LABELS.map(String::from).to_vec();
        PhiModel::new(
            PhiConfig::spatial_only(labels, TrackerConfig::default()),
            None,
        )
        .unwrap()
    }

    fn observe(model: &PhiModel, views: &[View], obs: &[Vec<ObjectObservation>]) -> PhiFrame {
        let mut tracker = model.tracker().unwrap();
        model.step(&mut tracker, views, obs, None).unwrap()
    }

    fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
        (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
    }

    #[test]
    fn side_cameras_measure_an_object_the_panel_hides_from_the_main_one() {
        let (world, red) = scene(true);
        let all = views(&world, 3);
        let obs: Vec<Vec<ObjectObservation>> = all
            .iter()
            .map(|v| SegmentationTruth.observe(v).unwrap())
            .collect();
        let sees_red = |o: &[ObjectObservation]| o.iter().any(|o| o.label == LABELS[1]);
        // The main camera sees no pixel of the red cube: alone it has no state at all.
        assert!(!sees_red(&obs[0]));
        assert!(sees_red(&obs[1]) && sees_red(&obs[2]));
        let m = model();
        let mut tracker = m.tracker().unwrap();
        let alone = m.step(&mut tracker, &all[..1], &obs[..1], None);
        assert!(
            matches!(alone, Err(ImitateError::NeverObserved { ref label }) if label == LABELS[1])
        );
        // Fused from the side views, the hidden cube's centroid is within 5 mm of its true
        // centre (measured 1.2 mm), as good as the main camera measures it without the panel
        // (2.6 mm).
        let fused = observe(&m, &all, &obs);
        let e = distance(fused.measured[1].unwrap(), red);
        let (clear, _) = scene(false);
        let main = views(&clear, 1);
        let open = observe(&m, &main, &[SegmentationTruth.observe(&main[0]).unwrap()]);
        let e_open = distance(open.measured[1].unwrap(), red);
        assert!(
            e < 0.005,
            "fused {e:.4} m off (unoccluded main view {e_open:.4} m)"
        );
        // φ's spatial part is the red cube's offset from the blue one, in the world frame.
        let blue = fused.measured[0].unwrap();
        let off = &fused.state.blocks[0].values;
        let want = [0, 1, 2].map(|k| red[k] - blue[k]);
        assert!(
            (0..3).all(|k| (off[k] - want[k]).abs() < 0.006),
            "{off:?} vs {want:?}"
        );
    }

    #[test]
    fn one_camera_and_blind_extra_cameras_give_the_single_view_state_bit_for_bit() {
        let (world, _) = scene(false);
        let all = views(&world, 3);
        let main_obs = SegmentationTruth.observe(&all[0]).unwrap();
        let m = model();
        let one = observe(&m, &all[..1], std::slice::from_ref(&main_obs));
        // The one-camera measurement is the state builder's, untouched.
        let builder = m.builder().unwrap();
        let direct = builder
            .estimate(&all[0].frame, &all[0].camera, &main_obs)
            .unwrap();
        for (k, d) in direct.iter().enumerate() {
            assert_eq!(one.measured[k], d.as_ref().and_then(|d| d.centroid));
            assert!(one.measured[k].is_some());
        }
        // Side cameras that see nothing change nothing, to the last bit.
        let blind = observe(&m, &all, &[main_obs, Vec::new(), Vec::new()]);
        assert_eq!(blind, one);
        // Side cameras that see the objects do change the measurement.
        let obs: Vec<_> = all
            .iter()
            .map(|v| SegmentationTruth.observe(v).unwrap())
            .collect();
        let fused = observe(&m, &all, &obs);
        assert_ne!(fused.measured, one.measured);
        // Mismatched inputs are refused.
        let mut tracker = m.tracker().unwrap();
        assert!(m.step(&mut tracker, &all, &obs[..1], None).is_err());
        assert!(m.step(&mut tracker, &[], &[], None).is_err());
    }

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

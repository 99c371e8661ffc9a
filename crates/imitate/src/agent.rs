//! PILQR's agent over a [`Robot`]: every step renders (or captures) frames, runs perception,
//! updates φ and returns x_t. The robot's success verdict is kept per rollout for the record;
//! the learner never sees it.

use crate::diagnose::PhiTraceStep;
use crate::error::{ImitateError, Result};
use crate::perceive::ObjectSource;
use crate::reduce::PhiReduction;
use crate::robot::{Observation, Robot, Verdict};
use crate::state::{Grip, PhiModel, PhiTracker, StateLayout, tool_pose};
use crate::tracked::TrackLog;
use dreamitate_core::RgbImage;
use dreamitate_embed::track::TrackStatus;
use dreamitate_pilqr::algorithm::{rollout, rollout_seed};
use dreamitate_pilqr::{Agent, LinearGaussianController, Sample, SampleList};
use nalgebra::DVector;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::{Arc, Mutex};

/// Makes a robot for one rollout (a simulator instance; for hardware, a handle to the arm).
pub type RobotFactory = dyn Fn() -> Result<Box<dyn Robot>> + Send + Sync;

/// Start numbers of learning rollouts have the top bit clear, evaluation starts have it set:
/// held-out starts are disjoint from training starts by construction.
pub const HELD_OUT_BIT: u64 = 1 << 63;

struct Shared {
    factory: Box<RobotFactory>,
    source: Box<dyn ObjectSource>,
    phi: PhiModel,
    layout: StateLayout,
    /// Step at which to open the gripper (the demonstration's).
    release_step: Option<usize>,
    starts: Starts,
    /// Applied to φ before it enters the state.
    reduction: Option<PhiReduction>,
}

/// Where learning rollouts start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", content = "start")]
pub enum Starts {
    /// Every rollout resets to this start number (the paper's protocol: one learning run per
    /// initial condition).
    Fixed(u64),
    /// Each rollout draws its own start number.
    Random,
}

struct Live {
    robot: Box<dyn Robot>,
    tracker: PhiTracker,
    prev_pose: [f64; 4],
    steps: usize,
    start: u64,
    coasting: usize,
    /// The first view's colour image at every step, when the agent records frames.
    frames: Option<Vec<RgbImage>>,
    /// What the tracker made of each object at every step, recorded with the frames.
    track: Option<TrackLog>,
    /// What perception measured and tracked at every step, against the truth, when the agent
    /// traces φ.
    trace: Option<Vec<PhiTraceStep>>,
}

/// The imitation agent. Cloning gives a fresh agent on the same robot factory and perception
/// (PILQR clones once per parallel rollout and resets the clone); the live episode is not
/// shared.
pub struct ImitationAgent {
    shared: Arc<Shared>,
    live: Mutex<Option<Live>>,
    record_frames: bool,
    record_trace: bool,
}

impl Clone for ImitationAgent {
    fn clone(&self) -> Self {
        Self {
            shared: self.shared.clone(),
            live: Mutex::new(None),
            record_frames: self.record_frames,
            record_trace: self.record_trace,
        }
    }
}

/// Frames the agent observes at rest before giving up on a start at which some task object
/// has no measurable estimate. An episode's first state needs every object: there is no
/// earlier estimate to hold and nothing for a tracker to coast from. Before the first action
/// the scene is still, so waiting for another frame costs the episode nothing, and a fresh
/// frame often measures what the first did not: on Block-in-Bowl the detector takes a black-out
/// patch on the background (no depth) for the cube in about a fifth of the starts, and the
/// patches move from frame to frame (on a real camera: sensor noise, a passing occluder).
/// Each retry starts the episode's perception afresh, so only the frame that succeeds counts.
pub const ACQUIRE_FRAMES: usize = 10;

/// What one rollout did, beyond its states and actions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RolloutRecord {
    pub start: u64,
    /// The robot's success test (recorded, never used for learning).
    pub verdict: Option<Verdict>,
    /// Object-frames whose centroid came from the tracker instead of a measurement.
    pub tracked_frames: usize,
    /// The tracked centroids and their status at every step, for rollouts that recorded
    /// their frames (what a page draws over them); absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub track: Option<TrackLog>,
}

impl ImitationAgent {
    pub fn new(
        factory: Box<RobotFactory>,
        source: Box<dyn ObjectSource>,
        phi: PhiModel,
        layout: StateLayout,
        release_step: Option<usize>,
        starts: Starts,
    ) -> Self {
        Self {
            shared: Arc::new(Shared {
                factory,
                source,
                phi,
                layout,
                release_step,
                starts,
                reduction: None,
            }),
            live: Mutex::new(None),
            record_frames: false,
            record_trace: false,
        }
    }

    /// The agent with φ reduced by `reduction` before it enters the state (the layout must
    /// describe the reduced φ). Call before any rollout.
    pub fn with_reduction(self, reduction: PhiReduction) -> Result<Self> {
        let mut shared = Arc::try_unwrap(self.shared).map_err(|_| {
            ImitateError::Config("the reduction must be set before the agent is cloned".into())
        })?;
        shared.reduction = Some(reduction);
        Ok(Self {
            shared: Arc::new(shared),
            live: Mutex::new(None),
            record_frames: self.record_frames,
            record_trace: self.record_trace,
        })
    }

    /// A fresh agent on the same robot and perception that keeps the first view's colour
    /// image of every step (what the controller saw) and the tracked state of every step
    /// ([`RolloutRecord::track`]), for rendered rollouts.
    pub fn recording(&self) -> Self {
        Self {
            record_frames: true,
            ..self.clone()
        }
    }

    /// A fresh agent on the same robot and perception that keeps, at every step, each
    /// object's measured and tracked centroid next to the robot's true one (a diagnostic).
    pub fn tracing(&self) -> Self {
        Self {
            record_trace: true,
            ..self.clone()
        }
    }

    /// The φ trace of the current (or last) episode; empty unless [`Self::tracing`].
    pub fn trace(&self) -> Result<Vec<PhiTraceStep>> {
        let guard = self.lock()?;
        Ok(guard
            .as_ref()
            .and_then(|l| l.trace.clone())
            .unwrap_or_default())
    }

    /// The frames recorded in the current (or last) episode; empty unless [`Self::recording`].
    pub fn frames(&self) -> Result<Vec<RgbImage>> {
        let guard = self.lock()?;
        Ok(guard
            .as_ref()
            .and_then(|l| l.frames.clone())
            .unwrap_or_default())
    }

    pub fn layout(&self) -> &StateLayout {
        &self.shared.layout
    }

    fn lock(&self) -> Result<std::sync::MutexGuard<'_, Option<Live>>> {
        self.live
            .lock()
            .map_err(|_| ImitateError::Robot("a rollout panicked while holding the robot".into()))
    }

    fn state_of(
        &self,
        live: &mut Live,
        obs: &Observation,
        prev: Option<[f64; 4]>,
    ) -> Result<DVector<f64>> {
        let view = obs
            .views
            .first()
            .ok_or_else(|| ImitateError::Robot("the robot returned no camera view".into()))?;
        if let Some(frames) = live.frames.as_mut() {
            frames.push(view.frame.rgb().clone());
        }
        let f = self.shared.phi.observe(
            &mut live.tracker,
            self.shared.source.as_ref(),
            &obs.views,
            Some(Grip::of(&obs.arm)),
        )?;
        if let Some(track) = live.track.as_mut() {
            track.push(live.steps, view.camera, &f);
        }
        live.coasting += f
            .status
            .iter()
            .filter(|s| **s != TrackStatus::Measured)
            .count();
        if let Some(trace) = live.trace.as_mut() {
            trace.push(PhiTraceStep {
                step: live.steps,
                holding: obs.arm.holding,
                tool: obs.arm.ee_position,
                truth: live.robot.true_centres(),
                measured: f.measured.clone(),
                tracked: f.centroids.clone(),
                status: f.status.clone(),
                sources: f.sources.clone(),
                scores: f.scores.clone(),
            });
        }
        let phi = f.state.vector();
        let phi = match &self.shared.reduction {
            Some(r) => r.apply(&phi),
            None => phi,
        };
        self.shared.layout.assemble(&obs.arm, prev, &phi)
    }

    /// Starts an episode at start number `start` and returns x_0.
    pub fn reset_to(&mut self, start: u64) -> Result<DVector<f64>> {
        let mut guard = self.lock()?;
        let mut robot = match guard.take() {
            Some(l) => l.robot,
            None => (self.shared.factory)()?,
        };
        robot.reset(start)?;
        robot.grasp()?;
        let mut waited = 0;
        loop {
            let obs = robot.observe()?;
            let mut live = Live {
                robot,
                tracker: self.shared.phi.tracker()?,
                prev_pose: tool_pose(&obs.arm),
                steps: 0,
                start,
                coasting: 0,
                frames: self.record_frames.then(Vec::new),
                track: self
                    .record_frames
                    .then(|| TrackLog::new(self.shared.phi.config().labels.clone())),
                trace: self.record_trace.then(Vec::new),
            };
            match self.state_of(&mut live, &obs, None) {
                Ok(x) => {
                    *guard = Some(live);
                    return Ok(x);
                }
                Err(ImitateError::NeverObserved { .. }) if waited < ACQUIRE_FRAMES => {
                    waited += 1;
                    robot = live.robot;
                }
                Err(e) => return Err(e),
            }
        }
    }

    /// Applies one action and returns the next state.
    pub fn step_with(&mut self, u: &[f64; 4]) -> Result<DVector<f64>> {
        let mut guard = self.lock()?;
        let mut live = guard
            .take()
            .ok_or_else(|| ImitateError::Robot("step before reset".into()))?;
        if self.shared.release_step == Some(live.steps) {
            live.robot.release()?;
        }
        live.robot.apply(*u)?;
        live.steps += 1;
        let obs = live.robot.observe()?;
        let prev = live.prev_pose;
        live.prev_pose = tool_pose(&obs.arm);
        let x = self.state_of(&mut live, &obs, Some(prev))?;
        *guard = Some(live);
        Ok(x)
    }

    /// The record of the current (or last) episode.
    pub fn record(&self) -> Result<RolloutRecord> {
        let guard = self.lock()?;
        let live = guard
            .as_ref()
            .ok_or_else(|| ImitateError::Robot("no episode has run".into()))?;
        Ok(RolloutRecord {
            start: live.start,
            verdict: live.robot.verdict(),
            tracked_frames: live.coasting,
            track: live.track.clone(),
        })
    }
}

fn to_action(u: &DVector<f64>) -> dreamitate_pilqr::Result<[f64; 4]> {
    if u.len() != 4 {
        return Err(dreamitate_pilqr::PilqrError::Agent(format!(
            "actions are [dx, dy, dz, dyaw], got {} values",
            u.len()
        )));
    }
    Ok([u[0], u[1], u[2], u[3]])
}

impl Agent for ImitationAgent {
    fn dims(&self) -> (usize, usize) {
        (self.shared.layout.dim(), 4)
    }

    fn reset(&mut self, rng: &mut ChaCha8Rng) -> dreamitate_pilqr::Result<DVector<f64>> {
        let start = match self.shared.starts {
            Starts::Fixed(s) => s,
            Starts::Random => rng.random::<u64>() & !HELD_OUT_BIT,
        };
        Ok(self.reset_to(start)?)
    }

    fn step(&mut self, u: &DVector<f64>) -> dreamitate_pilqr::Result<DVector<f64>> {
        Ok(self.step_with(&to_action(u)?)?)
    }
}

/// `n` rollouts of `ctrl` in parallel (rollout i seeded by PILQR's
/// [`rollout_seed`]`(seed, iteration, i)`, so results do not depend on the thread count), each
/// with its record.
pub fn rollouts_with_records(
    agent: &ImitationAgent,
    ctrl: &LinearGaussianController,
    n: usize,
    seed: u64,
    iteration: u64,
) -> Result<(SampleList, Vec<RolloutRecord>)> {
    let out: Vec<(Sample, RolloutRecord)> = (0..n)
        .into_par_iter()
        .map(|i| {
            let mut a = agent.clone();
            let mut rng = ChaCha8Rng::seed_from_u64(rollout_seed(seed, iteration, i as u64));
            let s = rollout(&mut a, ctrl, &mut rng)?;
            Ok((s, a.record()?))
        })
        .collect::<Result<_>>()?;
    let (samples, records) = out.into_iter().unzip();
    Ok((SampleList::new(samples)?, records))
}

/// Runs the controller's mean (no exploration noise) from start number `start`.
pub fn run_mean(
    agent: &ImitationAgent,
    ctrl: &LinearGaussianController,
    start: u64,
) -> Result<RolloutRecord> {
    run_mean_on(agent.clone(), ctrl, start).map(|(r, _, _)| r)
}

/// [`run_mean`] with the first view's colour image of every step.
pub fn run_mean_rendered(
    agent: &ImitationAgent,
    ctrl: &LinearGaussianController,
    start: u64,
) -> Result<(RolloutRecord, Vec<RgbImage>)> {
    run_mean_on(agent.recording(), ctrl, start).map(|(r, f, _)| (r, f))
}

/// [`run_mean`] with the φ trace of every step (see [`ImitationAgent::tracing`]).
pub fn run_mean_traced(
    agent: &ImitationAgent,
    ctrl: &LinearGaussianController,
    start: u64,
) -> Result<(RolloutRecord, Vec<PhiTraceStep>)> {
    run_mean_on(agent.tracing(), ctrl, start).map(|(r, _, t)| (r, t))
}

/// The start number of held-out start `index` for evaluation seed `seed`.
pub fn held_out_start(seed: u64, index: u64) -> u64 {
    rollout_seed(seed, u64::MAX, index) | HELD_OUT_BIT
}

fn run_mean_on(
    mut a: ImitationAgent,
    ctrl: &LinearGaussianController,
    start: u64,
) -> Result<(RolloutRecord, Vec<RgbImage>, Vec<PhiTraceStep>)> {
    let mut x = a.reset_to(start)?;
    let zero = DVector::zeros(ctrl.dim_u());
    for t in 0..ctrl.horizon() {
        let u = ctrl.act(t, &x, &zero)?;
        if t + 1 < ctrl.horizon() {
            x = a.step_with(&to_action(&u)?)?;
        }
    }
    Ok((a.record()?, a.frames()?, a.trace()?))
}

/// The sets of held-out starts, disjoint by construction: training rollouts draw start numbers
/// with [`HELD_OUT_BIT`] clear, validation starts have it set and [`TEST_BIT`] clear, test
/// starts have both set. Tuning looks at validation starts only; reported figures are test
/// figures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Split {
    Validation,
    Test,
}

/// The bit that puts a held-out start in the test split.
pub const TEST_BIT: u64 = 1 << 62;
/// The seed the held-out starts of both splits derive from.
const SPLIT_SEED: u64 = 1000;

impl Split {
    /// The start number of start `index` of this split.
    pub fn start(self, index: u64) -> u64 {
        let base = held_out_start(SPLIT_SEED, index);
        match self {
            Split::Validation => base & !TEST_BIT,
            Split::Test => base | TEST_BIT,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Split::Validation => "validation",
            Split::Test => "test",
        }
    }
}

/// [`run_mean`] from the first `count` starts of `split`, in parallel.
pub fn evaluate_split(
    agent: &ImitationAgent,
    ctrl: &LinearGaussianController,
    count: usize,
    split: Split,
) -> Result<Vec<RolloutRecord>> {
    (0..count as u64)
        .into_par_iter()
        .map(|i| run_mean(agent, ctrl, split.start(i)))
        .collect()
}

/// [`evaluate_split`] with the first view's colour image of every step of each rollout
/// (what the controller saw), for a person to watch; the records are the same.
pub fn evaluate_split_rendered(
    agent: &ImitationAgent,
    ctrl: &LinearGaussianController,
    count: usize,
    split: Split,
) -> Result<Vec<(RolloutRecord, Vec<RgbImage>)>> {
    (0..count as u64)
        .into_par_iter()
        .map(|i| run_mean_rendered(agent, ctrl, split.start(i)))
        .collect()
}

/// [`run_mean`] from `count` held-out starts derived from `seed`, in parallel.
pub fn evaluate(
    agent: &ImitationAgent,
    ctrl: &LinearGaussianController,
    count: usize,
    seed: u64,
) -> Result<Vec<RolloutRecord>> {
    (0..count as u64)
        .into_par_iter()
        .map(|i| run_mean(agent, ctrl, held_out_start(seed, i)))
        .collect()
}

#[cfg(test)]
mod split_tests {
    use super::*;

    #[test]
    fn the_splits_of_starts_are_disjoint_and_fixed() {
        let val: Vec<u64> = (0..200).map(|i| Split::Validation.start(i)).collect();
        let test: Vec<u64> = (0..200).map(|i| Split::Test.start(i)).collect();
        assert!(
            val.iter()
                .all(|s| s & HELD_OUT_BIT != 0 && s & TEST_BIT == 0)
        );
        assert!(
            test.iter()
                .all(|s| s & HELD_OUT_BIT != 0 && s & TEST_BIT != 0)
        );
        let distinct: std::collections::BTreeSet<u64> = val.iter().chain(&test).copied().collect();
        assert_eq!(distinct.len(), 400);
        assert_eq!(Split::Test.start(3), Split::Test.start(3));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perceive::SegmentationTruth;
    use crate::robot::{SimRobot, View};
    use crate::state::PhiConfig;
    use dreamitate_embed::perception::ObjectObservation;
    use dreamitate_embed::track::TrackerConfig;
    use dreamitate_sim::env::EnvConfig;
    use dreamitate_sim::record::RecordConfig;
    use dreamitate_sim::tasks::TaskKind;
    use std::sync::atomic::{AtomicUsize, Ordering};

    /// Ground truth that shows nothing in the first `hidden` frames it is asked about.
    struct LateTruth {
        hidden: usize,
        calls: Arc<AtomicUsize>,
    }

    impl ObjectSource for LateTruth {
        fn observe(&self, view: &View) -> Result<Vec<ObjectObservation>> {
            if self.calls.fetch_add(1, Ordering::SeqCst) < self.hidden {
                Ok(Vec::new())
            } else {
                SegmentationTruth.observe(view)
            }
        }
    }

    fn agent(hidden: usize) -> (ImitationAgent, Arc<AtomicUsize>) {
        let camera = RecordConfig::default().cameras(0)[0].camera;
        let factory = move || -> Result<Box<dyn Robot>> {
            Ok(Box::new(SimRobot::new(
                TaskKind::BlockOnBlock,
                EnvConfig::default(),
                vec![camera],
                None,
            )?))
        };
        let mut probe = factory().unwrap();
        probe.reset(0).unwrap();
        let n_joints = probe.observe().unwrap().arm.joints.len();
        let phi = PhiModel::new(
            PhiConfig::spatial_only(
                vec!["blue_cube".into(), "red_cube".into()],
                TrackerConfig::default(),
            ),
            None,
        )
        .unwrap();
        let layout = StateLayout {
            n_joints,
            phi_kinds: vec![dreamitate_embed::state::BlockKind::Spatial; 3],
        };
        let calls = Arc::new(AtomicUsize::new(0));
        let source = LateTruth {
            hidden,
            calls: calls.clone(),
        };
        let agent = ImitationAgent::new(
            Box::new(factory),
            Box::new(source),
            phi,
            layout,
            None,
            Starts::Fixed(0),
        );
        (agent, calls)
    }

    #[test]
    fn first_state_waits_at_rest_for_unmeasured_objects_then_gives_up() {
        let (mut a, calls) = agent(3);
        let x = a.reset_to(0).unwrap();
        assert_eq!(
            calls.load(Ordering::SeqCst),
            4,
            "three blind frames, then one seen"
        );
        assert!(x.iter().all(|v| v.is_finite()));
        // The retries leave no trace in the episode's perception: the state is that of a
        // first frame seen straight away.
        let (mut b, _) = agent(0);
        assert_eq!(b.reset_to(0).unwrap(), x);
        assert_eq!(a.record().unwrap().tracked_frames, 0);
        let (mut blind, calls) = agent(usize::MAX);
        let err = blind.reset_to(0).unwrap_err();
        assert!(matches!(err, ImitateError::NeverObserved { .. }), "{err}");
        assert_eq!(calls.load(Ordering::SeqCst), ACQUIRE_FRAMES + 1);
    }

    #[test]
    fn a_traced_rollout_puts_the_measured_centroids_beside_the_true_ones() {
        let (a, _) = agent(0);
        let mut a = a.tracing();
        a.reset_to(0).unwrap();
        for _ in 0..3 {
            a.step_with(&[0.02, 0.0, 0.0, 0.0]).unwrap();
        }
        let trace = a.trace().unwrap();
        assert_eq!(
            trace.iter().map(|s| s.step).collect::<Vec<_>>(),
            [0, 1, 2, 3]
        );
        for s in &trace {
            let truth = s.truth.as_ref().unwrap();
            assert!(s.holding);
            for (m, t) in s.measured.iter().zip(truth) {
                let e = (0..3).map(|k| (m.unwrap()[k] - t[k]).powi(2)).sum::<f64>();
                assert!(e.sqrt() < 0.01, "step {}: {} m off", s.step, e.sqrt());
            }
        }
        // The held cube (red, the second) moves with the tool, 2 cm a step.
        let red = |k: usize| trace[k].truth.as_ref().unwrap()[1][0];
        let tool = |k: usize| trace[k].tool[0];
        assert!(((red(3) - red(0)) - (tool(3) - tool(0))).abs() < 1e-3);
        assert!(tool(3) - tool(0) > 0.05);
        // An agent that does not trace keeps nothing.
        let (mut plain, _) = agent(0);
        plain.reset_to(0).unwrap();
        assert!(plain.trace().unwrap().is_empty());
    }
}

//! The rollout API that the imitation and PILQR stages drive.
//!
//! ```no_run
//! use dreamitate_sim::env::{Env, EnvConfig};
//! use dreamitate_sim::tasks::TaskKind;
//! # fn main() -> Result<(), dreamitate_sim::world::SimError> {
//! let mut env = Env::new(TaskKind::BlockOnBlock, EnvConfig::default())?;
//! env.reset(7)?;                      // seeded start; the grasp primitive has run
//! while !env.done() {
//!     let s = env.robot_state();      // joints, tool pose, gripper, held object
//!     let r = env.step([0.01, 0.0, 0.0, 0.0])?; // dx, dy, dz (m), dyaw (rad), clipped
//!     if let Some(o) = r.outcome { println!("success: {}", o.success); }
//! }
//! # Ok(()) }
//! ```
//!
//! An episode: [`Env::reset`] builds the world for a seed (task objects within the start
//! radius of nominal, distractors, occluders), lets it settle and runs the grasp primitive on
//! the task's held object, which leaves it lifted to carrying height. Each [`Env::step`] then
//! applies one task-space action over one control period; when `release_steps` steps remain
//! the object is let go, and after the last step the world settles and the physical success
//! test runs. Frames come from [`Env::observe`] (or, for video between control steps, from the
//! observer callbacks of the `_observed` variants). `Env` is `Send`: run rollouts in parallel
//! with one `Env` per rayon task.

use crate::render::{Rendered, Renderer};
use crate::tasks::{Outcome, Start, Task, TaskKind, TaskOptions};
use crate::world::{
    EffectorKind, GRIPPER_OPEN, PhysicsConfig, RobotState, SimError, WORKSPACE, World,
    gripper_down, wrap_angle, yaw_of,
};
use dreamitate_core::Camera;
use nalgebra::{Isometry3, Translation3};
use std::sync::Arc;

/// Largest translation per axis per step (metres), as in the paper.
pub const MAX_STEP_TRANSLATION: f64 = 0.03;
/// Largest yaw change per step (radians): 10°.
pub const MAX_STEP_YAW: f64 = 10.0 * std::f64::consts::PI / 180.0;

/// `[dx, dy, dz, dyaw]` clipped to the per-step limits; non-finite entries become 0.
pub fn clip_action(a: [f64; 4]) -> [f64; 4] {
    let c = |v: f64, m: f64| if v.is_finite() { v.clamp(-m, m) } else { 0.0 };
    [
        c(a[0], MAX_STEP_TRANSLATION),
        c(a[1], MAX_STEP_TRANSLATION),
        c(a[2], MAX_STEP_TRANSLATION),
        c(a[3], MAX_STEP_YAW),
    ]
}

/// How an environment is built.
#[derive(Debug, Clone)]
pub struct EnvConfig {
    pub physics: PhysicsConfig,
    pub effector: EffectorKind,
    pub options: TaskOptions,
    /// The arm (any 7-DOF serial chain); `None` is the shipped iiwa 14.
    pub robot: Option<Arc<crate::robot::Robot>>,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            physics: PhysicsConfig::default(),
            effector: EffectorKind::Robot,
            options: TaskOptions::default(),
            robot: None,
        }
    }
}

/// What one step did.
#[derive(Debug, Clone, PartialEq)]
pub struct StepResult {
    /// Steps taken so far in this episode.
    pub steps_done: usize,
    /// The action as applied (after clipping).
    pub action: [f64; 4],
    /// The held object was let go at the start of this step.
    pub released: bool,
    pub done: bool,
    /// The success test, after the last step.
    pub outcome: Option<Outcome>,
}

/// A seeded, steppable episode of one task.
pub struct Env {
    task: Task,
    config: EnvConfig,
    world: World,
    start: Option<Start>,
    seed: u64,
    steps_done: usize,
    /// Time at which the episode's first step started (after reset and grasp).
    t0: f64,
    /// Tool pose when the first step began.
    start_tcp: Isometry3<f64>,
    outcome: Option<Outcome>,
}

impl Env {
    /// An environment for `kind`; call [`Env::reset`] before stepping.
    pub fn new(kind: TaskKind, config: EnvConfig) -> Result<Env, SimError> {
        let task = Task::new(kind, &config.options).map_err(SimError::Config)?;
        let world = Self::empty_world(&config)?;
        Ok(Env {
            task,
            config,
            world,
            start: None,
            seed: 0,
            steps_done: 0,
            t0: 0.0,
            start_tcp: Isometry3::identity(),
            outcome: None,
        })
    }

    fn empty_world(config: &EnvConfig) -> Result<World, SimError> {
        match &config.robot {
            Some(r) => World::with_robot(config.effector, config.physics, r.clone()),
            None => World::new(config.effector, config.physics),
        }
    }

    /// Starts a new episode from the seeded start: objects placed and settled, the held object
    /// grasped and lifted.
    pub fn reset(&mut self, seed: u64) -> Result<(), SimError> {
        self.reset_observed(seed, &mut |_| {})
    }

    /// [`Env::reset`], showing every physics step of the set-up to `observer`.
    pub fn reset_observed(
        &mut self,
        seed: u64,
        observer: &mut dyn FnMut(&World),
    ) -> Result<(), SimError> {
        let mut world = Self::empty_world(&self.config)?;
        let start = self.task.sample_start(seed);
        for (spec, pose) in self.task.objects.iter().zip(&start.poses) {
            world.add_object(spec.clone(), pose);
        }
        for (spec, pose) in &start.extras {
            world.add_object(spec.clone(), pose);
        }
        if let Some(s) = &start.screen {
            world.add_screen(s.spec.clone(), s.target, s.eye, s.window, s.side)?;
        }
        world.wait(0.25, observer);
        world.grasp(self.task.held, self.task.carry_height(), observer)?;
        // The screen's schedule counts from the first step, as the episode's steps do.
        world.start_screens();
        self.t0 = world.time();
        self.start_tcp = world.robot_state().ee_pose;
        self.world = world;
        self.start = Some(start);
        self.seed = seed;
        self.steps_done = 0;
        self.outcome = None;
        Ok(())
    }

    /// Applies one action (clipped) over one control period.
    pub fn step(&mut self, action: [f64; 4]) -> Result<StepResult, SimError> {
        self.step_observed(action, &mut |_| {})
    }

    /// [`Env::step`], showing every physics step (including the final settling) to `observer`.
    pub fn step_observed(
        &mut self,
        action: [f64; 4],
        observer: &mut dyn FnMut(&World),
    ) -> Result<StepResult, SimError> {
        if self.start.is_none() {
            return Err(SimError::Config("step before reset".into()));
        }
        if self.done() {
            return Err(SimError::Config(format!(
                "the episode is over after {} steps; reset first",
                self.task.steps
            )));
        }
        let action = clip_action(action);
        let mut released = false;
        if self.steps_done == self.task.release_step() && self.world.held().is_some() {
            self.world.release();
            released = true;
        }
        let state = self.world.robot_state();
        let cur = state.ee_pose;
        let yaw = wrap_angle(yaw_of(&cur.rotation) + action[3]);
        let mut p =
            cur.translation.vector + nalgebra::Vector3::new(action[0], action[1], action[2]);
        for k in 0..3 {
            p[k] = p[k].clamp(WORKSPACE[k][0], WORKSPACE[k][1]);
        }
        // A held object may not be pushed into the table (kinematic bodies pass through it).
        if let Some(i) = self.world.held() {
            let obj = self.world.object_pose(i);
            let rest = self.task_object_rest(i);
            let min_tcp = cur.translation.z - (obj.translation.z - rest);
            p.z = p.z.max(min_tcp);
        }
        let target = Isometry3::from_parts(Translation3::from(p), gripper_down(yaw));
        let gap = if self.world.held().is_some() {
            state.gripper
        } else {
            GRIPPER_OPEN
        };
        let period = 1.0 / self.config.physics.control_hz;
        self.world.move_tool(&target, gap, period, observer);
        self.steps_done += 1;
        let done = self.done();
        if done {
            self.world.wait(self.task.settle_time, observer);
            self.outcome = Some(self.task.evaluate(&self.world));
        }
        Ok(StepResult {
            steps_done: self.steps_done,
            action,
            released,
            done,
            outcome: self.outcome.clone(),
        })
    }

    fn task_object_rest(&self, i: usize) -> f64 {
        self.world.spec(i).shape.rest_height() + 0.002
    }

    pub fn done(&self) -> bool {
        self.steps_done >= self.task.steps
    }

    pub fn steps_done(&self) -> usize {
        self.steps_done
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Simulated seconds since the first step of this episode began.
    pub fn episode_time(&self) -> f64 {
        self.world.time() - self.t0
    }

    /// World time at which the first step began.
    /// Tool pose at the start of the first step (after the grasp primitive).
    pub fn episode_start_tcp(&self) -> Isometry3<f64> {
        self.start_tcp
    }

    pub fn episode_start_time(&self) -> f64 {
        self.t0
    }

    /// The success test's result, once the episode is over.
    pub fn outcome(&self) -> Option<&Outcome> {
        self.outcome.as_ref()
    }

    pub fn task(&self) -> &Task {
        &self.task
    }

    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    pub fn world(&self) -> &World {
        &self.world
    }

    /// Joints, tool pose, gripper gap and held object.
    pub fn robot_state(&self) -> RobotState {
        self.world.robot_state()
    }

    /// World pose of each task object, in label order.
    pub fn object_poses(&self) -> Vec<(String, Isometry3<f64>)> {
        (0..self.task.objects.len())
            .map(|i| {
                (
                    self.task.objects[i].label.clone(),
                    self.world.object_pose(i),
                )
            })
            .collect()
    }

    /// RGB-D frames and instance images from each camera.
    pub fn observe(&self, renderer: &Renderer, cameras: &[Camera]) -> Vec<Rendered> {
        cameras
            .iter()
            .map(|c| self.world.render(renderer, c))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn env_is_send_and_rollouts_run_in_parallel() {
        fn send<T: Send>() {}
        send::<Env>();
        use rayon::prelude::*;
        let finals: Vec<[f64; 3]> = (0..4u64)
            .into_par_iter()
            .map(|seed| {
                let mut env = Env::new(TaskKind::BlockOnBlock, EnvConfig::default()).unwrap();
                env.reset(seed).unwrap();
                for _ in 0..3 {
                    env.step([0.05, 0.0, 0.0, 0.0]).unwrap();
                }
                let p = env.robot_state().ee_pose.translation.vector;
                [p.x, p.y, p.z]
            })
            .collect();
        // The same seed in sequence gives the same answer as in parallel.
        let mut env = Env::new(TaskKind::BlockOnBlock, EnvConfig::default()).unwrap();
        env.reset(2).unwrap();
        for _ in 0..3 {
            env.step([0.05, 0.0, 0.0, 0.0]).unwrap();
        }
        let p = env.robot_state().ee_pose.translation.vector;
        assert_eq!(finals[2], [p.x, p.y, p.z]);
    }

    #[test]
    fn actions_are_clipped_and_followed() {
        let mut env = Env::new(TaskKind::BlockOnBlock, EnvConfig::default()).unwrap();
        env.reset(1).unwrap();
        let before = env.robot_state();
        assert_eq!(before.holding.as_deref(), Some("red_cube"));
        let r = env.step([0.1, -0.1, 0.02, 1.0]).unwrap();
        assert_eq!(r.action, [0.03, -0.03, 0.02, MAX_STEP_YAW]);
        let after = env.robot_state();
        let d = after.ee_pose.translation.vector - before.ee_pose.translation.vector;
        assert!(
            (d - nalgebra::Vector3::new(0.03, -0.03, 0.02)).norm() < 2e-3,
            "{d:?}"
        );
        let dyaw = wrap_angle(yaw_of(&after.ee_pose.rotation) - yaw_of(&before.ee_pose.rotation));
        assert!((dyaw - MAX_STEP_YAW).abs() < 0.01, "{dyaw}");
        assert_eq!(
            clip_action([f64::NAN, 0.0, 0.0, -1.0]),
            [0.0, 0.0, 0.0, -MAX_STEP_YAW]
        );
    }

    #[test]
    fn object_is_released_in_the_last_steps_and_the_episode_ends() {
        let mut env = Env::new(TaskKind::BlockInBowl, EnvConfig::default()).unwrap();
        assert!(env.step([0.0; 4]).is_err());
        env.reset(3).unwrap();
        let mut released_at = None;
        for k in 0..20 {
            let r = env.step([0.0; 4]).unwrap();
            if r.released {
                released_at = Some(k);
            }
            assert_eq!(r.done, k == 19);
        }
        assert_eq!(released_at, Some(17));
        assert!(env.robot_state().holding.is_none());
        // Dropped where it was grasped, not into the bowl: the test fails.
        assert!(!env.outcome().unwrap().success);
        assert!(env.step([0.0; 4]).is_err());
    }
}

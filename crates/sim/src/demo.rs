//! Scripted demonstrators: the stand-in for the paper's VR demonstration (the arm) and for a
//! human demonstrator (the floating hand, via [`crate::world::EffectorKind::Hand`]).
//!
//! After the grasp primitive the demonstrator carries the object at a height clear of the other
//! task objects towards the goal, descends once it is above the goal, and holds still until the
//! environment releases the object; then it lifts the empty gripper away. Actions are plain
//! task-space deltas within the controller's limits, so the same episode could be produced by
//! any policy; the first steps ramp up, so the path starts smoothly from rest.

use crate::env::{Env, MAX_STEP_TRANSLATION, MAX_STEP_YAW, StepResult};
use crate::tasks::Outcome;
use crate::world::{SimError, World, wrap_angle, yaw_of};

/// Horizontal error below which the demonstrator starts its descent (metres): tight for the
/// ring, whose hole leaves the pole about 2.5 cm on every side.
fn descent_tolerance(env: &Env) -> f64 {
    match env.task().kind {
        crate::tasks::TaskKind::RingOnTower => 0.004,
        _ => 0.01,
    }
}

/// The demonstrator's next action for the current state of `env`.
pub fn scripted_action(env: &Env) -> [f64; 4] {
    let task = env.task();
    let world: &World = env.world();
    let k = env.steps_done();
    if k >= task.release_step() || world.held().is_none() {
        return [0.0, 0.0, MAX_STEP_TRANSLATION, 0.0];
    }
    let held = task.held;
    let tcp = world.robot_state().ee_pose;
    let obj = world.object_pose(held);
    let tcp_from_obj = tcp.inverse() * obj;
    let goal_obj = task.goal_pose(world);
    // Keep the object's orientation relative to the tool: where must the tool be?
    let goal_tcp = goal_obj * tcp_from_obj.inverse();
    let err = goal_tcp.translation.vector - tcp.translation.vector;
    let ramp = match k {
        0 => 0.4,
        1 => 0.75,
        _ => 1.0,
    };
    let limit = MAX_STEP_TRANSLATION * ramp;
    // Move in a straight line in the plane: scale both axes together.
    let scale = if err.x != 0.0 || err.y != 0.0 {
        (limit / err.x.abs().max(err.y.abs())).min(1.0)
    } else {
        1.0
    };
    let dx = err.x * scale;
    let dy = err.y * scale;
    let remaining = (err.x - dx).hypot(err.y - dy);
    let carry_tcp_z = tcp.translation.z + (task.carry_height() - obj.translation.z);
    let want_z = if remaining < descent_tolerance(env) {
        goal_tcp.translation.z
    } else {
        carry_tcp_z.max(goal_tcp.translation.z)
    };
    let dz = (want_z - tcp.translation.z).clamp(-limit, limit);
    let dyaw = wrap_angle(yaw_of(&goal_tcp.rotation) - yaw_of(&tcp.rotation))
        .clamp(-MAX_STEP_YAW, MAX_STEP_YAW);
    [dx, dy, dz, dyaw]
}

/// Runs a whole episode with the scripted demonstrator from `env`'s current reset.
pub fn run(env: &mut Env, observer: &mut dyn FnMut(&World)) -> Result<Outcome, SimError> {
    let mut last: Option<StepResult> = None;
    while !env.done() {
        let a = scripted_action(env);
        last = Some(env.step_observed(a, observer)?);
    }
    last.and_then(|r| r.outcome)
        .ok_or_else(|| SimError::Config("the episode ended without an outcome".into()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::EnvConfig;
    use crate::tasks::TaskKind;
    use crate::world::EffectorKind;

    #[test]
    fn demonstrator_succeeds_on_every_task_with_arm_and_hand() {
        for kind in TaskKind::ALL {
            for effector in [EffectorKind::Robot, EffectorKind::Hand] {
                let cfg = EnvConfig {
                    effector,
                    ..EnvConfig::default()
                };
                let mut env = Env::new(kind, cfg).unwrap();
                for seed in 0..3 {
                    env.reset(seed).unwrap();
                    let o = run(&mut env, &mut |_| {}).unwrap();
                    assert!(o.success, "{kind} {effector:?} seed {seed}: {}", o.detail);
                }
            }
        }
    }
}

/// Success of the scripted demonstrator over many seeds.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EvalReport {
    pub task: String,
    pub effector: String,
    pub seeds: usize,
    pub successes: usize,
    /// Seeds whose episode failed, with the success test's explanation.
    pub failures: Vec<(u64, String)>,
}

impl EvalReport {
    pub fn rate(&self) -> f64 {
        self.successes as f64 / self.seeds.max(1) as f64
    }
}

/// Runs the demonstrator on seeds `first..first + count` in parallel (one `Env` per rayon
/// task; results do not depend on the thread count). `progress` is called once per episode.
pub fn evaluate(
    kind: crate::tasks::TaskKind,
    config: &crate::env::EnvConfig,
    first: u64,
    count: usize,
    progress: &(dyn Fn() + Sync),
) -> Result<EvalReport, SimError> {
    use rayon::prelude::*;
    let outcomes: Vec<Result<(u64, Outcome), SimError>> = (first..first + count as u64)
        .into_par_iter()
        .map(|seed| {
            let mut env = Env::new(kind, config.clone())?;
            env.reset(seed)?;
            let o = run(&mut env, &mut |_| {})?;
            progress();
            Ok((seed, o))
        })
        .collect();
    let mut report = EvalReport {
        task: kind.name().to_owned(),
        effector: format!("{:?}", config.effector).to_lowercase(),
        seeds: count,
        successes: 0,
        failures: Vec::new(),
    };
    for r in outcomes {
        let (seed, o) = r?;
        if o.success {
            report.successes += 1;
        } else {
            report.failures.push((seed, o.detail));
        }
    }
    Ok(report)
}

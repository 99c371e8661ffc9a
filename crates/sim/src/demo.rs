//! Scripted demonstrators: the stand-in for the paper's VR demonstration (the arm) and for a
//! human demonstrator (the floating hand, via [`crate::world::EffectorKind::Hand`]).
//!
//! After the grasp primitive the demonstrator carries the object at a height clear of the other
//! task objects towards the goal, descends once it is above the goal, and holds still until the
//! environment releases the object; then it lifts the empty gripper away. Actions are plain
//! task-space deltas within the controller's limits, so the same episode could be produced by
//! any policy; a minimum-jerk profile makes the path start and end smoothly at rest.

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

/// Control steps of the transfer to above the goal, and of the descent onto it; with the
/// default 20-step episode this leaves one step to settle before the release at step 17.
const TRANSFER_STEPS: usize = 13;
const DESCENT_STEPS: usize = 3;

/// Minimum-jerk time scaling: position 0 → 1 with zero velocity and acceleration at both ends.
fn min_jerk(u: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
}

/// The demonstrator's next action for the current state of `env`.
///
/// The plan is a function of the episode's start tool pose and the goal, so it needs no state
/// of its own: the tool follows a minimum-jerk profile in the plane (and in yaw) from the start
/// to above the goal over [`TRANSFER_STEPS`] steps, then a minimum-jerk descent over
/// [`DESCENT_STEPS`]. Each action is the step from where the tool *is* to where the plan says
/// it should be next, clipped to the controller's limits (long transfers lag, then catch up),
/// and the descent waits until the object is above the goal.
pub fn scripted_action(env: &Env) -> [f64; 4] {
    let task = env.task();
    let world: &World = env.world();
    let k = env.steps_done();
    if k >= task.release_step() || world.held().is_none() {
        return [0.0, 0.0, MAX_STEP_TRANSLATION, 0.0];
    }
    let held = task.held;
    let tcp = world.robot_state().ee_pose;
    let start = env.episode_start_tcp();
    let obj = world.object_pose(held);
    let tcp_from_obj = tcp.inverse() * obj;
    let goal_obj = task.goal_pose(world);
    // Keep the object's pose relative to the tool: where must the tool be?
    let goal_tcp = goal_obj * tcp_from_obj.inverse();
    let (p, s0, g) = (
        tcp.translation.vector,
        start.translation.vector,
        goal_tcp.translation.vector,
    );
    let s = min_jerk((k + 1) as f64 / TRANSFER_STEPS as f64);
    let plan = s0 + (g - s0) * s;
    let (ex, ey) = (plan.x - p.x, plan.y - p.y);
    // Move in a straight line in the plane: scale both axes together.
    let biggest = ex.abs().max(ey.abs());
    let scale = if biggest > MAX_STEP_TRANSLATION {
        MAX_STEP_TRANSLATION / biggest
    } else {
        1.0
    };
    let (dx, dy) = (ex * scale, ey * scale);
    let remaining = (g.x - p.x - dx).hypot(g.y - p.y - dy);
    let carry_z = p.z + (task.carry_height() - obj.translation.z);
    let want_z = if k + 1 > TRANSFER_STEPS && remaining < descent_tolerance(env) {
        let u = (k + 1 - TRANSFER_STEPS) as f64 / DESCENT_STEPS as f64;
        carry_z.max(g.z) + (g.z - carry_z.max(g.z)) * min_jerk(u)
    } else {
        carry_z.max(g.z)
    };
    let dz = (want_z - p.z).clamp(-MAX_STEP_TRANSLATION, MAX_STEP_TRANSLATION);
    let yaw0 = yaw_of(&start.rotation);
    let plan_yaw = yaw0 + wrap_angle(yaw_of(&goal_tcp.rotation) - yaw0) * s;
    let dyaw = wrap_angle(plan_yaw - yaw_of(&tcp.rotation)).clamp(-MAX_STEP_YAW, MAX_STEP_YAW);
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

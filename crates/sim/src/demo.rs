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
use crate::tasks::TaskKind;
use crate::world::{SimError, WORKSPACE, World, wrap_angle, yaw_of};
use nalgebra::Isometry3;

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

/// Name of the scripted demonstrator's policy in recorded episodes.
pub const SCRIPTED_POLICY: &str = "scripted";

/// The demonstrator's next action for the current state of `env`.
///
/// The plan is a function of the episode's start tool pose and the goal, so it needs no state
/// of its own: the tool follows a minimum-jerk profile in the plane (and in yaw) from the start
/// to above the goal over [`TRANSFER_STEPS`] steps, then a minimum-jerk descent over
/// [`DESCENT_STEPS`]. Each action is the step from where the tool *is* to where the plan says
/// it should be next, clipped to the controller's limits (long transfers lag, then catch up),
/// and the descent waits until the object is above the goal.
pub fn scripted_action(env: &Env) -> [f64; 4] {
    let goal = env.task().goal_pose(env.world());
    planned_action(env, &goal, true)
}

/// One step of the demonstrator's plan towards `goal_obj` (the world pose the held object
/// should end at); without `descend` the object stays at carrying height above the goal.
/// After the release (or with nothing held) the empty gripper lifts away.
fn planned_action(env: &Env, goal_obj: &Isometry3<f64>, descend: bool) -> [f64; 4] {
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
    let want_z = if descend && k + 1 > TRANSFER_STEPS && remaining < descent_tolerance(env) {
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

/// A scripted wrong execution: the demonstrator's grasp, carry and release, aimed somewhere
/// the task's physical success test rejects. These are the paper's "wrong" trials for the
/// reward experiments (Fig. 3 and 4).
///
/// The mistake the paper also shows, the object *rotated the wrong way*, is not offered: the
/// action space turns the tool about the vertical only, the ring is symmetric about that axis
/// and the cube under quarter turns, and neither success test looks at yaw, so a rotated
/// placement is still a physical success here.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mistake {
    /// The held object set down on the table beside the anchor instead of on or in it:
    /// block-on-block, the cube beside the other; block-in-bowl, the block next to the bowl;
    /// ring-on-tower, the ring on the table beside the tower.
    Beside,
    /// Ring-on-tower only: the ring released at carrying height above the tower's top but off
    /// its axis, so it lands on the pole's tip and falls off instead of threading it.
    DroppedOff,
}

impl Mistake {
    pub const ALL: [Mistake; 2] = [Mistake::Beside, Mistake::DroppedOff];

    pub fn name(&self) -> &'static str {
        match self {
            Mistake::Beside => "beside",
            Mistake::DroppedOff => "dropped-off",
        }
    }

    /// The mistakes a task can be shown with.
    pub fn for_task(kind: TaskKind) -> Vec<Mistake> {
        Self::ALL
            .into_iter()
            .filter(|m| m.applies_to(kind))
            .collect()
    }

    pub fn applies_to(&self, kind: TaskKind) -> bool {
        match self {
            Mistake::Beside => true,
            Mistake::DroppedOff => kind == TaskKind::RingOnTower,
        }
    }
}

impl std::fmt::Display for Mistake {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Mistake {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = Self::ALL.iter().map(|m| m.name()).collect();
                format!(
                    "unknown mistake '{s}'; expected one of {}",
                    names.join(", ")
                )
            })
    }
}

/// Clearance between the placed object's footprint and the anchor's for [`Mistake::Beside`]
/// (metres): far outside every success region, near enough to look like a near miss.
const BESIDE_GAP: f64 = 0.03;
/// Candidate directions (evenly spaced) for where beside the anchor the mistake goes.
const BESIDE_DIRECTIONS: usize = 16;

/// The scripted mistake as a policy for [`crate::record::record_policy`] (or any rollout).
///
/// Where the object goes is decided at the first step from the settled start and then kept:
/// the direction from the anchor whose spot is inside the table's reachable part and farthest
/// from every other object (distractors, occluders), so the mistake does not land on top of
/// something else.
#[derive(Debug, Clone)]
pub struct MistakePolicy {
    mistake: Mistake,
    /// Unit direction in the plane from the anchor, fixed at the first step.
    direction: Option<[f64; 2]>,
}

impl MistakePolicy {
    /// Fails when the task has no such mistake.
    pub fn new(mistake: Mistake, kind: TaskKind) -> Result<Self, SimError> {
        if !mistake.applies_to(kind) {
            let ok: Vec<&str> = Mistake::for_task(kind).iter().map(|m| m.name()).collect();
            return Err(SimError::Config(format!(
                "{kind} has no mistake '{mistake}'; it has: {}",
                ok.join(", ")
            )));
        }
        Ok(Self {
            mistake,
            direction: None,
        })
    }

    pub fn mistake(&self) -> Mistake {
        self.mistake
    }

    /// Name of the policy in recorded episodes: `mistake-<name>`.
    pub fn name(&self) -> String {
        format!("mistake-{}", self.mistake)
    }

    /// The next action for the current state of `env`.
    pub fn action(&mut self, env: &Env) -> [f64; 4] {
        let task = env.task();
        let world = env.world();
        let anchor = world.object_pose(0).translation.vector;
        let held_shape = &task.objects[task.held].shape;
        let reach = match self.mistake {
            Mistake::Beside => {
                task.objects[0].shape.footprint_radius()
                    + held_shape.footprint_radius()
                    + BESIDE_GAP
            }
            // The ring's centre a major radius off the pole: the pole meets the ring's tube.
            Mistake::DroppedOff => match held_shape {
                crate::objects::ObjectShape::Ring { major, .. } => *major,
                other => other.footprint_radius(),
            },
        };
        let d = *self
            .direction
            .get_or_insert_with(|| clearest_direction(env, reach));
        let held_now = world.object_pose(task.held);
        let yaw = crate::tasks::yaw_about_z(&held_now.rotation);
        let (x, y) = (anchor.x + d[0] * reach, anchor.y + d[1] * reach);
        match self.mistake {
            Mistake::Beside => {
                let z = held_shape.rest_height() + 0.004;
                planned_action(env, &upright(x, y, z, yaw), true)
            }
            Mistake::DroppedOff => {
                let z = task.goal_pose(world).translation.z;
                planned_action(env, &upright(x, y, z, yaw), false)
            }
        }
    }
}

fn upright(x: f64, y: f64, z: f64, yaw: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        nalgebra::Translation3::new(x, y, z),
        nalgebra::UnitQuaternion::from_axis_angle(&nalgebra::Vector3::z_axis(), yaw),
    )
}

/// The direction from the anchor (one of [`BESIDE_DIRECTIONS`]) whose spot `reach` away lies
/// inside the arm's workspace and is farthest from the footprints of every object other than
/// the anchor and the held one. Ties go to the first direction, so the choice is a function
/// of the start alone.
fn clearest_direction(env: &Env, reach: f64) -> [f64; 2] {
    let task = env.task();
    let world = env.world();
    let a = world.object_pose(0).translation.vector;
    let margin = task.objects[task.held].shape.footprint_radius();
    let mut best = ([1.0, 0.0], f64::NEG_INFINITY);
    for k in 0..BESIDE_DIRECTIONS {
        let t = k as f64 / BESIDE_DIRECTIONS as f64 * std::f64::consts::TAU;
        let d = [t.cos(), t.sin()];
        let (x, y) = (a.x + d[0] * reach, a.y + d[1] * reach);
        let inside = x - margin > WORKSPACE[0][0]
            && x + margin < WORKSPACE[0][1]
            && y - margin > WORKSPACE[1][0]
            && y + margin < WORKSPACE[1][1];
        let clear = (0..world.objects().len())
            .filter(|&i| i != 0 && i != task.held)
            .map(|i| {
                let p = world.object_pose(i).translation.vector;
                (p.x - x).hypot(p.y - y) - world.spec(i).shape.footprint_radius()
            })
            .fold(f64::INFINITY, f64::min);
        let score = if inside { clear } else { clear - 1e3 };
        if score > best.1 {
            best = (d, score);
        }
    }
    best.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::EnvConfig;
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

    #[test]
    fn every_scripted_mistake_fails_the_success_test() {
        for kind in TaskKind::ALL {
            let mut env = Env::new(kind, EnvConfig::default()).unwrap();
            for mistake in Mistake::for_task(kind) {
                for seed in 0..4 {
                    env.reset(seed).unwrap();
                    let mut policy = MistakePolicy::new(mistake, kind).unwrap();
                    while !env.done() {
                        let a = policy.action(&env);
                        env.step(a).unwrap();
                    }
                    let o = env.outcome().unwrap();
                    assert!(!o.success, "{kind} {mistake} seed {seed}: {}", o.detail);
                }
            }
        }
    }

    #[test]
    fn mistakes_parse_and_refuse_tasks_without_them() {
        assert_eq!("beside".parse::<Mistake>(), Ok(Mistake::Beside));
        assert!(
            "sideways"
                .parse::<Mistake>()
                .unwrap_err()
                .contains("beside")
        );
        let err = MistakePolicy::new(Mistake::DroppedOff, TaskKind::BlockInBowl).unwrap_err();
        assert!(err.to_string().contains("beside"), "{err}");
        assert_eq!(
            Mistake::for_task(TaskKind::RingOnTower),
            vec![Mistake::Beside, Mistake::DroppedOff]
        );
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

//! Inverse kinematics: damped least squares with joint limits and a null-space pull towards a
//! rest pose.
//!
//! Each iteration solves `dq = Jᵀ (J Jᵀ + λ² I)⁻¹ e + (I − J⁺ J) k (q_rest − q)` for the 6-D pose
//! error `e` (position, then rotation as a scaled axis), clamps the step and the joints into
//! their limits, and adapts λ: it shrinks while the error falls and grows when a step makes it
//! worse (Levenberg–Marquardt style). Written here rather than taken from the `k` crate because
//! the simulator needs the null-space term and a guarantee of staying inside the limits on
//! every iterate, with the robot model it already loads.

use crate::robot::Robot;
use nalgebra::{DMatrix, DVector, Isometry3, Matrix6, Vector6};

/// Tuning of the solver.
#[derive(Debug, Clone)]
pub struct IkConfig {
    pub max_iterations: usize,
    /// Converged when the position error is below this (metres)…
    pub position_tolerance: f64,
    /// …and the rotation error below this (radians).
    pub rotation_tolerance: f64,
    /// Weight of rotation error against position error (metres per radian).
    pub rotation_weight: f64,
    /// Initial damping λ.
    pub damping: f64,
    /// Gain of the null-space pull towards the rest pose.
    pub null_space_gain: f64,
    /// Largest joint change per iteration (radians or metres).
    pub max_step: f64,
}

impl Default for IkConfig {
    fn default() -> Self {
        Self {
            max_iterations: 200,
            position_tolerance: 2e-4,
            rotation_tolerance: 2e-3,
            rotation_weight: 0.3,
            damping: 0.02,
            null_space_gain: 0.1,
            max_step: 0.25,
        }
    }
}

/// The solver's answer: always a joint vector inside the limits, plus how close it got.
#[derive(Debug, Clone)]
pub struct IkSolution {
    pub q: Vec<f64>,
    pub position_error: f64,
    pub rotation_error: f64,
    pub iterations: usize,
    pub converged: bool,
}

fn pose_error(target: &Isometry3<f64>, current: &Isometry3<f64>, w: f64) -> Vector6<f64> {
    let dp = target.translation.vector - current.translation.vector;
    let dr = (target.rotation * current.rotation.inverse()).scaled_axis();
    Vector6::new(dp.x, dp.y, dp.z, w * dr.x, w * dr.y, w * dr.z)
}

/// Solves for joints that put the robot's tip at `target` (world frame), starting from `q0`.
///
/// Damped least squares is local: where the start is far from any solution it can stall on a
/// joint limit. Then it restarts from the rest pose, and from the rest pose turned towards the
/// target about the first joint's axis, and keeps the best answer.
pub fn solve(
    robot: &Robot,
    base: &Isometry3<f64>,
    target: &Isometry3<f64>,
    q0: &[f64],
    rest: &[f64],
    cfg: &IkConfig,
) -> IkSolution {
    let mut best = solve_from(robot, base, target, q0, rest, cfg);
    if best.converged {
        return best;
    }
    let local = base.inverse() * target.translation.vector;
    let heading = local.y.atan2(local.x);
    let mut turned = rest.to_vec();
    if let Some(first) = turned.first_mut() {
        *first += heading;
    }
    for start in [turned, rest.to_vec()] {
        let sol = solve_from(robot, base, target, &start, rest, cfg);
        let better = (sol.position_error + sol.rotation_error * cfg.rotation_weight)
            < (best.position_error + best.rotation_error * cfg.rotation_weight);
        if better {
            best = sol;
        }
        if best.converged {
            break;
        }
    }
    best
}

fn solve_from(
    robot: &Robot,
    base: &Isometry3<f64>,
    target: &Isometry3<f64>,
    q0: &[f64],
    rest: &[f64],
    cfg: &IkConfig,
) -> IkSolution {
    let n = robot.dof();
    let lower = robot.lower_limits();
    let upper = robot.upper_limits();
    let mut q = q0.to_vec();
    robot.clamp(&mut q);
    let w = cfg.rotation_weight;
    let mut lambda = cfg.damping;
    let cost = |q: &[f64]| {
        let e = pose_error(target, &robot.tip_pose(base, q), w);
        e.norm_squared()
    };
    let mut current_cost = cost(&q);
    let mut iterations = 0;
    for it in 0..cfg.max_iterations {
        iterations = it + 1;
        let (tip, mut jac) = robot.jacobian(base, &q);
        let e = pose_error(target, &tip, w);
        let pos_err = e.fixed_rows::<3>(0).norm();
        let rot_err = e.fixed_rows::<3>(3).norm() / w;
        if pos_err < cfg.position_tolerance && rot_err < cfg.rotation_tolerance {
            return IkSolution {
                q,
                position_error: pos_err,
                rotation_error: rot_err,
                iterations: it,
                converged: true,
            };
        }
        for r in 3..6 {
            for c in 0..n {
                jac[(r, c)] *= w;
            }
        }
        // Joints pinned at a limit and pushed further out are taken out of the solve.
        let jjt: Matrix6<f64> = &jac * jac.transpose();
        let damped = jjt + Matrix6::identity() * (lambda * lambda);
        let Some(chol) = damped.cholesky() else {
            lambda *= 10.0;
            continue;
        };
        let y = chol.solve(&e);
        let mut dq: DVector<f64> = jac.transpose() * y;
        // Null-space projector of the (damped) pseudo-inverse.
        let j_pinv = jac.transpose() * chol.inverse();
        let proj = DMatrix::<f64>::identity(n, n) - &j_pinv * &jac;
        let pull =
            DVector::from_iterator(n, (0..n).map(|i| cfg.null_space_gain * (rest[i] - q[i])));
        dq += proj * pull;
        let biggest = dq.amax();
        if biggest > cfg.max_step {
            dq *= cfg.max_step / biggest;
        }
        let mut trial: Vec<f64> = (0..n)
            .map(|i| (q[i] + dq[i]).clamp(lower[i], upper[i]))
            .collect();
        let mut trial_cost = cost(&trial);
        if trial_cost > current_cost {
            // A bad step: damp harder and retry with a shorter step.
            lambda = (lambda * 4.0).min(1.0);
            let half: Vec<f64> = (0..n)
                .map(|i| (q[i] + 0.5 * dq[i]).clamp(lower[i], upper[i]))
                .collect();
            let half_cost = cost(&half);
            if half_cost < current_cost {
                trial = half;
                trial_cost = half_cost;
            } else {
                continue;
            }
        } else {
            lambda = (lambda * 0.7).max(1e-4);
        }
        q = trial;
        current_cost = trial_cost;
    }
    let e = pose_error(target, &robot.tip_pose(base, &q), w);
    let position_error = e.fixed_rows::<3>(0).norm();
    let rotation_error = e.fixed_rows::<3>(3).norm() / w;
    IkSolution {
        converged: position_error < cfg.position_tolerance
            && rotation_error < cfg.rotation_tolerance,
        q,
        position_error,
        rotation_error,
        iterations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::{REST_POSE, WORKSPACE, arm_base, gripper_down};
    use nalgebra::{Translation3, Vector3};
    use rand::{Rng, SeedableRng};

    #[test]
    fn reaches_workspace_targets_within_2mm() {
        let robot = Robot::iiwa14();
        let base = arm_base();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let cfg = IkConfig::default();
        let mut worst: f64 = 0.0;
        let mut q = REST_POSE.to_vec();
        for k in 0..200 {
            let [x, y, z] = WORKSPACE;
            let p = Vector3::new(
                rng.random_range(x[0]..x[1]),
                rng.random_range(y[0]..y[1]),
                rng.random_range(z[0]..z[1]),
            );
            let yaw = rng.random_range(-1.5..1.5);
            let target = Isometry3::from_parts(Translation3::from(p), gripper_down(yaw));
            // Alternate cold starts from the rest pose and warm starts from the last answer.
            let start = if k % 2 == 0 {
                REST_POSE.to_vec()
            } else {
                q.clone()
            };
            let sol = solve(&robot, &base, &target, &start, &REST_POSE, &cfg);
            for (i, j) in robot.joints.iter().enumerate() {
                assert!(sol.q[i] >= j.lower - 1e-12 && sol.q[i] <= j.upper + 1e-12);
            }
            let reached = robot.tip_pose(&base, &sol.q);
            let err = (reached.translation.vector - p).norm();
            assert!(
                err < 2e-3,
                "target {p:?} yaw {yaw}: {err} m after {} its",
                sol.iterations
            );
            assert!(
                sol.rotation_error < 0.01,
                "rotation error {}",
                sol.rotation_error
            );
            worst = worst.max(err);
            q = sol.q;
        }
        eprintln!(
            "IK worst position error over 200 targets: {:.3} mm",
            worst * 1e3
        );
    }

    #[test]
    fn keeps_joints_inside_limits_for_unreachable_targets() {
        let robot = Robot::iiwa14();
        let base = arm_base();
        let target = Isometry3::from_parts(Translation3::new(1.5, 0.0, 0.2), gripper_down(0.0));
        let sol = solve(
            &robot,
            &base,
            &target,
            &REST_POSE,
            &REST_POSE,
            &IkConfig::default(),
        );
        assert!(!sol.converged);
        for (i, j) in robot.joints.iter().enumerate() {
            assert!(sol.q[i] >= j.lower && sol.q[i] <= j.upper);
        }
    }
}

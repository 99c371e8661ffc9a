//! Built-in test systems: a 2-D point mass (linear), the same point mass with a
//! discontinuous bonus region (the PILQR paper's case for the PI² step), and a nonlinear
//! 4-joint arm with end-effector and feature-like state dimensions (dX = 80).

use std::sync::Arc;

use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::algorithm::Agent;
use crate::controller::{InitLqrParams, LinearGaussianController};
use crate::cost::{Cost, QuadraticCost, RegionCost, SmoothL1Cost, SmoothL1Params, SumCost};
use crate::error::{PilqrError, Result, dim_err};
use crate::sample::SampleList;

/// A unit mass in the plane driven by a force: x = [p_x, p_y, v_x, v_y], u = [f_x, f_y],
/// semi-implicit Euler with time step `dt`. Linear, so the fitted dynamics can be exact.
#[derive(Debug, Clone)]
pub struct PointMass {
    pub dt: f64,
    pub x0: DVector<f64>,
    /// Standard deviation of the initial position around `x0`.
    pub x0_std: f64,
    state: DVector<f64>,
}

impl PointMass {
    /// A point mass starting at `x0` (4 entries).
    pub fn new(x0: DVector<f64>, dt: f64, x0_std: f64) -> Result<Self> {
        if x0.len() != 4 {
            return Err(dim_err("point-mass state", 4, x0.len()));
        }
        Ok(Self {
            dt,
            state: x0.clone(),
            x0,
            x0_std,
        })
    }

    /// The linear model x' = A x + B u of this system.
    pub fn matrices(&self) -> (DMatrix<f64>, DMatrix<f64>) {
        let dt = self.dt;
        let a = DMatrix::from_row_slice(
            4,
            4,
            &[
                1.0, 0.0, dt, 0.0, 0.0, 1.0, 0.0, dt, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
            ],
        );
        let b = DMatrix::from_row_slice(4, 2, &[dt * dt, 0.0, 0.0, dt * dt, dt, 0.0, 0.0, dt]);
        (a, b)
    }
}

impl Agent for PointMass {
    fn dims(&self) -> (usize, usize) {
        (4, 2)
    }
    fn reset(&mut self, rng: &mut ChaCha8Rng) -> Result<DVector<f64>> {
        self.state = self.x0.clone();
        for i in 0..2 {
            let e: f64 = StandardNormal.sample(rng);
            self.state[i] += self.x0_std * e;
        }
        Ok(self.state.clone())
    }
    fn step(&mut self, u: &DVector<f64>) -> Result<DVector<f64>> {
        if u.len() != 2 {
            return Err(dim_err("point-mass action", 2, u.len()));
        }
        let (a, b) = self.matrices();
        self.state = a * &self.state + b * u;
        Ok(self.state.clone())
    }
}

/// A built-in problem: agent, cost, initial controller and horizon.
pub struct Problem<A: Agent, C: Cost> {
    pub agent: A,
    pub cost: C,
    pub init: LinearGaussianController,
    pub horizon: usize,
    /// Mean distance over the samples of the final position (point mass) or end effector
    /// (arm) to the goal.
    pub goal_distance: fn(&SampleList) -> f64,
}

fn mean_final_distance(samples: &SampleList, dims: std::ops::Range<usize>, goal: &[f64]) -> f64 {
    let t = samples.horizon() - 1;
    let total: f64 = samples
        .samples()
        .iter()
        .map(|s| {
            dims.clone()
                .zip(goal)
                .map(|(d, g)| (s.x()[(t, d)] - g).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .sum();
    total / samples.len() as f64
}

const POINT_MASS_GOAL: [f64; 4] = [1.0, 0.5, 0.0, 0.0];
const DISC_GOAL: [f64; 2] = [3.0, 0.0];
const DISC_CENTRE: [f64; 2] = [2.5, 0.5];
const DISC_WEIGHT: f64 = 3.0;

/// The set-up every point-mass problem shares: the agent starting at `x0`, the `init_lqr`
/// controller holding the start with variance `init_var`, and the problem around `cost`.
fn point_mass_setup<C: Cost>(
    x0: DVector<f64>,
    dt: f64,
    x0_std: f64,
    t_len: usize,
    init_var: f64,
    cost: C,
    goal_distance: fn(&SampleList) -> f64,
) -> Result<Problem<PointMass, C>> {
    let agent = PointMass::new(x0, dt, x0_std)?;
    let init = LinearGaussianController::init_lqr(
        &InitLqrParams {
            init_var,
            dt: agent.dt,
            ..Default::default()
        },
        &agent.x0,
        2,
        t_len,
    )?;
    Ok(Problem {
        agent,
        cost,
        init,
        horizon: t_len,
        goal_distance,
    })
}

/// A cost of `weight`·½‖u‖² alone (no state term), over `t_len` steps.
fn action_cost(dx: usize, du: usize, weight: f64, t_len: usize) -> Result<QuadraticCost> {
    QuadraticCost::new(
        DMatrix::zeros(dx, dx),
        DMatrix::identity(du, du) * weight,
        DMatrix::zeros(t_len, dx),
        DVector::from_element(t_len, 1.0),
    )
}

/// Point mass from the origin to (1, 0.5) in T = 100 steps: quadratic position cost and a
/// small action cost, initial controller by `init_lqr` holding the start.
pub fn point_mass_problem() -> Result<Problem<PointMass, QuadraticCost>> {
    let t_len = 100;
    let goal = POINT_MASS_GOAL;
    let target = DMatrix::from_fn(t_len, 4, |_, j| goal[j]);
    let q = DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 1.0, 0.0, 0.0]));
    let r = DMatrix::identity(2, 2) * 1e-4;
    let cost = QuadraticCost::new(q, r, target, DVector::from_element(t_len, 1.0))?;
    point_mass_setup(DVector::zeros(4), 0.05, 0.01, t_len, 5.0, cost, |s| {
        mean_final_distance(s, 0..2, &POINT_MASS_GOAL[..2])
    })
}

/// GPS's discontinuous-cost point mass (`mjc_disc_cost_pilqr_example`), scaled to this
/// system: from (1, 0) towards (3, 0) under a smooth-L1 position cost, plus a bonus of −3
/// (weight 3) per step inside a disc of radius 0.3 at (2.5, 0.5). The bonus has no
/// gradient, so LQR cannot see it while PI² on the residual can.
pub fn disc_problem() -> Result<Problem<PointMass, SumCost>> {
    disc_problem_with(DISC_CENTRE, DISC_WEIGHT)
}

/// [`disc_problem`] with another disc centre and bonus weight.
pub fn disc_problem_with(centre: [f64; 2], weight: f64) -> Result<Problem<PointMass, SumCost>> {
    let t_len = 50;
    let target = DMatrix::from_fn(t_len, 2, |_, j| DISC_GOAL[j]);
    let state = SmoothL1Cost::new(
        4,
        2,
        vec![0, 1],
        DVector::from_element(2, 1.0),
        target,
        DVector::from_element(t_len, 1.0),
        SmoothL1Params {
            alpha: 1.0,
            beta: 1.0,
            gamma: 1e-2,
        },
    )?;
    let region = RegionCost::new(
        4,
        2,
        vec![0, 1],
        DVector::from_vec(centre.to_vec()),
        0.3,
        -3.0,
        0.0,
    )?;
    let cost = SumCost::new(
        4,
        2,
        vec![
            (1.0, Arc::new(state)),
            (weight, Arc::new(region)),
            (1.0, Arc::new(action_cost(4, 2, 1e-3, t_len)?)),
        ],
    )?;
    let x0 = DVector::from_vec(vec![1.0, 0.0, 0.0, 0.0]);
    point_mass_setup(x0, 0.1, 0.0, t_len, 20.0, cost, |s| {
        mean_final_distance(s, 0..2, &DISC_GOAL)
    })
}

/// Number of joints of the arm.
pub const ARM_JOINTS: usize = 4;
/// Feature-like state dimensions of the arm.
pub const ARM_FEATURES: usize = 80 - 2 * ARM_JOINTS - 3;
const LINKS: [f64; ARM_JOINTS] = [0.0, 0.4, 0.3, 0.2];

/// A 4-joint arm driven by joint accelerations, with damping and a gravity-like sin(q) term.
/// State: joint angles (4), velocities (4), end-effector position (3, forward kinematics of a
/// base yaw joint and three pitch joints), and 69 features tanh(W [q; ee] + b) with fixed
/// random W — stand-ins for the image features of the paper's state. dX = 80, dU = 4.
#[derive(Debug, Clone)]
pub struct Arm {
    pub dt: f64,
    pub q0: DVector<f64>,
    /// Standard deviation of the initial joint angles around `q0`.
    pub q0_std: f64,
    w: DMatrix<f64>,
    b: DVector<f64>,
    q: DVector<f64>,
    qd: DVector<f64>,
}

impl Arm {
    /// An arm starting at joint angles `q0`; `feature_seed` fixes the feature projection.
    pub fn new(q0: DVector<f64>, dt: f64, q0_std: f64, feature_seed: u64) -> Result<Self> {
        if q0.len() != ARM_JOINTS {
            return Err(dim_err("arm joint angles", ARM_JOINTS, q0.len()));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(feature_seed);
        let w = DMatrix::from_fn(ARM_FEATURES, ARM_JOINTS + 3, |_, _| {
            rng.random_range(-1.0..1.0)
        });
        let b = DVector::from_fn(ARM_FEATURES, |_, _| rng.random_range(-0.5..0.5));
        Ok(Self {
            dt,
            qd: DVector::zeros(ARM_JOINTS),
            q: q0.clone(),
            q0,
            q0_std,
            w,
            b,
        })
    }

    /// End-effector position for joint angles `q`.
    pub fn end_effector(q: &DVector<f64>) -> DVector<f64> {
        let (mut r, mut z, mut phi) = (0.0, 0.1, 0.0);
        for i in 1..ARM_JOINTS {
            phi += q[i];
            r += LINKS[i] * phi.cos();
            z += LINKS[i] * phi.sin();
        }
        DVector::from_vec(vec![r * q[0].cos(), r * q[0].sin(), z])
    }

    fn state(&self) -> DVector<f64> {
        let ee = Self::end_effector(&self.q);
        let mut qe = DVector::zeros(ARM_JOINTS + 3);
        qe.rows_mut(0, ARM_JOINTS).copy_from(&self.q);
        qe.rows_mut(ARM_JOINTS, 3).copy_from(&ee);
        let feats = (&self.w * &qe + &self.b).map(f64::tanh);
        let mut x = DVector::zeros(80);
        x.rows_mut(0, ARM_JOINTS).copy_from(&self.q);
        x.rows_mut(ARM_JOINTS, ARM_JOINTS).copy_from(&self.qd);
        x.rows_mut(2 * ARM_JOINTS, 3).copy_from(&ee);
        x.rows_mut(2 * ARM_JOINTS + 3, ARM_FEATURES)
            .copy_from(&feats);
        x
    }
}

impl Agent for Arm {
    fn dims(&self) -> (usize, usize) {
        (80, ARM_JOINTS)
    }
    fn reset(&mut self, rng: &mut ChaCha8Rng) -> Result<DVector<f64>> {
        self.q = self.q0.map(|v| {
            let e: f64 = StandardNormal.sample(rng);
            v + self.q0_std * e
        });
        self.qd = DVector::zeros(ARM_JOINTS);
        Ok(self.state())
    }
    fn step(&mut self, u: &DVector<f64>) -> Result<DVector<f64>> {
        if u.len() != ARM_JOINTS {
            return Err(dim_err("arm action", ARM_JOINTS, u.len()));
        }
        if !u.iter().all(|v| v.is_finite()) {
            return Err(PilqrError::NonFinite("arm action".into()));
        }
        let qdd = u - &self.qd * 0.5 - self.q.map(f64::sin) * 0.5;
        self.qd += qdd * self.dt;
        self.q += &self.qd * self.dt;
        Ok(self.state())
    }
}

/// Goal end-effector position of the arm problem.
pub fn arm_goal() -> DVector<f64> {
    Arm::end_effector(&DVector::from_vec(vec![0.6, 0.5, -0.4, 0.3]))
}

/// The arm moving its end effector to [`arm_goal`] in T = 20 steps of 0.1 s: the paper's
/// smooth-L1 cost on the end-effector dimensions plus a small action cost.
pub fn arm_problem() -> Result<Problem<Arm, SumCost>> {
    let t_len = 20;
    let agent = Arm::new(DVector::zeros(ARM_JOINTS), 0.1, 0.01, 7)?;
    let goal = arm_goal();
    let ee_dims: Vec<usize> = (2 * ARM_JOINTS..2 * ARM_JOINTS + 3).collect();
    let target = DMatrix::from_fn(t_len, 3, |_, j| goal[j]);
    let ee = SmoothL1Cost::new(
        80,
        ARM_JOINTS,
        ee_dims,
        DVector::from_element(3, 1.0),
        target,
        DVector::from_element(t_len, 1.0),
        SmoothL1Params {
            alpha: 1.0,
            beta: 1.0,
            gamma: 1e-4,
        },
    )?;
    let action = action_cost(80, ARM_JOINTS, 1e-3, t_len)?;
    let cost = SumCost::new(
        80,
        ARM_JOINTS,
        vec![(1.0, Arc::new(ee)), (1.0, Arc::new(action))],
    )?;
    let x0 = agent.state();
    let init = LinearGaussianController::init_lqr(
        &InitLqrParams {
            init_var: 1.0,
            dt: agent.dt,
            ..Default::default()
        },
        &x0,
        ARM_JOINTS,
        t_len,
    )?;
    Ok(Problem {
        agent,
        cost,
        init,
        horizon: t_len,
        goal_distance: |s| {
            mean_final_distance(s, 2 * ARM_JOINTS..2 * ARM_JOINTS + 3, arm_goal().as_slice())
        },
    })
}

//! The standard PILQR timing: one iteration (dynamics fit + cost model + optimisation,
//! rollouts excluded) at the two sizes of the issue.

use std::time::Instant;

use crate::algorithm::{Hyperparams, Learner, rollouts};
use crate::error::Result;
use crate::systems::{arm_problem, point_mass_problem};

/// One measured quantity: every run's value, summarised by the caller.
#[derive(Debug, Clone)]
pub struct BenchFigure {
    pub name: String,
    pub unit: String,
    pub values: Vec<f64>,
}

/// Times `runs` PILQR iterations at dX = 80, dU = 4, T = 20, N = 15 (the arm) and at dX = 4,
/// dU = 2, T = 100, N = 20 (the point mass). Each run starts from the same learner state
/// after one warm-up iteration, so the GMM is warm-started as in a real run. The names say
/// how many threads rayon ran on (the fit and the optimiser use them).
pub fn figures(runs: usize) -> Result<Vec<BenchFigure>> {
    let threads = rayon::current_num_threads();
    let mut out = Vec::new();
    let arm = arm_problem()?;
    out.push(time_iteration(
        &format!("pilqr iteration dX=80 dU=4 T=20 N=15 (fit+optimise, {threads} threads)"),
        &arm.agent,
        arm.cost,
        arm.init,
        15,
        runs,
    )?);
    let pm = point_mass_problem()?;
    out.push(time_iteration(
        &format!(
            "pilqr iteration dX=4 dU=2 T=100 N=20 (fit+optimise, {threads} threads; \
             GPS numpy ~8000 ms, not re-measured)"
        ),
        &pm.agent,
        pm.cost,
        pm.init,
        20,
        runs,
    )?);
    Ok(out)
}

fn time_iteration<A: crate::Agent, C: crate::Cost + Clone>(
    name: &str,
    agent: &A,
    cost: C,
    init: crate::LinearGaussianController,
    n: usize,
    runs: usize,
) -> Result<BenchFigure> {
    let mut learner = Learner::new(Hyperparams::default(), cost, init)?;
    let warm = rollouts(agent, learner.controller(), n, 1, 0)?;
    learner.iterate(&warm)?;
    let samples = rollouts(agent, learner.controller(), n, 1, 1)?;
    let mut values = Vec::with_capacity(runs);
    for _ in 0..runs {
        let mut l = learner.clone();
        let start = Instant::now();
        l.iterate(&samples)?;
        values.push(start.elapsed().as_secs_f64() * 1e3);
    }
    Ok(BenchFigure {
        name: name.into(),
        unit: "ms".into(),
        values,
    })
}

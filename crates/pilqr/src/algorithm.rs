//! The iteration loop (GPS `AlgorithmTrajOptPILQR`): fit dynamics to the samples, build the
//! cost model, adapt the per-step KL step with the 'res_percent' rule, and update the
//! controller; plus the agent interface and parallel rollouts.

use std::time::Instant;

use nalgebra::{DMatrix, DVector};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::controller::LinearGaussianController;
use crate::cost::{Cost, CostExpansion};
use crate::dynamics::{GmmPrior, GmmPriorParams, fit_dynamics, fit_initial_state};
use crate::error::{PilqrError, Result, dim_err};
use crate::sample::{Sample, SampleList};
use crate::traj_opt::{
    LqrKl, LqrParams, Pi2, Pi2Params, Pilqr, TrajInfo, TrajOptimizer, UpdateInput,
    approximated_cost, forward,
};

/// Which trajectory optimiser an iteration runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// LQR step, then PI² on the residual cost.
    Pilqr,
    /// LQR under the KL bound only (same dynamics fit and step-size rule).
    Lqr,
    /// Model-free PI² only.
    Pi2,
}

/// A value that varies linearly over the horizon, from `start` at t = 0 to `end` at T − 1
/// (GPS's `np.linspace` schedules, stretched to the actual horizon).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Schedule {
    pub start: f64,
    pub end: f64,
}

impl Schedule {
    /// The schedule's values over `t_len` steps.
    pub fn values(&self, t_len: usize) -> Vec<f64> {
        if t_len <= 1 {
            return vec![self.start; t_len];
        }
        (0..t_len)
            .map(|t| self.start + (self.end - self.start) * t as f64 / (t_len - 1) as f64)
            .collect()
    }
}

/// Dynamics fit settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DynamicsParams {
    /// Added to the (x, u) covariance before conditioning.
    pub regularization: f64,
    /// GMM prior; `None` fits each step by plain least squares.
    pub prior: Option<GmmPriorParams>,
}

impl Default for DynamicsParams {
    fn default() -> Self {
        Self {
            regularization: 1e-6,
            prior: Some(GmmPriorParams::default()),
        }
    }
}

/// All hyper-parameters, with GPS's PILQR defaults (`ALG_PILQR`, `TRAJ_OPT_*`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Hyperparams {
    pub method: Method,
    /// Base per-step KL step.
    pub kl_step: Schedule,
    pub max_step_mult: Schedule,
    pub min_step_mult: Schedule,
    /// Halve the step where the model's residual exceeds this fraction of the cost-to-go.
    pub step_rule_res_ratio_dec: f64,
    /// Double it where the residual is below this fraction.
    pub step_rule_res_ratio_inc: f64,
    /// Floor of the initial-state variance.
    pub initial_state_var: f64,
    pub dynamics: DynamicsParams,
    pub lqr: LqrParams,
    pub pi2: Pi2Params,
    /// Seed of the GMM initialisation.
    pub seed: u64,
}

impl Default for Hyperparams {
    fn default() -> Self {
        Self {
            method: Method::Pilqr,
            kl_step: Schedule {
                start: 0.4,
                end: 0.2,
            },
            max_step_mult: Schedule {
                start: 10.0,
                end: 5.0,
            },
            min_step_mult: Schedule {
                start: 0.01,
                end: 0.5,
            },
            step_rule_res_ratio_dec: 0.2,
            step_rule_res_ratio_inc: 0.05,
            initial_state_var: 1e-6,
            dynamics: DynamicsParams::default(),
            lqr: LqrParams::default(),
            pi2: Pi2Params::default(),
            seed: 0,
        }
    }
}

/// What one iteration did.
#[derive(Debug, Clone, Serialize)]
pub struct IterationStats {
    pub iteration: usize,
    /// Mean and standard deviation over the samples of the total (summed) cost.
    pub mean_cost: f64,
    pub std_cost: f64,
    /// Mean over steps of the new controller's KL to the previous one (under the fitted
    /// dynamics for the model-based methods, the samples' state distribution for PI²).
    pub kl_mean: f64,
    /// Per-step KL of the LQR step and the bound it aimed for (empty for PI²).
    pub kl_lqr: Vec<f64>,
    pub kl_bound: Vec<f64>,
    pub dual_converged: bool,
    /// Per-step dual variables and step multipliers after the update (empty for PI²).
    pub eta: Vec<f64>,
    pub step_mult: Vec<f64>,
    /// Mean PI² temperature (NaN for LQR alone).
    pub temperature_mean: f64,
    /// Milliseconds in the dynamics fit and in cost evaluation plus optimisation.
    pub fit_ms: f64,
    pub opt_ms: f64,
}

/// The learner's state across iterations.
#[derive(Clone)]
pub struct Learner<C: Cost> {
    params: Hyperparams,
    cost: C,
    controller: LinearGaussianController,
    prior: Option<GmmPrior>,
    eta: Vec<f64>,
    step_mult: Vec<f64>,
    iteration: usize,
}

impl<C: Cost> Learner<C> {
    /// A learner starting from `controller`.
    pub fn new(params: Hyperparams, cost: C, controller: LinearGaussianController) -> Result<Self> {
        let t_len = controller.horizon();
        if params.step_rule_res_ratio_inc > params.step_rule_res_ratio_dec {
            return Err(PilqrError::InvalidParameter(
                "step_rule_res_ratio_inc must not exceed _dec".into(),
            ));
        }
        if params
            .kl_step
            .values(t_len)
            .iter()
            .any(|v| v.is_nan() || *v <= 0.0)
        {
            return Err(PilqrError::InvalidParameter("kl_step must be > 0".into()));
        }
        let prior = match (&params.dynamics.prior, params.method) {
            (Some(p), Method::Pilqr | Method::Lqr) => Some(GmmPrior::new(p.clone(), params.seed)?),
            _ => None,
        };
        Ok(Self {
            cost,
            controller,
            prior,
            eta: vec![1.0; t_len],
            step_mult: vec![1.0; t_len],
            iteration: 0,
            params,
        })
    }

    /// The current controller (the one the next samples should be drawn from).
    pub fn controller(&self) -> &LinearGaussianController {
        &self.controller
    }
    /// The hyper-parameters.
    pub fn params(&self) -> &Hyperparams {
        &self.params
    }
    /// The cost.
    pub fn cost(&self) -> &C {
        &self.cost
    }
    /// Iterations done so far.
    pub fn iteration(&self) -> usize {
        self.iteration
    }

    /// Per-sample cost expansions and the true costs (N×T): a sample's measured cost when it
    /// has one, the cost model's value otherwise.
    fn evaluate_costs(&self, samples: &SampleList) -> Result<(Vec<CostExpansion>, DMatrix<f64>)> {
        let exps = samples
            .samples()
            .par_iter()
            .map(|s| {
                let e = self.cost.eval(s.x(), s.u())?;
                if e.l.len() != s.horizon() || !e.is_finite() {
                    return Err(PilqrError::NonFinite("cost of a sample".into()));
                }
                Ok(e)
            })
            .collect::<Result<Vec<_>>>()?;
        let t_len = samples.horizon();
        let cs = DMatrix::from_fn(samples.len(), t_len, |i, t| {
            match samples.samples()[i].cost() {
                Some(c) => c[t],
                None => exps[i].l[t],
            }
        });
        Ok((exps, cs))
    }

    /// The cost model in absolute coordinates, averaged over the samples (GPS `_eval_cost`).
    fn cost_model(
        samples: &SampleList,
        exps: &[CostExpansion],
    ) -> (Vec<f64>, Vec<DVector<f64>>, Vec<DMatrix<f64>>) {
        let (t_len, dx, du) = (samples.horizon(), samples.dim_x(), samples.dim_u());
        let n = samples.len() as f64;
        let mut cc = vec![0.0; t_len];
        let mut cv = vec![DVector::zeros(dx + du); t_len];
        let mut cm = vec![DMatrix::zeros(dx + du, dx + du); t_len];
        for (s, e) in samples.samples().iter().zip(exps) {
            for t in 0..t_len {
                let mut m = DMatrix::<f64>::zeros(dx + du, dx + du);
                m.view_mut((0, 0), (dx, dx)).copy_from(&e.lxx[t]);
                m.view_mut((dx, dx), (du, du)).copy_from(&e.luu[t]);
                m.view_mut((dx, 0), (du, dx)).copy_from(&e.lux[t]);
                m.view_mut((0, dx), (dx, du))
                    .copy_from(&e.lux[t].transpose());
                let mut v = DVector::<f64>::zeros(dx + du);
                v.rows_mut(0, dx).copy_from(&e.lx.row(t).transpose());
                v.rows_mut(dx, du).copy_from(&e.lu.row(t).transpose());
                let mut y = DVector::<f64>::zeros(dx + du);
                y.rows_mut(0, dx).copy_from(&s.x().row(t).transpose());
                y.rows_mut(dx, du).copy_from(&s.u().row(t).transpose());
                // Re-expand l(ŷ) + vᵀ(y − ŷ) + ½(y − ŷ)ᵀM(y − ŷ) about y = 0.
                let my = &m * &y;
                cc[t] += (e.l[t] - v.dot(&y) + 0.5 * y.dot(&my)) / n;
                cv[t] += (v - my) / n;
                cm[t] += m / n;
            }
        }
        (cc, cv, cm)
    }

    /// One iteration on samples drawn from [`Learner::controller`].
    pub fn iterate(&mut self, samples: &SampleList) -> Result<IterationStats> {
        let ctrl = &self.controller;
        let (t_len, dx, du) = (ctrl.horizon(), ctrl.dim_x(), ctrl.dim_u());
        if (samples.horizon(), samples.dim_x(), samples.dim_u()) != (t_len, dx, du) {
            return Err(dim_err(
                "samples (T, dX, dU)",
                format!("{:?}", (t_len, dx, du)),
                format!(
                    "{:?}",
                    (samples.horizon(), samples.dim_x(), samples.dim_u())
                ),
            ));
        }
        if samples.len() < 2 {
            return Err(PilqrError::TooFewSamples(format!(
                "an iteration needs at least 2 samples, got {}",
                samples.len()
            )));
        }
        let fit_start = Instant::now();
        let optimizer: Box<dyn TrajOptimizer> = match self.params.method {
            Method::Pilqr => Box::new(Pilqr {
                lqr: self.params.lqr.clone(),
                pi2: self.params.pi2.clone(),
            }),
            Method::Lqr => Box::new(LqrKl(self.params.lqr.clone())),
            Method::Pi2 => Box::new(Pi2(self.params.pi2.clone())),
        };
        // Work on a copy of the prior so that a failed iteration leaves the learner unchanged.
        let mut prior = self.prior.clone();
        let model = if optimizer.needs_model() {
            if let Some(p) = prior.as_mut() {
                p.update(samples)?;
            }
            let dynamics =
                fit_dynamics(samples, prior.as_ref(), self.params.dynamics.regularization)?;
            let x0 = fit_initial_state(samples, prior.as_ref(), self.params.initial_state_var);
            Some((dynamics, x0))
        } else {
            None
        };
        let fit_ms = fit_start.elapsed().as_secs_f64() * 1e3;
        let opt_start = Instant::now();
        let (exps, cs) = self.evaluate_costs(samples)?;
        let info = model.map(|(dynamics, x0)| {
            let (cc, cv, cm) = Self::cost_model(samples, &exps);
            TrajInfo {
                dynamics,
                x0,
                cc,
                cv,
                cm,
            }
        });
        let mut step_mult = self.step_mult.clone();
        if let Some(info) = &info
            && self.iteration >= 1
        {
            self.adjust_step(samples, &cs, info, &mut step_mult)?;
        }
        let kl_step = self.params.kl_step.values(t_len);
        let kl_bound: Vec<f64> = kl_step.iter().zip(&step_mult).map(|(k, m)| k * m).collect();
        let res = optimizer.update(&UpdateInput {
            prev: &self.controller,
            samples,
            costs: &cs,
            info: info.as_ref(),
            eta: &self.eta,
            kl_bound: &kl_bound,
        })?;
        let kl_final = match &info {
            Some(info) => {
                let (mu, sig) = forward(&res.controller, info)?;
                res.controller.kl_divergence(&self.controller, &mu, &sig)?
            }
            None => {
                let (mu, sig) = empirical_states(samples);
                res.controller.kl_divergence(&self.controller, &mu, &sig)?
            }
        };
        let opt_ms = opt_start.elapsed().as_secs_f64() * 1e3;

        let totals: Vec<f64> = cs.row_iter().map(|r| r.sum()).collect();
        let n = totals.len() as f64;
        let mean_cost = totals.iter().sum::<f64>() / n;
        let std_cost = (totals.iter().map(|c| (c - mean_cost).powi(2)).sum::<f64>() / n).sqrt();
        let temperature_mean = if res.temperature.is_empty() {
            f64::NAN
        } else {
            res.temperature.iter().sum::<f64>() / res.temperature.len() as f64
        };
        let stats = IterationStats {
            iteration: self.iteration,
            mean_cost,
            std_cost,
            kl_mean: kl_final.iter().sum::<f64>() / t_len as f64,
            kl_lqr: res.kl_lqr.clone(),
            kl_bound: res.kl_bound.clone(),
            dual_converged: res.dual_converged,
            eta: res.eta.clone(),
            step_mult: if info.is_some() {
                step_mult.clone()
            } else {
                Vec::new()
            },
            temperature_mean,
            fit_ms,
            opt_ms,
        };
        self.controller = res.controller;
        if !res.eta.is_empty() {
            self.eta = res.eta;
        }
        self.step_mult = step_mult;
        self.prior = prior;
        self.iteration += 1;
        Ok(stats)
    }

    /// The 'res_percent' rule, per step: compare the quadratic model's cost of the samples'
    /// noise replayed through the fitted dynamics, each from its own start
    /// ([`approximated_cost`]), with their true cost-to-go; halve the step
    /// where the model explains the cost poorly, double it where it explains it well.
    fn adjust_step(
        &self,
        samples: &SampleList,
        cs: &DMatrix<f64>,
        info: &TrajInfo,
        step_mult: &mut [f64],
    ) -> Result<()> {
        let approx = approximated_cost(samples, &self.controller, info)?;
        let t_len = cs.ncols();
        let max_m = self.params.max_step_mult.values(t_len);
        let min_m = self.params.min_step_mult.values(t_len);
        for t in 0..t_len {
            let res: f64 = (0..cs.nrows())
                .map(|i| {
                    (t..t_len)
                        .map(|s| (approx[(i, s)] - cs[(i, s)]).abs())
                        .sum::<f64>()
                })
                .sum();
            let act: f64 = (0..cs.nrows())
                .map(|i| (t..t_len).map(|s| cs[(i, s)].abs()).sum::<f64>())
                .sum();
            let ratio = res / act;
            let mult = if ratio > self.params.step_rule_res_ratio_dec {
                0.5
            } else if ratio < self.params.step_rule_res_ratio_inc {
                2.0
            } else {
                1.0
            };
            // A zero cost-to-go gives NaN: keep the multiplier.
            let mult = if ratio.is_finite() { mult } else { 1.0 };
            step_mult[t] = (mult * step_mult[t]).min(max_m[t]).max(min_m[t]);
        }
        Ok(())
    }
}

/// Per-step mean and covariance of the samples' states.
fn empirical_states(samples: &SampleList) -> (Vec<DVector<f64>>, Vec<DMatrix<f64>>) {
    let (t_len, dx) = (samples.horizon(), samples.dim_x());
    let n = samples.len() as f64;
    let mut mu = Vec::with_capacity(t_len);
    let mut sig = Vec::with_capacity(t_len);
    for t in 0..t_len {
        let m = samples
            .samples()
            .iter()
            .map(|s| s.x().row(t).transpose())
            .sum::<DVector<f64>>()
            / n;
        let mut c = DMatrix::<f64>::zeros(dx, dx);
        for s in samples.samples() {
            let d = s.x().row(t).transpose() - &m;
            c.ger(1.0 / n, &d, &d, 1.0);
        }
        mu.push(m);
        sig.push(c);
    }
    (mu, sig)
}

/// A system to run controllers on: reset to an initial condition, then step with actions.
/// Rollouts run in parallel on clones of the agent.
pub trait Agent: Clone + Send + Sync {
    /// State and action dimensions.
    fn dims(&self) -> (usize, usize);
    /// Resets to an initial condition (drawn with `rng` when the agent randomises it) and
    /// returns the state.
    fn reset(&mut self, rng: &mut ChaCha8Rng) -> Result<DVector<f64>>;
    /// Applies `u` and returns the next state.
    fn step(&mut self, u: &DVector<f64>) -> Result<DVector<f64>>;
}

/// The seed of rollout `index` of `iteration`: a mix of all three, so results do not depend
/// on how rollouts are spread over threads.
pub fn rollout_seed(seed: u64, iteration: u64, index: u64) -> u64 {
    let mut z = seed
        ^ iteration.wrapping_mul(0xA076_1D64_78BD_642F)
        ^ index.wrapping_mul(0xE703_7ED1_A0B4_28DB);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// One rollout of `ctrl` on `agent` with standard-normal noise from `rng`.
pub fn rollout<A: Agent>(
    agent: &mut A,
    ctrl: &LinearGaussianController,
    rng: &mut ChaCha8Rng,
) -> Result<Sample> {
    let (dx, du) = agent.dims();
    if (dx, du) != (ctrl.dim_x(), ctrl.dim_u()) {
        return Err(dim_err(
            "agent vs controller (dX, dU)",
            format!("{:?}", (ctrl.dim_x(), ctrl.dim_u())),
            format!("{:?}", (dx, du)),
        ));
    }
    let t_len = ctrl.horizon();
    let mut xs = DMatrix::zeros(t_len, dx);
    let mut us = DMatrix::zeros(t_len, du);
    let mut ns = DMatrix::zeros(t_len, du);
    let mut x = agent.reset(rng)?;
    for t in 0..t_len {
        let eps = DVector::from_fn(du, |_, _| StandardNormal.sample(rng));
        let u = ctrl.act(t, &x, &eps)?;
        xs.set_row(t, &x.transpose());
        us.set_row(t, &u.transpose());
        ns.set_row(t, &eps.transpose());
        if t + 1 < t_len {
            x = agent.step(&u)?;
        }
    }
    Sample::new(xs, us, ns)
}

/// `n` rollouts in parallel, rollout i seeded by [`rollout_seed`]`(seed, iteration, i)`.
pub fn rollouts<A: Agent>(
    agent: &A,
    ctrl: &LinearGaussianController,
    n: usize,
    seed: u64,
    iteration: u64,
) -> Result<SampleList> {
    let samples = (0..n)
        .into_par_iter()
        .map(|i| {
            let mut a = agent.clone();
            let mut rng = ChaCha8Rng::seed_from_u64(rollout_seed(seed, iteration, i as u64));
            rollout(&mut a, ctrl, &mut rng)
        })
        .collect::<Result<Vec<_>>>()?;
    SampleList::new(samples)
}

/// Draws `n` rollouts from the learner's controller and runs one iteration on them; returns
/// the statistics and the samples.
pub fn run_iteration<A: Agent, C: Cost>(
    learner: &mut Learner<C>,
    agent: &A,
    n: usize,
    seed: u64,
) -> Result<(IterationStats, SampleList)> {
    let samples = rollouts(
        agent,
        learner.controller(),
        n,
        seed,
        learner.iteration() as u64,
    )?;
    let stats = learner.iterate(&samples)?;
    Ok((stats, samples))
}

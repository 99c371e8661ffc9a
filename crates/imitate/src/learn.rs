//! Learning from one demonstration: the cost −R(φ(x_t), φ(x_d,t)) of Eq. 1 plus a small action
//! penalty as a PILQR cost, the initial controller, the iteration loop with per-iteration
//! statistics, and the controller's file format.

use crate::agent::{ImitationAgent, RolloutRecord, rollouts_with_records};
use crate::diagnose::{ModelError, model_error};
use crate::error::{ImitateError, Result};
use crate::state::StateLayout;
use dreamitate_embed::reward::RewardConfig;
use dreamitate_pilqr::algorithm::Schedule;
use dreamitate_pilqr::cost::SumCost;
use dreamitate_pilqr::{
    Cost, Hyperparams, InitLqrParams, Learner, LinearGaussianController, QuadraticCost,
    SmoothL1Cost, SmoothL1Params,
};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::time::Instant;

/// The learner's cost: Eq. 1's −R on the φ entries of x_t against the demonstration's φ at the
/// same (aligned) step, plus `action_penalty`·½‖u‖², which keeps PILQR from buying tiny
/// reward gains with large moves the fitted dynamics cannot predict.
///
/// `final_weight` multiplies the cost of the last `final_steps` steps (GPS's final-step ramp):
/// success is decided by where the object ends, which a uniform weighting treats as one step
/// among many.
pub fn imitation_cost(
    layout: &StateLayout,
    target_phi: &DMatrix<f64>,
    reward: &RewardConfig,
    action_penalty: f64,
    (final_weight, final_steps): (f64, usize),
) -> Result<SumCost> {
    reward.validate()?;
    if !(final_weight.is_finite() && final_weight > 0.0) {
        return Err(ImitateError::Config(format!(
            "final-step weight must be finite and > 0, got {final_weight}"
        )));
    }
    if !(action_penalty.is_finite() && action_penalty >= 0.0) {
        return Err(ImitateError::Config(format!(
            "action penalty must be finite and >= 0, got {action_penalty}"
        )));
    }
    let m = layout.phi_kinds.len();
    if target_phi.ncols() != m {
        return Err(ImitateError::Config(format!(
            "demonstration φ has {} entries, the state {m}",
            target_phi.ncols()
        )));
    }
    let (dx, du, t_len) = (layout.dim(), 4, target_phi.nrows());
    let weights = DVector::from_iterator(m, layout.phi_kinds.iter().map(|k| reward.weight(*k)));
    let phi = SmoothL1Cost::new(
        dx,
        du,
        (layout.phi_start()..layout.phi_start() + m).collect(),
        weights,
        target_phi.clone(),
        DVector::from_fn(t_len, |t, _| {
            if t + final_steps >= t_len {
                final_weight
            } else {
                1.0
            }
        }),
        SmoothL1Params {
            alpha: reward.alpha,
            beta: reward.beta,
            gamma: reward.gamma,
        },
    )?;
    let actions = QuadraticCost::new(
        DMatrix::zeros(dx, dx),
        DMatrix::identity(du, du) * action_penalty,
        DMatrix::zeros(t_len, dx),
        DVector::from_element(t_len, 1.0),
    )?;
    Ok(SumCost::new(
        dx,
        du,
        vec![
            (1.0, Arc::new(phi) as Arc<dyn Cost>),
            (1.0, Arc::new(actions)),
        ],
    )?)
}

/// Settings of a learning run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearnConfig {
    pub iterations: usize,
    /// Rollouts per iteration.
    pub samples: usize,
    pub seed: u64,
    pub reward: RewardConfig,
    pub action_penalty: f64,
    /// Weight of the last `final_steps` steps of the φ cost relative to the others.
    pub final_weight: f64,
    pub final_steps: usize,
    pub init: InitLqrParams,
    pub hyper: Hyperparams,
}

impl Default for LearnConfig {
    fn default() -> Self {
        Self {
            iterations: 5,
            samples: 15,
            seed: 0,
            // The paper's Eq. 1 values (α = 10, β = 0.001, γ = 1e-5): the squared term
            // dominates, so the cost has curvature for LQR to act on. Measured on
            // Block-on-Block with ground-truth φ, 3 iterations from one start: training
            // successes at iteration 2 went 3/15 → 14/15 against the authors' simulation
            // values (α = 0.001, β = 1), whose square root is nearly flat in curvature.
            reward: RewardConfig::default(),
            action_penalty: 1e-2,
            final_weight: 1.0,
            final_steps: 4,
            init: InitLqrParams {
                // Exploration of about 1.5 cm per step, half the per-step limit.
                init_var: 2e-4,
                // Measured: with GPS's stiffness of 1 the hold on the start pose also shrinks
                // the exploration (Σ = Quu⁻¹) and a Block-on-Block run did not learn in 4
                // iterations; at 1e-3 the initial controller is nearly pure exploration.
                stiffness: 1e-3,
                stiffness_vel: 0.5,
                final_weight: 1.0,
                dt: 1.0,
                init_acc: None,
                init_gains: None,
            },
            // A per-step KL bound of 100 → 50 instead of GPS's 0.4 → 0.2. With a new start
            // per rollout the states spread over ~10 cm while the exploration is ~1.4 cm, so
            // the KL of changing the feedback gains K_t by O(1) is O(10) per step: GPS's
            // bound lets K_t barely move. Measured (ground-truth φ, Block-on-Block, 3 updates,
            // held-out starts): 0/20 at 0.4 → 0.2, 14/20 at 10 → 5, 20/20 at 30 → 10 and at
            // 100 → 50; with 2 updates 100 → 50 gave 20, 20 and 10 of 20 over seeds 0–2.
            hyper: Hyperparams {
                kl_step: Schedule {
                    start: 100.0,
                    end: 50.0,
                },
                ..Hyperparams::default()
            },
        }
    }
}

/// One iteration's record, as written to `iterations.json` / `iterations.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IterationRecord {
    pub iteration: usize,
    /// Mean and spread over the rollouts of the summed per-step cost.
    pub mean_cost: f64,
    pub std_cost: f64,
    /// Rollouts that passed the success test (recorded only).
    pub successes: usize,
    pub rollouts: usize,
    pub kl_mean: f64,
    /// One-step error of dynamics fitted to the previous iteration's rollouts on this
    /// iteration's (none at iteration 0).
    #[serde(default)]
    pub model_error: Option<ModelError>,
    pub seconds: f64,
    pub records: Vec<RolloutRecord>,
}

impl IterationRecord {
    pub fn success_rate(&self) -> f64 {
        self.successes as f64 / self.rollouts.max(1) as f64
    }

    pub const CSV_HEADER: &'static str = "iteration,mean_cost,std_cost,successes,rollouts,\
        success_rate,kl_mean,model_error_phi,model_error_spatial,seconds";

    pub fn csv_row(&self) -> String {
        let (e_phi, e_sp) = self
            .model_error
            .map_or((f64::NAN, f64::NAN), |e| (e.phi, e.spatial));
        format!(
            "{},{},{},{},{},{},{},{},{},{:.3}",
            self.iteration,
            self.mean_cost,
            self.std_cost,
            self.successes,
            self.rollouts,
            self.success_rate(),
            self.kl_mean,
            e_phi,
            e_sp,
            self.seconds
        )
    }
}

/// The initial controller: GPS's `init_lqr` holding the tool where it starts (`x0`), with
/// exploration noise `init.init_var`.
pub fn initial_controller(
    init: &InitLqrParams,
    x0: &DVector<f64>,
    horizon: usize,
) -> Result<LinearGaussianController> {
    Ok(LinearGaussianController::init_lqr(init, x0, 4, horizon)?)
}

/// Runs `config.iterations` PILQR iterations from `controller`. Each iteration draws
/// `config.samples` rollouts of the current controller, then updates it; `progress` sees each
/// iteration's record. Returns the final controller and all records (iteration k's record
/// describes the rollouts of the controller after k updates).
pub fn learn(
    agent: &ImitationAgent,
    cost: SumCost,
    controller: LinearGaussianController,
    config: &LearnConfig,
    progress: &mut dyn FnMut(&IterationRecord),
) -> Result<(LinearGaussianController, Vec<IterationRecord>)> {
    learn_keeping_samples(agent, cost, controller, config, progress).map(|(c, r, _)| (c, r))
}

/// [`learn`], also returning every iteration's rollouts (states, actions, noise): what a
/// global policy is distilled from ([`crate::wide`]). The controller and records are
/// [`learn`]'s.
pub fn learn_keeping_samples(
    agent: &ImitationAgent,
    cost: SumCost,
    controller: LinearGaussianController,
    config: &LearnConfig,
    progress: &mut dyn FnMut(&IterationRecord),
) -> Result<(
    LinearGaussianController,
    Vec<IterationRecord>,
    Vec<dreamitate_pilqr::SampleList>,
)> {
    if config.samples < 2 {
        return Err(ImitateError::Config(
            "PILQR needs at least 2 rollouts per iteration".into(),
        ));
    }
    let hyper = Hyperparams {
        seed: config.seed,
        ..config.hyper.clone()
    };
    let mut learner = Learner::new(hyper, cost, controller)?;
    let mut records = Vec::with_capacity(config.iterations);
    let mut kept = Vec::with_capacity(config.iterations);
    for it in 0..config.iterations {
        let t0 = Instant::now();
        let (samples, rollouts) = rollouts_with_records(
            agent,
            learner.controller(),
            config.samples,
            config.seed,
            it as u64,
        )?;
        let model_error = kept
            .last()
            .map(|prev| model_error(prev, &samples, agent.layout(), learner.params()))
            .transpose()?;
        let stats = learner.iterate(&samples)?;
        let successes = rollouts
            .iter()
            .filter(|r| r.verdict.as_ref().is_some_and(|v| v.success))
            .count();
        let rec = IterationRecord {
            iteration: it,
            mean_cost: stats.mean_cost,
            std_cost: stats.std_cost,
            successes,
            rollouts: rollouts.len(),
            kl_mean: stats.kl_mean,
            model_error,
            seconds: t0.elapsed().as_secs_f64(),
            records: rollouts,
        };
        progress(&rec);
        records.push(rec);
        kept.push(samples);
    }
    Ok((learner.controller().clone(), records, kept))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cost_is_smallest_on_the_demonstration() {
        let layout = StateLayout {
            n_joints: 1,
            phi_kinds: vec![dreamitate_embed::state::BlockKind::Spatial; 3],
        };
        let target = DMatrix::from_fn(4, 3, |r, c| 0.01 * (r + c) as f64);
        let cost = imitation_cost(
            &layout,
            &target,
            &LearnConfig::default().reward,
            1e-2,
            (1.0, 1),
        )
        .unwrap();
        let mut x = DMatrix::zeros(4, layout.dim());
        for r in 0..4 {
            for c in 0..3 {
                x[(r, layout.phi_start() + c)] = target[(r, c)];
            }
        }
        let u = DMatrix::zeros(4, 4);
        let on = cost.eval(&x, &u).unwrap().l.sum();
        x[(2, layout.phi_start())] += 0.05;
        let off = cost.eval(&x, &u).unwrap().l.sum();
        // Eq. 1 with the paper's weights for a 5 cm miss at one step: ½α d² + β(√(d²+γ) − √γ).
        let r = LearnConfig::default().reward;
        let miss = 0.5 * r.alpha * 0.05f64.powi(2)
            + r.beta * ((0.05f64.powi(2) + r.gamma).sqrt() - r.gamma.sqrt());
        assert!((off - on - miss).abs() < 1e-9, "{on} {off} {miss}");
        // Weighting the final step makes the same miss there cost more.
        let heavy = imitation_cost(
            &layout,
            &target,
            &LearnConfig::default().reward,
            1e-2,
            (5.0, 1),
        )
        .unwrap();
        let mut late = x.clone();
        late[(2, layout.phi_start())] -= 0.05;
        late[(3, layout.phi_start())] += 0.05;
        let light = cost.eval(&late, &u).unwrap().l;
        let l_heavy = heavy.eval(&late, &u).unwrap().l.sum();
        // The last step, which holds the miss, counts 5 times instead of once.
        assert!(light[3] >= miss, "{light}");
        assert!(
            (l_heavy - light.sum() - 4.0 * light[3]).abs() < 1e-9,
            "{light} {l_heavy}"
        );
        assert!(imitation_cost(&layout, &target, &RewardConfig::default(), 0.0, (0.0, 1)).is_err());
        assert!(
            imitation_cost(
                &layout,
                &target.columns(0, 2).into_owned(),
                &RewardConfig::default(),
                0.0,
                (1.0, 1)
            )
            .is_err()
        );
    }
}

//! Evidence for where learning stalls: how well the learner's dynamics model predicts what
//! the next controller does ("the dynamics fit"), and how far a perception's φ lies from the
//! one the sensor's own segmentation gives ("perception").

use crate::demo::Demonstration;
use crate::error::{ImitateError, Result};
use crate::perceive::{ObjectSource, SegmentationTruth};
use crate::state::{PhiConfig, PhiModel, StateLayout};
use dreamitate_embed::state::{BlockKind, CentroidSource, StateConfig};
use dreamitate_embed::track::TrackStatus;
use dreamitate_pilqr::SampleList;
use dreamitate_pilqr::algorithm::Hyperparams;
use dreamitate_pilqr::dynamics::{GmmPrior, fit_dynamics};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One step of an episode as perception saw it, next to the truth (see
/// [`crate::agent::ImitationAgent::tracing`]); per object in task order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PhiTraceStep {
    pub step: usize,
    /// Whether the gripper held an object.
    pub holding: bool,
    /// The tool centre point (world frame).
    pub tool: [f64; 3],
    /// Volume centres from the robot, where it knows them (simulation).
    pub truth: Option<Vec<[f64; 3]>>,
    /// This frame's centroid measurement before the track judged it.
    pub measured: Vec<Option<[f64; 3]>>,
    /// The centroid φ used.
    pub tracked: Vec<Option<[f64; 3]>>,
    pub status: Vec<TrackStatus>,
    /// How an accepted measurement was obtained.
    pub sources: Vec<Option<CentroidSource>>,
    pub scores: Vec<f32>,
}

/// One-step prediction error of dynamics fitted to one iteration's rollouts, on the next
/// iteration's (rollouts of a controller the fit never saw).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModelError {
    /// Σ‖φ̂_{t+1} − φ_{t+1}‖² / Σ‖φ_{t+1} − φ_t‖² over φ's entries: 0 is a perfect fit, 1 no
    /// better than predicting "nothing moves".
    pub phi: f64,
    /// The same over φ's spatial entries only (NaN where φ has none).
    pub spatial: f64,
}

/// Fits the dynamics as the learner does (GMM prior with `hyper`'s settings, a fresh prior on
/// `train` alone) and measures its one-step error on `test`.
pub fn model_error(
    train: &SampleList,
    test: &SampleList,
    layout: &StateLayout,
    hyper: &Hyperparams,
) -> Result<ModelError> {
    let prior = match &hyper.dynamics.prior {
        Some(p) => {
            let mut prior = GmmPrior::new(p.clone(), hyper.seed)?;
            prior.update(train)?;
            Some(prior)
        }
        None => None,
    };
    let model = fit_dynamics(train, prior.as_ref(), hyper.dynamics.regularization)?;
    let p0 = layout.phi_start();
    let spatial: Vec<usize> = layout
        .phi_kinds
        .iter()
        .enumerate()
        .filter(|(_, k)| **k == BlockKind::Spatial)
        .map(|(i, _)| p0 + i)
        .collect();
    let all: Vec<usize> = (p0..p0 + layout.phi_kinds.len()).collect();
    let (mut err, mut moved) = ([0.0f64; 2], [0.0f64; 2]);
    for s in test.samples() {
        for t in 0..s.horizon() - 1 {
            let x = s.x().row(t).transpose();
            let u = s.u().row(t).transpose();
            let next = s.x().row(t + 1);
            let pred = model.predict(t, &x, &u);
            for (k, idx) in [&all, &spatial].into_iter().enumerate() {
                for &i in idx {
                    err[k] += (pred[i] - next[i]).powi(2);
                    moved[k] += (next[i] - x[i]).powi(2);
                }
            }
        }
    }
    let ratio = |k: usize| {
        if moved[k] > 0.0 {
            err[k] / moved[k]
        } else {
            f64::NAN
        }
    };
    Ok(ModelError {
        phi: ratio(0),
        spatial: ratio(1),
    })
}

/// Per control step of the demonstration in `dir`, the distance (metres) between φ's spatial
/// part as `source` measures it and as the episode's own instance segmentation does, both
/// through the same centroids and tracking: the perception's error as the learner sees it,
/// on the one video every method shares. Needs an episode with instance images (simulated).
pub fn demonstration_spatial_error(
    dir: &Path,
    views: &[usize],
    labels: &[String],
    state: &StateConfig,
    source: &dyn ObjectSource,
) -> Result<Vec<f64>> {
    let model = PhiModel::new(
        PhiConfig {
            labels: labels.to_vec(),
            state: StateConfig {
                appearance: false,
                spatial: true,
                ..state.clone()
            },
            frame_wide: false,
        },
        None,
    )?;
    let seen = Demonstration::load(dir, views, &model, source)?;
    let truth = Demonstration::load(dir, views, &model, &SegmentationTruth)?;
    if seen.phi.shape() != truth.phi.shape() {
        return Err(ImitateError::Config(format!(
            "φ measured with the perception ({:?}) and with the segmentation ({:?}) differ in shape",
            seen.phi.shape(),
            truth.phi.shape()
        )));
    }
    let spatial: Vec<usize> = (0..truth.phi_kinds.len())
        .filter(|&c| truth.phi_kinds[c] == BlockKind::Spatial)
        .collect();
    Ok((0..truth.phi.nrows())
        .map(|r| {
            spatial
                .iter()
                .map(|&c| (seen.phi[(r, c)] - truth.phi[(r, c)]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .collect())
}

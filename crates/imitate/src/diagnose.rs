//! Evidence for where learning stalls: how well the learner's dynamics model predicts what
//! the next controller does ("the dynamics fit"), and how far a perception's φ lies from the
//! one the sensor's own segmentation gives ("perception").

use crate::demo::Demonstration;
use crate::error::{ImitateError, Result};
use crate::perceive::{ObjectSource, SegmentationTruth};
use crate::state::{PhiConfig, PhiModel, StateLayout};
use dreamitate_embed::state::{BlockKind, CentroidSource, StateConfig};
use dreamitate_embed::track::TrackStatus;
use dreamitate_pilqr::algorithm::Hyperparams;
use dreamitate_pilqr::dynamics::{GmmPrior, fit_dynamics};
use dreamitate_pilqr::{Sample, SampleList};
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
    #[serde(with = "nan_as_null")]
    pub phi: f64,
    /// The same over φ's spatial entries only (NaN where φ has none).
    #[serde(with = "nan_as_null")]
    pub spatial: f64,
    /// The same over φ's appearance entries only (NaN where φ has none, and in records
    /// written before it was measured).
    #[serde(default = "nan", with = "nan_as_null")]
    pub appearance: f64,
    /// φ's spatial error of dynamics fitted without the appearance entries (the same
    /// rollouts, the entries dropped from the state): what the appearance entries cost the
    /// spatial fit (NaN where φ has no appearance).
    #[serde(default = "nan", with = "nan_as_null")]
    pub spatial_without_appearance: f64,
    /// Frame-to-frame noise of the appearance entries along the test rollouts,
    /// Σ(Δ²φ)² / Σ(Δφ)² ([`roughness`]: 0 for motion at constant velocity, 3 for white noise).
    #[serde(default = "nan", with = "nan_as_null")]
    pub appearance_roughness: f64,
    /// The same for the spatial entries.
    #[serde(default = "nan", with = "nan_as_null")]
    pub spatial_roughness: f64,
}

fn nan() -> f64 {
    f64::NAN
}

/// JSON has no NaN: serde_json writes it as `null`, which an `f64` field then refuses to read
/// back. An error ratio that does not apply (φ without spatial or appearance entries) is NaN
/// in memory, `null` on disk, and NaN again when read.
mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_nan() {
            s.serialize_none()
        } else {
            s.serialize_f64(*v)
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

/// Σ_t Σ_i (x_{t+1,i} − 2x_{t,i} + x_{t−1,i})² / Σ_t Σ_i (x_{t+1,i} − x_{t,i})² over the
/// columns `cols` of every sample's states: how much of a signal's frame-to-frame change is
/// jitter rather than motion. Scale-free; 0 for motion at constant velocity, 3 in
/// expectation for white noise, 4 at most (NaN where nothing changes).
pub fn roughness(samples: &SampleList, cols: &[usize]) -> f64 {
    let (mut second, mut first) = (0.0f64, 0.0f64);
    for s in samples.samples() {
        let x = s.x();
        for &i in cols {
            for t in 0..x.nrows().saturating_sub(1) {
                first += (x[(t + 1, i)] - x[(t, i)]).powi(2);
                if t >= 1 {
                    second += (x[(t + 1, i)] - 2.0 * x[(t, i)] + x[(t - 1, i)]).powi(2);
                }
            }
        }
    }
    if first > 0.0 {
        second / first
    } else {
        f64::NAN
    }
}

/// `samples` with only the state entries `keep`, in order.
fn select_states(samples: &SampleList, keep: &[usize]) -> Result<SampleList> {
    let picked = samples
        .samples()
        .iter()
        .map(|s| {
            let x = s.x().select_columns(keep);
            Sample::new(x, s.u().clone(), s.noise().clone())
        })
        .collect::<std::result::Result<Vec<_>, _>>()?;
    Ok(SampleList::new(picked)?)
}

/// One-step error ratio over the entries `cols` of dynamics fitted to `train` (GMM prior as
/// the learner's), tested on `test`: Σ‖x̂_{t+1} − x_{t+1}‖² / Σ‖x_{t+1} − x_t‖².
fn error_ratio(
    train: &SampleList,
    test: &SampleList,
    cols: &[&[usize]],
    hyper: &Hyperparams,
) -> Result<Vec<f64>> {
    let prior = match &hyper.dynamics.prior {
        Some(p) => {
            let mut prior = GmmPrior::new(p.clone(), hyper.seed)?;
            prior.update(train)?;
            Some(prior)
        }
        None => None,
    };
    let model = fit_dynamics(train, prior.as_ref(), hyper.dynamics.regularization)?;
    let mut err = vec![0.0f64; cols.len()];
    let mut moved = vec![0.0f64; cols.len()];
    for s in test.samples() {
        for t in 0..s.horizon() - 1 {
            let x = s.x().row(t).transpose();
            let u = s.u().row(t).transpose();
            let next = s.x().row(t + 1);
            let pred = model.predict(t, &x, &u);
            for (k, idx) in cols.iter().enumerate() {
                for &i in *idx {
                    err[k] += (pred[i] - next[i]).powi(2);
                    moved[k] += (next[i] - x[i]).powi(2);
                }
            }
        }
    }
    Ok(err
        .iter()
        .zip(&moved)
        .map(|(e, m)| if *m > 0.0 { e / m } else { f64::NAN })
        .collect())
}

/// Fits the dynamics as the learner does (GMM prior with `hyper`'s settings, a fresh prior on
/// `train` alone) and measures its one-step error on `test`, per kind of φ entry; where φ has
/// appearance entries also the spatial error of a fit without them, and how noisy each kind
/// is along the test rollouts.
pub fn model_error(
    train: &SampleList,
    test: &SampleList,
    layout: &StateLayout,
    hyper: &Hyperparams,
) -> Result<ModelError> {
    let p0 = layout.phi_start();
    let of_kind = |kind: BlockKind| -> Vec<usize> {
        layout
            .phi_kinds
            .iter()
            .enumerate()
            .filter(|(_, k)| **k == kind)
            .map(|(i, _)| p0 + i)
            .collect()
    };
    let spatial = of_kind(BlockKind::Spatial);
    let appearance = of_kind(BlockKind::Appearance);
    let all: Vec<usize> = (p0..p0 + layout.phi_kinds.len()).collect();
    let e = error_ratio(train, test, &[&all, &spatial, &appearance], hyper)?;
    let spatial_without_appearance = if appearance.is_empty() {
        f64::NAN
    } else {
        let keep: Vec<usize> = (0..layout.dim())
            .filter(|i| !appearance.contains(i))
            .collect();
        // The spatial entries' places in the state without the appearance entries.
        let moved: Vec<usize> = spatial
            .iter()
            .filter_map(|s| keep.iter().position(|k| k == s))
            .collect();
        let (tr, te) = (select_states(train, &keep)?, select_states(test, &keep)?);
        error_ratio(&tr, &te, &[&moved], hyper)?[0]
    };
    Ok(ModelError {
        phi: e[0],
        spatial: e[1],
        appearance: e[2],
        spatial_without_appearance,
        appearance_roughness: roughness(test, &appearance),
        spatial_roughness: roughness(test, &spatial),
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

#[cfg(test)]
mod tests {
    use super::*;
    use dreamitate_pilqr::algorithm::DynamicsParams;
    use nalgebra::DMatrix;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn an_error_that_does_not_apply_reads_back_as_nan() {
        let e = ModelError {
            phi: 0.5,
            spatial: f64::NAN,
            appearance: 1.25,
            spatial_without_appearance: f64::NAN,
            appearance_roughness: 2.5,
            spatial_roughness: f64::NAN,
        };
        let json = serde_json::to_string(&e).unwrap();
        assert!(
            json.contains("\"spatial\":null") && json.contains("\"phi\":0.5"),
            "{json}"
        );
        let back: ModelError = serde_json::from_str(&json).unwrap();
        assert_eq!((back.phi, back.appearance), (0.5, 1.25));
        assert!(back.spatial.is_nan() && back.spatial_without_appearance.is_nan());
        // Records written before the appearance figures existed.
        let old: ModelError = serde_json::from_str(r#"{"phi":0.5,"spatial":0.25}"#).unwrap();
        assert_eq!((old.phi, old.spatial), (0.5, 0.25));
        assert!(old.appearance.is_nan() && old.appearance_roughness.is_nan());
    }

    /// 40 rollouts of 10 steps: φ's one spatial entry moves by 1 cm per unit of the first
    /// action (exactly, a random walk as the actions are random), its one appearance entry is
    /// white noise; the tool pose stays at 0.
    fn rollouts(seed: u64) -> SampleList {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let n01 = Normal::new(0.0, 1.0).unwrap();
        let (steps, dx, du) = (10, POSE + 2, 4);
        let samples = (0..40)
            .map(|_| {
                let u = DMatrix::from_fn(steps, du, |_, _| n01.sample(&mut rng));
                let mut x = DMatrix::zeros(steps, dx);
                for t in 0..steps {
                    if t > 0 {
                        x[(t, POSE)] = x[(t - 1, POSE)] + 0.01 * u[(t - 1, 0)];
                    }
                    x[(t, POSE + 1)] = n01.sample(&mut rng);
                }
                Sample::new(x, u, DMatrix::zeros(steps, du)).unwrap()
            })
            .collect();
        SampleList::new(samples).unwrap()
    }

    const POSE: usize = crate::state::POSE_DIMS;

    #[test]
    fn white_noise_appearance_is_rough_and_unpredictable_and_the_spatial_fit_is_not() {
        let layout = StateLayout {
            n_joints: 0,
            phi_kinds: vec![BlockKind::Spatial, BlockKind::Appearance],
        };
        let hyper = Hyperparams {
            dynamics: DynamicsParams {
                regularization: 1e-6,
                prior: None,
            },
            ..Hyperparams::default()
        };
        let e = model_error(&rollouts(1), &rollouts(2), &layout, &hyper).unwrap();
        // White noise: the best prediction is its mean, half the error of "nothing moves"
        // (measured 0.63 with the fit's spurious coefficients on 40 rollouts).
        assert!(
            e.appearance > 0.45 && e.appearance < 1.0,
            "{}",
            e.appearance
        );
        // The spatial entry is an exact linear function of state and action.
        assert!(
            e.spatial < 0.05 && e.spatial_without_appearance < 0.05,
            "{e:?}"
        );
        // Roughness: white noise 3, a random walk 2 (its steps are white noise).
        assert!(
            (2.6..3.4).contains(&e.appearance_roughness),
            "{}",
            e.appearance_roughness
        );
        assert!(
            (1.6..2.4).contains(&e.spatial_roughness),
            "{}",
            e.spatial_roughness
        );
        // Constant velocity is 0, an alternating signal 4.
        let line = |f: &dyn Fn(usize) -> f64| {
            let x = DMatrix::from_fn(6, 1, |t, _| f(t));
            let s = Sample::new(x, DMatrix::zeros(6, 1), DMatrix::zeros(6, 1)).unwrap();
            roughness(&SampleList::new(vec![s]).unwrap(), &[0])
        };
        assert!(line(&|t| 0.5 * t as f64).abs() < 1e-12);
        let alt = line(&|t| if t % 2 == 0 { 1.0 } else { -1.0 });
        // 4 frames of second differences (16 each) over 5 of first differences (4 each).
        assert!((alt - 4.0 * 16.0 / 20.0).abs() < 1e-12, "{alt}");
        assert!(line(&|_| 1.0).is_nan());
    }
}

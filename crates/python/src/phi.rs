//! The state φ and the reward of Eq. 1 for a user's own frames: `states` measures φ along an
//! episode ([`dreamitate_embed::pipeline::states_of_episode`]: each object's centroid offset
//! from the anchor object, and its appearance embedding when an embedding is given), `reward`
//! compares a trial's φ with a demonstration's step by step
//! ([`dreamitate_embed::pipeline::step_rewards`]).

use crate::detector::Detector;
use crate::existing_path;
use dreamitate_core::{Episode, Recording};
use dreamitate_embed::model::Embedding;
use dreamitate_embed::perception::{GroundTruth, Perception};
use dreamitate_embed::pipeline::{states_of_episode, step_rewards};
use dreamitate_embed::reward::RewardConfig;
use dreamitate_embed::state::{FrameState, StateConfig};
use dreamitate_embed::track::Tracking;
use dreamitate_imitate::perceive::Detected;
use dreamitate_imitate::run::{PerceptionKind, tracker_for};
use numpy::IntoPyArray;
use numpy::ndarray::{Array1, Array2};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// The name that asks `states` for the simulator's instance images instead of a detector.
const GROUND_TRUTH: &str = "ground-truth";

/// φ along one view of an episode, one row per frame.
#[pyclass(module = "dreamitate", frozen)]
pub struct States {
    /// The episode the states were measured on.
    #[pyo3(get)]
    path: PathBuf,
    /// The task objects, in order; the first is the anchor the offsets are taken from.
    #[pyo3(get)]
    labels: Vec<String>,
    frames: Vec<FrameState>,
}

#[pymethods]
impl States {
    /// φ of every frame: a frames × dim float64 array (blocks in the order of ``blocks``).
    #[getter]
    fn phi<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        let rows: Vec<Vec<f64>> = self.frames.iter().map(|f| f.state.vector()).collect();
        let dim = rows.first().map_or(0, Vec::len);
        Array2::from_shape_fn((rows.len(), dim), |(r, c)| rows[r][c])
            .into_pyarray(py)
            .into_any()
    }

    /// The named parts of φ: ``(name, kind, start, stop)`` per block, its columns in ``phi``
    /// (kinds: ``"spatial"``, a centroid offset in metres; ``"appearance"``; ``"frame"``).
    #[getter]
    fn blocks(&self) -> Vec<(String, &'static str, usize, usize)> {
        let mut at = 0;
        self.frames.first().map_or_else(Vec::new, |f| {
            f.state
                .blocks
                .iter()
                .map(|b| {
                    let start = at;
                    at += b.values.len();
                    (b.name.clone(), b.kind.name(), start, at)
                })
                .collect()
        })
    }

    /// The centroid offsets alone: frames × (objects − 1) × 3 metres, each object's from the
    /// anchor, in label order; empty when φ has no spatial part.
    #[getter]
    fn offsets<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        let spatial: Vec<Vec<f64>> = self
            .frames
            .iter()
            .map(|f| {
                f.state
                    .blocks
                    .iter()
                    .filter(|b| b.kind == dreamitate_embed::state::BlockKind::Spatial)
                    .flat_map(|b| b.values.iter().copied())
                    .collect()
            })
            .collect();
        let per = spatial.first().map_or(0, Vec::len) / 3;
        numpy::ndarray::Array3::from_shape_fn((spatial.len(), per, 3), |(f, o, k)| {
            spatial[f][3 * o + k]
        })
        .into_pyarray(py)
        .into_any()
    }

    /// Per frame and object: the estimate was carried over from another frame (frames × objects
    /// bool).
    #[getter]
    fn missing<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        let k = self.labels.len();
        Array2::from_shape_fn((self.frames.len(), k), |(f, o)| {
            self.frames[f]
                .state
                .missing
                .get(o)
                .copied()
                .unwrap_or(false)
        })
        .into_pyarray(py)
        .into_any()
    }

    /// The control step each frame was recorded at (int64).
    #[getter]
    fn steps<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        Array1::from_iter(self.frames.iter().map(|f| f.step as i64))
            .into_pyarray(py)
            .into_any()
    }

    fn __len__(&self) -> usize {
        self.frames.len()
    }

    fn __repr__(&self) -> String {
        let dim = self.blocks().last().map_or(0, |b| b.3);
        format!(
            "States(path='{}', frames={}, dim={dim}, labels={:?})",
            self.path.display(),
            self.frames.len(),
            self.labels
        )
    }
}

/// Measures φ on every frame of ``view`` of ``episode`` (an :class:`Episode` or its folder:
/// the user's own frames written with ``Episode.write``, or a recording). Objects are found by
/// ``detector`` (a :class:`Detector`), or, for simulated episodes in evaluation and tests
/// only, by their instance images with ``detector="ground-truth"``. With ``embedding`` (a model
/// folder from ``train_embedding``) φ also holds each object's appearance; without, φ is the
/// objects' centroid offsets from the anchor (the first label). Detections scoring below
/// ``min_score`` count as missed and are bridged by the tracker.
#[pyfunction]
#[pyo3(signature = (episode, detector, *, embedding = None, view = 0, min_score = 0.5, labels = None))]
pub fn states(
    py: Python<'_>,
    episode: &Bound<'_, PyAny>,
    detector: &Bound<'_, PyAny>,
    embedding: Option<&Bound<'_, PyAny>>,
    view: usize,
    min_score: f32,
    labels: Option<Vec<String>>,
) -> PyResult<States> {
    let dir = existing_path(episode, "episode")?;
    let embedding_dir = embedding
        .map(|e| existing_path(e, "embedding"))
        .transpose()?;
    if !(0.0..=1.0).contains(&min_score) {
        return Err(PyValueError::new_err(format!(
            "min_score must lie in [0, 1], not {min_score}"
        )));
    }
    enum Source {
        Detector(Detected),
        Truth,
    }
    let source = if let Ok(d) = detector.cast::<Detector>() {
        Source::Detector(Detected(d.get().shared()))
    } else if detector
        .extract::<String>()
        .is_ok_and(|s| s == GROUND_TRUTH)
    {
        Source::Truth
    } else {
        return Err(PyTypeError::new_err(format!(
            "detector must be a dreamitate.Detector or \"{GROUND_TRUTH}\""
        )));
    };
    let frames = py
        .detach(|| -> Result<_, String> {
            let e = |e: &dyn std::fmt::Display| e.to_string();
            let rec = Recording::open(&dir).map_err(|x| e(&x))?;
            if view >= rec.num_views() {
                return Err(format!(
                    "view {view} does not exist ({} views)",
                    rec.num_views()
                ));
            }
            let emb = embedding_dir
                .as_deref()
                .map(Embedding::load)
                .transpose()
                .map_err(|x| e(&x))?;
            let (perception, kind): (Box<dyn Perception>, _) = match &source {
                Source::Detector(d) => (Box::new(d.clone()), PerceptionKind::Detector),
                Source::Truth => (
                    Box::new(GroundTruth::new(Episode::open(&dir).map_err(|x| e(&x))?)),
                    PerceptionKind::Gt,
                ),
            };
            let labels = labels.unwrap_or_default();
            let config = StateConfig {
                appearance: emb.is_some(),
                min_score,
                tracking: Tracking::Kalman(tracker_for(kind)),
                ..StateConfig::default()
            };
            let states = states_of_episode(
                emb.as_ref(),
                &rec,
                view,
                &labels,
                &config,
                perception.as_ref(),
            )
            .map_err(|x| e(&x))?;
            let labels = if labels.is_empty() {
                match &emb {
                    Some(m) if !m.config.labels.is_empty() => m.config.labels.clone(),
                    _ => rec.labels().to_vec(),
                }
            } else {
                labels
            };
            Ok((labels, states))
        })
        .map_err(crate::err)?;
    Ok(States {
        path: dir,
        labels: frames.0,
        frames: frames.1,
    })
}

/// The reward of one trial against a demonstration, per control step.
#[pyclass(module = "dreamitate", frozen)]
pub struct Reward {
    rewards: Vec<f64>,
    blocks: BTreeMap<String, Vec<f64>>,
    missing: Vec<Vec<String>>,
}

#[pymethods]
impl Reward {
    /// Eq. 1's reward at each control step both episodes have (float64; 0 is the best).
    #[getter]
    fn per_step<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        Array1::from(self.rewards.clone())
            .into_pyarray(py)
            .into_any()
    }

    /// The mean over the steps.
    #[getter]
    fn mean(&self) -> f64 {
        self.rewards.iter().sum::<f64>() / self.rewards.len().max(1) as f64
    }

    /// Block name → weighted squared distance at each step: which part of φ the reward
    /// comes from.
    #[getter]
    fn block_sq_dist<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
        let d = pyo3::types::PyDict::new(py);
        for (k, v) in &self.blocks {
            d.set_item(k, Array1::from(v.clone()).into_pyarray(py))?;
        }
        Ok(d)
    }

    /// Per step, the objects whose estimate in the trial frame was carried over.
    #[getter]
    fn trial_missing(&self) -> Vec<Vec<String>> {
        self.missing.clone()
    }

    fn __len__(&self) -> usize {
        self.rewards.len()
    }

    fn __repr__(&self) -> String {
        format!(
            "Reward(steps={}, mean={:.6})",
            self.rewards.len(),
            self.mean()
        )
    }
}

/// Eq. 1's reward R = −α·½‖Δ‖² − β·√(‖Δ‖² + γ), Δ = φ(trial) − φ(demonstration), at each
/// control step (the first frame of each step of each :class:`States`), over the steps both
/// have. Both must be measured alike (same labels and parts).
#[pyfunction]
#[pyo3(signature = (demonstration, trial, *, alpha = 10.0, beta = 0.001, gamma = 1e-5))]
pub fn reward(
    demonstration: &States,
    trial: &States,
    alpha: f64,
    beta: f64,
    gamma: f64,
) -> PyResult<Reward> {
    if demonstration.labels != trial.labels {
        return Err(PyValueError::new_err(format!(
            "the states are of different objects: {:?} and {:?}",
            demonstration.labels, trial.labels
        )));
    }
    let config = RewardConfig {
        alpha,
        beta,
        gamma,
        ..RewardConfig::default()
    };
    config
        .validate()
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    let steps = step_rewards(
        &config,
        &demonstration.labels,
        &demonstration.frames,
        &trial.frames,
    )
    .map_err(|e| PyValueError::new_err(e.to_string()))?;
    let mut blocks: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for s in &steps {
        for (name, d) in &s.block_sq_dist {
            blocks.entry(name.clone()).or_default().push(*d);
        }
    }
    Ok(Reward {
        rewards: steps.iter().map(|s| s.reward).collect(),
        blocks,
        missing: steps.iter().map(|s| s.trial_missing.clone()).collect(),
    })
}

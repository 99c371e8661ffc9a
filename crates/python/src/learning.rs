//! The learning stages from Python: `train_detector` (dreamed images from a bank, as
//! `dreamitate detector train` trains), `train_embedding` (the object time-contrastive network
//! on the detector's tubes, as the pipeline's embedding stage trains it), `learn` and
//! `evaluate` (the imitation loop of `dreamitate learn` / `evaluate`, on the simulator or on a
//! robot written in Python).
//!
//! Each runs through [`crate::work::run`]: progress goes to the caller's callback, Ctrl-C or
//! an exception stops the work at its next step or rollout, and the output is written into a
//! staging folder that appears at its destination only once complete, so a stopped stage
//! leaves nothing behind.

use crate::bank::{background_dirs, bank_dir, dream_config};
use crate::robot::{PyRobotSource, python_factory};
use crate::work::{self, Hook, Stopped};
use crate::{existing_path, must_not_exist};
use dreamitate_core::{Recording, io};
use dreamitate_detect::{
    Budget, DreamSource, ModelConfig, SampleSource, Start, TrainConfig as DetectTrainConfig,
};
use dreamitate_dream::{Dreamer, load_backgrounds};
use dreamitate_embed::model::EmbeddingKind;
use dreamitate_embed::state::StateConfig;
use dreamitate_embed::track::Tracking;
use dreamitate_imitate::ImitateError;
use dreamitate_imitate::agent::{RobotFactory, Starts, held_out_start, run_mean};
use dreamitate_imitate::learn::{IterationRecord, LearnConfig, learn as learn_loop};
use dreamitate_imitate::perceive::Detected;
use dreamitate_imitate::run::{
    EVALUATION_FILE, PerceptionKind, RunSpec, load_run, save_demonstration_track, save_run,
    setup_with_robots, tracker_for, write_rendered_rollouts,
};
use dreamitate_sim::tasks::TaskKind;
use numpy::IntoPyArray;
use numpy::ndarray::Array1;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use rayon::prelude::*;
use std::ops::ControlFlow;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// Any error of the work, as the message the caller sees.
type WorkResult<T> = Result<T, String>;

fn msg(e: impl std::fmt::Display) -> String {
    e.to_string()
}

/// What `train_detector` trained.
#[pyclass(module = "dreamitate", frozen, get_all)]
pub struct DetectorTraining {
    /// The model folder (``Detector.load`` reads it).
    path: PathBuf,
    steps: u64,
    /// Mean loss over the first and the last tenth of the steps.
    first_loss: f32,
    last_loss: f32,
    seconds: f64,
    labels: Vec<String>,
}

#[pymethods]
impl DetectorTraining {
    fn __repr__(&self) -> String {
        format!(
            "DetectorTraining(path='{}', steps={}, loss {:.3} -> {:.3}, {:.1} s)",
            self.path.display(),
            self.steps,
            self.first_loss,
            self.last_loss,
            self.seconds
        )
    }
}

/// Trains the instance detector for ``steps`` optimiser steps on images dreamed on the fly
/// from ``bank`` (an :class:`ObjectBank` or its folder) over ``backgrounds`` (episodes, image
/// folders or PNG files), as ``dreamitate detector train`` does, and writes the model folder
/// ``out``. Every random choice follows ``seed``. ``progress(stage, done, total)`` is called
/// after each step; a Ctrl-C or an exception from it stops the training at the next step and
/// leaves no model folder.
#[pyfunction]
#[pyo3(signature = (
    bank, backgrounds, out, *, steps = 300, seed = 0, batch_size = None,
    background_frames = vec![0], view = 0, config = None, overwrite = false, progress = None
))]
#[allow(clippy::too_many_arguments)]
pub fn train_detector(
    py: Python<'_>,
    bank: &Bound<'_, PyAny>,
    backgrounds: &Bound<'_, PyAny>,
    out: PathBuf,
    steps: u64,
    seed: u64,
    batch_size: Option<usize>,
    background_frames: Vec<usize>,
    view: usize,
    config: Option<PathBuf>,
    overwrite: bool,
    progress: Option<&Bound<'_, PyAny>>,
) -> PyResult<DetectorTraining> {
    let bank = bank_dir(bank)?;
    let backgrounds = background_dirs(backgrounds)?;
    let dream = dream_config(config)?;
    must_not_exist(&out, overwrite)?;
    if steps == 0 || batch_size == Some(0) {
        return Err(PyValueError::new_err(
            "steps and batch_size must be at least 1",
        ));
    }
    work::run(py, progress, |hook| -> WorkResult<_> {
        let mut inputs = vec![bank.as_path()];
        inputs.extend(backgrounds.iter().map(PathBuf::as_path));
        io::check_output_apart(&out, &inputs).map_err(msg)?;
        let staged =
            io::StagedDir::create(&out, io::Existing::replace_if(overwrite)).map_err(msg)?;
        let b = dreamitate_dream::ObjectBank::load(&bank).map_err(msg)?;
        let frames =
            load_backgrounds(&backgrounds, &background_frames, view, false).map_err(msg)?;
        let (w, h) = ModelConfig::stride_size(frames[0].width(), frames[0].height());
        let source = DreamSource::new(Dreamer::new(b, frames, dream, seed).map_err(msg)?);
        let labels = SampleSource::labels(&source).to_vec();
        let model = ModelConfig::new(labels.clone(), w, h);
        let defaults = DetectTrainConfig::default();
        let cfg = DetectTrainConfig {
            budget: Budget::Steps(steps),
            seed,
            batch_size: batch_size.unwrap_or(defaults.batch_size),
            ..defaults
        };
        let report =
            dreamitate_detect::train(&source, model, cfg, staged.path(), Start::Fresh, &mut |p| {
                hook.progress("train_detector", p.step, p.total_steps);
                if hook.stopped() {
                    ControlFlow::Break(())
                } else {
                    ControlFlow::Continue(())
                }
            })
            .map_err(msg)?;
        if hook.stopped() {
            return Err(msg(Stopped));
        }
        staged.commit().map_err(msg)?;
        Ok(DetectorTraining {
            path: out.clone(),
            steps: report.steps,
            first_loss: report.first_loss,
            last_loss: report.last_loss,
            seconds: report.elapsed_s,
            labels,
        })
    })
}

/// What `train_embedding` trained.
#[pyclass(module = "dreamitate", frozen, get_all)]
pub struct EmbeddingTraining {
    /// The model folder (``states(..., embedding=path)`` and ``learn`` read it).
    path: PathBuf,
    steps: usize,
    first_loss: f64,
    final_loss: f64,
    /// Time-ordering accuracy on the training tubes and on the held-out view's (0.5 = chance).
    train_order_accuracy: f64,
    heldout_order_accuracy: Option<f64>,
    /// Object tubes the network learned from (the held-out view's included).
    tubes: usize,
    seconds: f64,
}

#[pymethods]
impl EmbeddingTraining {
    fn __repr__(&self) -> String {
        format!(
            "EmbeddingTraining(path='{}', steps={}, loss {:.3} -> {:.3}, order accuracy {:.3})",
            self.path.display(),
            self.steps,
            self.first_loss,
            self.final_loss,
            self.train_order_accuracy
        )
    }
}

/// Trains the object time-contrastive embedding of ``demo`` (an :class:`Episode` or its
/// folder) for ``steps`` steps on the object tubes ``detector`` (a :class:`Detector`) finds
/// along it, as the pipeline's embedding stage does: the demonstration's last view is held out
/// to measure time ordering on a view the network never saw (when it has more than one).
/// Writes the model folder ``out``. ``progress`` and stopping as in :func:`train_detector`.
#[pyfunction]
#[pyo3(signature = (demo, detector, out, *, steps = 300, seed = 0, min_score = 0.5, overwrite = false, progress = None))]
#[allow(clippy::too_many_arguments)]
pub fn train_embedding(
    py: Python<'_>,
    demo: &Bound<'_, PyAny>,
    detector: &Bound<'_, crate::detector::Detector>,
    out: PathBuf,
    steps: usize,
    seed: u64,
    min_score: f32,
    overwrite: bool,
    progress: Option<&Bound<'_, PyAny>>,
) -> PyResult<EmbeddingTraining> {
    let demo_dir = existing_path(demo, "demonstration")?;
    must_not_exist(&out, overwrite)?;
    if steps == 0 {
        return Err(PyValueError::new_err("steps must be at least 1"));
    }
    let detected = Detected(detector.get().shared());
    work::run(py, progress, |hook| -> WorkResult<_> {
        io::check_output_apart(&out, &[demo_dir.as_path()]).map_err(msg)?;
        let staged =
            io::StagedDir::create(&out, io::Existing::replace_if(overwrite)).map_err(msg)?;
        let demo = Recording::open(&demo_dir).map_err(msg)?;
        let trained = dreamitate_pipeline::artefacts::train_embedding(
            &demo,
            Some(detected),
            EmbeddingKind::ObjectTubes,
            steps,
            seed,
            min_score,
            &mut |step, _| {
                hook.progress("train_embedding", step as u64 + 1, Some(steps as u64));
                if hook.stopped() {
                    ControlFlow::Break(())
                } else {
                    ControlFlow::Continue(())
                }
            },
        )
        .map_err(msg)?;
        trained.embedding.write_files(staged.path()).map_err(msg)?;
        staged.commit().map_err(msg)?;
        let s = &trained.embedding.config.training;
        Ok(EmbeddingTraining {
            path: out.clone(),
            steps: s.steps,
            first_loss: s.first_loss,
            final_loss: s.final_loss,
            train_order_accuracy: s.train_order_accuracy,
            heldout_order_accuracy: s.heldout_order_accuracy,
            tubes: trained.tubes,
            seconds: s.seconds,
        })
    })
}

/// One iteration of `learn`, as `iterations.json` records it.
#[pyclass(module = "dreamitate", frozen, get_all)]
pub struct Iteration {
    iteration: usize,
    /// Mean and standard deviation over the rollouts of the summed per-step cost (−Eq. 1 plus
    /// the action penalty; lower is better).
    mean_cost: f64,
    std_cost: f64,
    /// Rollouts that passed the robot's success test (recorded, never learned from).
    successes: usize,
    rollouts: usize,
    seconds: f64,
}

#[pymethods]
impl Iteration {
    fn __repr__(&self) -> String {
        format!(
            "Iteration({}: cost {:.4} ± {:.4}, success {}/{})",
            self.iteration, self.mean_cost, self.std_cost, self.successes, self.rollouts
        )
    }
}

/// What `learn` learned: the run folder (``evaluate`` reads it) and each iteration.
#[pyclass(module = "dreamitate", frozen)]
pub struct LearnResult {
    #[pyo3(get)]
    path: PathBuf,
    #[pyo3(get)]
    iterations: Vec<Py<Iteration>>,
    /// Entries of the learner's state x_t: tool pose, its change, joints, φ.
    #[pyo3(get)]
    state_dim: usize,
    /// Control steps of an episode plus the final state.
    #[pyo3(get)]
    horizon: usize,
    costs: Vec<f64>,
}

#[pymethods]
impl LearnResult {
    /// The mean cost of each iteration's rollouts (float64), the curve a plot shows.
    #[getter]
    fn mean_cost<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        Array1::from(self.costs.clone()).into_pyarray(py).into_any()
    }

    fn __repr__(&self) -> String {
        format!(
            "LearnResult(path='{}', iterations={}, state_dim={})",
            self.path.display(),
            self.iterations.len(),
            self.state_dim
        )
    }
}

/// Perception settings from Python's arguments.
fn perception_of(
    perception: &str,
    detector: Option<&Bound<'_, PyAny>>,
) -> PyResult<(PerceptionKind, Option<PathBuf>)> {
    let kind: PerceptionKind = perception.parse().map_err(PyValueError::new_err)?;
    let dir = detector.map(|d| existing_path(d, "detector")).transpose()?;
    if kind == PerceptionKind::Detector && dir.is_none() {
        return Err(PyValueError::new_err(
            "perception=\"detector\" needs detector= (a model folder)",
        ));
    }
    Ok((kind, dir))
}

/// The rollouts' robots: the simulator's own (stopped by the hook before each rollout), or the
/// caller's Python robot.
fn robots_for(
    robot: Option<PyRobotSource>,
    hook: &Hook,
) -> impl FnOnce(Box<RobotFactory>) -> Box<RobotFactory> {
    let hook = hook.clone();
    move |sim| match robot {
        Some(r) => python_factory(r, hook),
        None => Box::new(move || {
            if hook.stopped() {
                return Err(ImitateError::Robot(Stopped.to_string()));
            }
            sim()
        }),
    }
}

/// Runs `f` on one thread when the robot is a single Python object (its episodes cannot
/// interleave), else on the global pool (the simulator and a factory run rollouts in
/// parallel). The rollouts are seeded by their index, so the result is the same either way.
fn on_robot_threads<T: Send>(
    sequential: bool,
    f: impl FnOnce() -> WorkResult<T> + Send,
) -> WorkResult<T> {
    if sequential {
        rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .map_err(msg)?
            .install(f)
    } else {
        f()
    }
}

/// Learns a controller for ``task`` from the demonstration ``demo`` (an :class:`Episode` or its
/// folder) with PILQR on the object-centric state, as ``dreamitate learn`` does, and writes the
/// run folder ``out``. Objects are perceived by ``perception``: ``"detector"`` (with
/// ``detector``, a model folder), ``"blob"`` (colour thresholds from the demonstration's
/// recorded object colours) or ``"gt"`` (the simulator's segmentation; evaluation only). With
/// ``embedding`` φ also holds appearance. ``robot``: ``None`` for the simulator, else a
/// :class:`dreamitate.Robot` (its rollouts run one after another) or a zero-argument callable
/// returning a new one per rollout (rollouts then run in parallel threads). ``progress(stage,
/// done, total)`` is called after each iteration; Ctrl-C or an exception stops learning before
/// the next rollout and leaves no run folder.
#[pyfunction]
#[pyo3(signature = (
    task, demo, out, *, perception = "detector", detector = None, embedding = None,
    iterations = 3, samples = 15, seed = 0, start_radius = 0.1, fixed_start = false,
    min_score = 0.5, render = 0, robot = None, overwrite = false, progress = None
))]
#[allow(clippy::too_many_arguments)]
pub fn learn(
    py: Python<'_>,
    task: &str,
    demo: &Bound<'_, PyAny>,
    out: PathBuf,
    perception: &str,
    detector: Option<&Bound<'_, PyAny>>,
    embedding: Option<&Bound<'_, PyAny>>,
    iterations: usize,
    samples: usize,
    seed: u64,
    start_radius: f64,
    fixed_start: bool,
    min_score: f32,
    render: usize,
    robot: Option<&Bound<'_, PyAny>>,
    overwrite: bool,
    progress: Option<&Bound<'_, PyAny>>,
) -> PyResult<LearnResult> {
    let task: TaskKind = task.parse().map_err(PyValueError::new_err)?;
    let demo = existing_path(demo, "demonstration")?;
    let (perception, detector) = perception_of(perception, detector)?;
    let embedding = embedding
        .map(|e| existing_path(e, "embedding"))
        .transpose()?;
    must_not_exist(&out, overwrite)?;
    if iterations == 0 {
        return Err(PyValueError::new_err("iterations must be at least 1"));
    }
    if !(start_radius.is_finite() && start_radius > 0.0) {
        return Err(PyValueError::new_err("start_radius must be > 0 metres"));
    }
    let robot = robot.map(PyRobotSource::of).transpose()?;
    let sequential = robot.as_ref().is_some_and(PyRobotSource::is_instance);
    let spec = RunSpec {
        task,
        demo: demo.clone(),
        view: 0,
        fused_views: Vec::new(),
        perception,
        detector: detector.clone(),
        embedding: embedding.clone(),
        state: StateConfig {
            appearance: embedding.is_some(),
            min_score,
            tracking: Tracking::Kalman(tracker_for(perception)),
            ..StateConfig::default()
        },
        start_radius,
        starts: if fixed_start {
            Starts::Fixed(seed)
        } else {
            Starts::Random
        },
        learn: LearnConfig {
            iterations,
            samples,
            seed,
            ..LearnConfig::default()
        },
        options: None,
        appearance_components: None,
        start_xy: None,
        blob_colours: None,
    };
    let (records, state_dim, horizon) = work::run(py, progress, |hook| {
        on_robot_threads(sequential, || {
            let mut inputs = vec![demo.as_path()];
            inputs.extend(detector.as_deref());
            inputs.extend(embedding.as_deref());
            io::check_output_apart(&out, &inputs).map_err(msg)?;
            let staged =
                io::StagedDir::create(&out, io::Existing::replace_if(overwrite)).map_err(msg)?;
            let mut s = setup_with_robots(&spec, robots_for(robot, hook)).map_err(msg)?;
            let (cost, init) = s.problem(&spec.learn, seed).map_err(msg)?;
            let (controller, records) = learn_loop(
                &s.agent,
                cost,
                init,
                &spec.learn,
                &mut |r: &IterationRecord| {
                    hook.progress("learn", r.iteration as u64 + 1, Some(iterations as u64));
                },
            )
            .map_err(msg)?;
            if hook.stopped() {
                return Err(msg(Stopped));
            }
            save_run(staged.path(), &spec, &controller, &records).map_err(msg)?;
            // What `dreamitate learn` writes too, for the run's page.
            save_demonstration_track(staged.path(), &s.demo).map_err(msg)?;
            // Seed 1 is `evaluate`'s default, so the rendered starts are among the evaluated.
            write_rendered_rollouts(staged.path(), &s.agent, &controller, render, 1)
                .map_err(msg)?;
            if hook.stopped() {
                return Err(msg(Stopped));
            }
            staged.commit().map_err(msg)?;
            Ok((records, s.layout.dim(), s.horizon))
        })
    })?;
    let costs = records.iter().map(|r| r.mean_cost).collect();
    let iterations = records
        .into_iter()
        .map(|r| {
            Py::new(
                py,
                Iteration {
                    iteration: r.iteration,
                    mean_cost: r.mean_cost,
                    std_cost: r.std_cost,
                    successes: r.successes,
                    rollouts: r.rollouts,
                    seconds: r.seconds,
                },
            )
        })
        .collect::<PyResult<_>>()?;
    Ok(LearnResult {
        path: out,
        iterations,
        state_dim,
        horizon,
        costs,
    })
}

/// One held-out rollout of `evaluate`.
#[pyclass(module = "dreamitate", frozen, get_all)]
pub struct Rollout {
    /// The start number the robot was reset to.
    start: u64,
    success: bool,
    /// The success test's reason, with its measured numbers.
    detail: String,
    /// Object-frames whose centroid came from the tracker instead of a measurement.
    tracked_frames: usize,
}

#[pymethods]
impl Rollout {
    fn __repr__(&self) -> String {
        format!(
            "Rollout(start={}, success={}, detail='{}')",
            self.start, self.success, self.detail
        )
    }
}

/// What `evaluate` measured.
#[pyclass(module = "dreamitate", frozen, get_all)]
pub struct Evaluation {
    starts: usize,
    successes: usize,
    success_rate: f64,
    rollouts: Vec<Py<Rollout>>,
}

#[pymethods]
impl Evaluation {
    fn __repr__(&self) -> String {
        format!(
            "Evaluation({}/{} held-out starts succeeded)",
            self.successes, self.starts
        )
    }
}

/// Runs the mean of the controller learned in ``run`` (a folder written by :func:`learn`, or
/// its result) from ``starts`` held-out starts of ``seed``, as ``dreamitate evaluate`` does,
/// and writes ``evaluation.json`` into the run. ``robot`` and ``progress`` (called per
/// finished rollout) as in :func:`learn`.
#[pyfunction]
#[pyo3(signature = (run, *, starts = 20, seed = 1, robot = None, progress = None))]
pub fn evaluate(
    py: Python<'_>,
    run: &Bound<'_, PyAny>,
    starts: usize,
    seed: u64,
    robot: Option<&Bound<'_, PyAny>>,
    progress: Option<&Bound<'_, PyAny>>,
) -> PyResult<Evaluation> {
    let dir = existing_path(run, "run")?;
    if starts == 0 {
        return Err(PyValueError::new_err("starts must be at least 1"));
    }
    let robot = robot.map(PyRobotSource::of).transpose()?;
    let sequential = robot.as_ref().is_some_and(PyRobotSource::is_instance);
    let records = work::run(py, progress, |hook| {
        on_robot_threads(sequential, || {
            let (spec, controller) = load_run(&dir).map_err(msg)?;
            let s = setup_with_robots(&spec, robots_for(robot, hook)).map_err(msg)?;
            if controller.dim_x() != s.layout.dim() || controller.horizon() != s.horizon {
                return Err(format!(
                    "the controller ({} states, {} steps) does not fit this setup ({} states, \
                     {} steps)",
                    controller.dim_x(),
                    controller.horizon(),
                    s.layout.dim(),
                    s.horizon
                ));
            }
            let done = Arc::new(AtomicU64::new(0));
            let rollouts = (0..starts as u64)
                .into_par_iter()
                .map(|i| {
                    let r = run_mean(&s.agent, &controller, held_out_start(seed, i));
                    let n = done.fetch_add(1, Ordering::SeqCst) + 1;
                    hook.progress("evaluate", n, Some(starts as u64));
                    r
                })
                .collect::<Result<Vec<_>, _>>()
                .map_err(msg)?;
            if hook.stopped() {
                return Err(msg(Stopped));
            }
            let successes = rollouts
                .iter()
                .filter(|r| r.verdict.as_ref().is_some_and(|v| v.success))
                .count();
            // The fields `dreamitate evaluate` writes, so the run's page reads either.
            io::write_json(
                &dir.join(EVALUATION_FILE),
                &serde_json::json!({
                    "starts": starts,
                    "successes": successes,
                    "success_rate": successes as f64 / starts as f64,
                    "rollouts": rollouts,
                }),
            )
            .map_err(msg)?;
            Ok(rollouts)
        })
    })?;
    let successes = records
        .iter()
        .filter(|r| r.verdict.as_ref().is_some_and(|v| v.success))
        .count();
    let rollouts = records
        .into_iter()
        .map(|r| {
            let (success, detail) = r
                .verdict
                .map_or((false, "no verdict".to_string()), |v| (v.success, v.detail));
            Py::new(
                py,
                Rollout {
                    start: r.start,
                    success,
                    detail,
                    tracked_frames: r.tracked_frames,
                },
            )
        })
        .collect::<PyResult<_>>()?;
    Ok(Evaluation {
        starts,
        successes,
        success_rate: successes as f64 / starts as f64,
        rollouts,
    })
}

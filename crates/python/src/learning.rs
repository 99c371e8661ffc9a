//! The learning stages from Python: `train_detector` (the pipeline's detector rounds,
//! [`dreamitate_pipeline::artefacts::detector_rounds`], as `dreamitate quickstart` and
//! `experiment` train the detector), `train_embedding` (the object time-contrastive network on
//! the detector's tubes, as the pipeline's embedding stage trains it), `learn` and `evaluate` (the imitation loop of `dreamitate learn` / `evaluate`, on the simulator or on a
//! robot written in Python).
//!
//! Each runs through [`crate::work::run`]: progress goes to the caller's callback, Ctrl-C or
//! an exception stops the work at its next step or rollout, and the output is written into a
//! staging folder that appears at its destination only once complete, so a stopped stage
//! leaves nothing behind.

use crate::bank::bank_dir;
use crate::robot::{PyRobotSource, python_factory};
use crate::work::{self, Hook, Stopped};
use crate::{existing_path, must_not_exist};
use dreamitate_core::{Recording, io};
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
use dreamitate_pipeline::artefacts::{self, DetectorInputs, stage};
use dreamitate_pipeline::figures::DetectorFigures;
use dreamitate_pipeline::{Recipe, Stages, TaskPlan};
use dreamitate_sim::tasks::TaskKind;
use numpy::IntoPyArray;
use numpy::ndarray::Array1;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// Any error of the work, as the message the caller sees.
type WorkResult<T> = Result<T, String>;

fn msg(e: impl std::fmt::Display) -> String {
    e.to_string()
}

/// One training round of `train_detector`, as its stage's `stage.json` records it.
#[pyclass(module = "dreamitate", frozen, get_all)]
pub struct DetectorRound {
    /// The stage: ``"detector-bank"`` (the bank alone over the empty scene) or ``"detector"``
    /// (fine-tuned with the demonstration's clutter).
    name: String,
    /// The round's model folder.
    path: PathBuf,
    /// The step of the checkpoint the model folder holds, and the steps planned.
    steps: u64,
    planned_steps: u64,
    /// The time cap (``max_minutes``) stopped the round at its last checkpoint.
    cut_short: bool,
    /// Mean loss over the first and the last tenth of the steps.
    first_loss: f32,
    last_loss: f32,
    seconds: f64,
    /// Background images dreamed over (the empty scene, plus the painted-out scenes).
    backgrounds: usize,
}

#[pymethods]
impl DetectorRound {
    fn __repr__(&self) -> String {
        format!(
            "DetectorRound('{}', steps={}/{}, loss {:.3} -> {:.3}, {:.1} s)",
            self.name,
            self.steps,
            self.planned_steps,
            self.first_loss,
            self.last_loss,
            self.seconds
        )
    }
}

impl DetectorRound {
    fn of(name: &str, path: PathBuf, f: &DetectorFigures) -> Self {
        Self {
            name: name.to_string(),
            path,
            steps: f.steps,
            planned_steps: f.planned_steps,
            cut_short: f.cut_short,
            first_loss: f.first_loss,
            last_loss: f.last_loss,
            seconds: f.train_seconds,
            backgrounds: f.backgrounds,
        }
    }
}

/// The re-dreaming loop of `train_detector`.
#[pyclass(module = "dreamitate", frozen, get_all)]
pub struct Redream {
    /// The refined model folder.
    path: PathBuf,
    rounds: usize,
    /// Crops cut into the bank over every round.
    crops: usize,
    /// Label → frames of view 0 with a confident detection, before the first round (``None``:
    /// no round ran, every frame was covered) and after the last.
    confident_frames_before: Option<BTreeMap<String, usize>>,
    confident_frames_after: BTreeMap<String, usize>,
    /// Frames of view 0 the coverage counts.
    frames: Option<usize>,
}

#[pymethods]
impl Redream {
    fn __repr__(&self) -> String {
        format!(
            "Redream(rounds={}, crops={}, confident frames {:?} -> {:?})",
            self.rounds, self.crops, self.confident_frames_before, self.confident_frames_after
        )
    }
}

/// What `train_detector` trained.
#[pyclass(module = "dreamitate", frozen, get_all)]
pub struct DetectorTraining {
    /// The detector the rounds end with (``Detector.load`` reads it): the re-dreamed one where
    /// ``redream_rounds`` asked for it, else the second round's.
    path: PathBuf,
    labels: Vec<String>,
    /// The two training rounds, first on the bank alone, then with the clutter.
    rounds: Vec<Py<DetectorRound>>,
    /// Distractor crops cut from the demonstration: touching a task object (the arm or hand
    /// holding it) and elsewhere; ``clutter_crops`` is their sum.
    holder_crops: usize,
    clutter_crops: usize,
    /// Demonstration frames cut (every task object found confidently) and skipped.
    clutter_frames: usize,
    skipped_frames: usize,
    /// Painted-out demonstration frames the second round dreams over.
    scenes: usize,
    redream: Option<Py<Redream>>,
}

#[pymethods]
impl DetectorTraining {
    fn __repr__(&self, py: Python<'_>) -> String {
        let steps: Vec<u64> = self.rounds.iter().map(|r| r.borrow(py).steps).collect();
        format!(
            "DetectorTraining(path='{}', round steps {:?}, clutter crops {}, redream {})",
            self.path.display(),
            steps,
            self.clutter_crops,
            self.redream.is_some()
        )
    }
}

/// The pipeline's progress reports, handed on to the caller's callback.
struct HookProgress<'h>(&'h Hook);

impl dreamitate_pipeline::Progress for HookProgress<'_> {
    fn update(&self, what: &str, done: u64, total: Option<u64>, _loss: Option<f64>) {
        self.0.progress(what, done, total);
    }

    fn finish(&self, _what: &str) {}
}

/// Trains the instance detector as the command line's pipeline does, in its rounds (the same
/// code as ``dreamitate quickstart``'s detector stages): a first round on
/// images dreamed from ``bank`` (an :class:`ObjectBank` or its folder) over the empty scene of
/// ``background`` (the episode :func:`record_background` writes, or its folder); then, with
/// that detector, the clutter the demonstration ``demo`` (an :class:`Episode` or its folder,
/// view 0 the background's camera) shows besides the task objects is cut into the bank as
/// distractors and its frames, objects painted out, become backgrounds; a second round
/// fine-tunes on those; ``redream_rounds`` rounds of re-dreaming (``redream_steps`` steps
/// each) follow where the detector loses an object along the demonstration. ``steps`` is the
/// budget of both rounds (a third for the first, as ``quickstart --detector-steps``);
/// ``max_minutes`` caps their training time (``None``: no cap). The recipe is ``task``'s
/// (default: the demonstration's task) or the TOML file ``recipe``. Every random choice
/// follows ``seed``, so the same inputs give the command line's detector. Writes ``out``
/// (one folder per stage). ``progress(stage, done, total)`` is called per step (stages
/// ``"detector-bank"``, ``"clutter"``, ``"detector"``, ``"redream"``); a Ctrl-C or an
/// exception from it stops the work at the next step (the re-dreaming loop at its end) and
/// leaves no folder.
#[pyfunction]
#[pyo3(signature = (
    demo, background, bank, out, *, task = None, steps = 2_400, seed = 0, max_minutes = None,
    extra_demos = 0, redream_rounds = 0, redream_steps = 200, recipe = None, overwrite = false,
    progress = None
))]
#[allow(clippy::too_many_arguments)]
pub fn train_detector(
    py: Python<'_>,
    demo: &Bound<'_, PyAny>,
    background: &Bound<'_, PyAny>,
    bank: &Bound<'_, PyAny>,
    out: PathBuf,
    task: Option<&str>,
    steps: u64,
    seed: u64,
    max_minutes: Option<f64>,
    extra_demos: usize,
    redream_rounds: usize,
    redream_steps: u64,
    recipe: Option<PathBuf>,
    overwrite: bool,
    progress: Option<&Bound<'_, PyAny>>,
) -> PyResult<DetectorTraining> {
    let demo_dir = existing_path(demo, "demonstration")?;
    let background_dir = existing_path(background, "background episode")?;
    let bank = bank_dir(bank)?;
    let task: Option<TaskKind> = task
        .map(|t| t.parse().map_err(PyValueError::new_err))
        .transpose()?;
    if let Some(r) = &recipe {
        crate::must_exist(r, "recipe")?;
    }
    must_not_exist(&out, overwrite)?;
    if steps < 2 {
        return Err(PyValueError::new_err(
            "steps must be at least 2 (one per round)",
        ));
    }
    if redream_rounds > 0 && redream_steps == 0 {
        return Err(PyValueError::new_err("redream_steps must be at least 1"));
    }
    if max_minutes.is_some_and(|m| !(m.is_finite() && m > 0.0)) {
        return Err(PyValueError::new_err(
            "max_minutes must be a positive number of minutes (or None: no cap)",
        ));
    }
    let trained = work::run(py, progress, |hook| -> WorkResult<_> {
        let inputs = [demo_dir.as_path(), background_dir.as_path(), bank.as_path()];
        io::check_output_apart(&out, &inputs).map_err(msg)?;
        let demo = Recording::open(&demo_dir).map_err(msg)?;
        let background = Recording::open(&background_dir).map_err(msg)?;
        let task = match task {
            Some(t) => t,
            None => demo
                .meta()
                .task
                .parse()
                .map_err(|e| format!("the demonstration's task: {e}; name it with task="))?,
        };
        let mut plan = TaskPlan::for_task(task, seed).map_err(msg)?;
        if let Some(r) = &recipe {
            plan.recipe = Recipe::load(r).map_err(msg)?;
        }
        plan.set_detector_steps(steps).map_err(msg)?;
        plan.detector_max_minutes = max_minutes;
        plan.extra_demos = extra_demos;
        plan.redream_rounds = redream_rounds;
        plan.redream_steps = redream_steps;
        let staged =
            io::StagedDir::create(&out, io::Existing::replace_if(overwrite)).map_err(msg)?;
        let reports = HookProgress(hook);
        let mut stages = Stages::with_progress(staged.path(), &reports);
        let rounds = artefacts::detector_rounds(
            &mut stages,
            &plan,
            &DetectorInputs {
                demo: &demo,
                background: &background,
                bank: &bank,
                stop: Some(hook.stop_flag()),
            },
        )
        .map_err(msg)?;
        if hook.stopped() {
            return Err(msg(Stopped));
        }
        let labels = dreamitate_detect::store::read_config(rounds.model())
            .map_err(msg)?
            .0
            .labels;
        // The folders once the staging folder is `out`.
        let placed = |p: &std::path::Path| -> WorkResult<PathBuf> {
            p.strip_prefix(staged.path())
                .map(|rel| out.join(rel))
                .map_err(|_| format!("{} is outside the output folder", p.display()))
        };
        let placed_rounds = (
            placed(&rounds.first)?,
            placed(&rounds.second)?,
            placed(rounds.model())?,
            rounds
                .redream
                .as_ref()
                .map(|(p, _)| placed(p))
                .transpose()?,
        );
        staged.commit().map_err(msg)?;
        Ok((rounds, placed_rounds, labels))
    })?;
    let (rounds, (first, second, model, redream_dir), labels) = trained;
    let c = &rounds.clutter_figures;
    let redream = match (rounds.redream, redream_dir) {
        (Some((_, f)), Some(path)) => Some(Py::new(
            py,
            Redream {
                path,
                rounds: f.rounds,
                crops: f.crops,
                confident_frames_before: f.confident_frames_before.map(|v| v.into_iter().collect()),
                confident_frames_after: f.confident_frames_after.into_iter().collect(),
                frames: f.frames,
            },
        )?),
        _ => None,
    };
    Ok(DetectorTraining {
        path: model,
        labels,
        rounds: vec![
            Py::new(
                py,
                DetectorRound::of(stage::FIRST_DETECTOR, first, &rounds.first_figures),
            )?,
            Py::new(
                py,
                DetectorRound::of(stage::DETECTOR, second, &rounds.second_figures),
            )?,
        ],
        holder_crops: c.holders,
        clutter_crops: c.distractors,
        clutter_frames: c.frames,
        skipped_frames: c.skipped_frames,
        scenes: c.scenes,
        redream,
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
        scene: None,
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

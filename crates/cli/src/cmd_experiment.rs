//! `dreamitate experiment`: the paper's imitation experiments (IV.B) in simulation. Per method
//! and seed, learn with PILQR from one demonstration and record the training rollouts'
//! success per iteration and the final controller's success on held-out starts; then the mean
//! and spread over seeds as JSON, CSV, PNG plots (like the paper's Figs. 7–8) and a report.
//! Artefacts not given as paths (demonstration, detector, embeddings) are built from nothing
//! by the pipeline's stages ([`dreamitate_pipeline::artefacts`], the quickstart's, which read
//! no ground truth) into OUT/artefacts/, and kept for reruns.

use crate::tracking_args::TrackingArgs;
use anyhow::{Context, bail};
use clap::Args;
use dreamitate_core::stats::{mean_std, median, t95_half_width};
use dreamitate_core::{Recording, io};
use dreamitate_detect::Budget;
use dreamitate_embed::state::{BlockKind, StateConfig};
use dreamitate_imitate::agent::{RolloutRecord, Split, Starts, evaluate_split};
use dreamitate_imitate::learn::{IterationRecord, LearnConfig, learn};
use dreamitate_imitate::run::{
    EVALUATION_FILE, PerceptionKind, RunSpec, demonstration_perception_error, save_run, setup,
    write_rendered_rollouts,
};
use dreamitate_pipeline::artefacts;
use dreamitate_pipeline::{StageRecord, Stages, TaskPlan, plan as recipe};
use dreamitate_plot::{LinePlot, Series};
use dreamitate_sim::tasks::{BlackOutSetting, TaskKind, TaskOptions};
use serde::{Deserialize, Serialize};
use std::fmt::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// A way of perceiving the scene, as compared in the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// The detector, the object time-contrastive embedding and 3D centroids (the paper's).
    Ours,
    /// The detector and 3D centroids, without the embedding's appearance entries (the state
    /// truth and blob have).
    #[value(name = "ours-spatial")]
    OursSpatial,
    /// The frame-wide time-contrastive embedding (the paper's TCN baseline).
    Tcn,
    /// Colour blobs and 3D centroids (the paper's colour baseline).
    Blob,
    /// Simulator segmentation and 3D centroids: a diagnostic upper bound on perception (reads
    /// ground truth: a copy of the demonstration recorded with it, and the live simulator's).
    Truth,
}

impl Method {
    fn name(self) -> &'static str {
        match self {
            Self::Ours => "ours",
            Self::OursSpatial => "ours-spatial",
            Self::Tcn => "tcn",
            Self::Blob => "blob",
            Self::Truth => "truth",
        }
    }
}

/// Success-rate targets of the issue, per task (reported next to the figures).
fn target(task: TaskKind) -> f64 {
    match task {
        TaskKind::BlockOnBlock => 0.95,
        TaskKind::BlockInBowl => 0.90,
        TaskKind::RingOnTower => 0.80,
    }
}

/// Example: dreamitate experiment --task block-on-block --methods ours,tcn,blob --seeds 5
/// --iterations 3 --out runs/exp-bob (builds the demonstration, detector and embeddings into
/// runs/exp-bob/artefacts/; --demo, --detector, --embedding, --frame-embedding take given ones)
#[derive(Debug, Args)]
pub struct ExperimentArgs {
    /// Task: block-on-block, block-in-bowl or ring-on-tower.
    #[arg(long)]
    task: TaskKind,
    /// Methods to compare: ours, ours-spatial, tcn, blob, truth.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "ours,ours-spatial,tcn,blob"
    )]
    methods: Vec<Method>,
    /// Learning runs per method and detector (seeds 0..S: starts, exploration, dynamics
    /// prior).
    #[arg(long, default_value_t = 5)]
    seeds: u64,
    /// Detectors trained here per task (detector seeds 0..D: their own dreamed images and
    /// weights, and an object embedding on each one's tubes); a method that uses the detector
    /// runs every learning seed with each, so its figures include the spread one detector
    /// instance against another gives. A given --detector counts as one.
    #[arg(long, default_value_t = 3)]
    detector_seeds: u64,
    /// PILQR iterations per run.
    #[arg(long, default_value_t = 3)]
    iterations: usize,
    /// Rollouts per iteration.
    #[arg(long, default_value_t = 15)]
    samples: usize,
    /// Held-out starts the final controller of every run is evaluated on: the first of
    /// --split (the same starts for every method and seed).
    #[arg(long, default_value_t = 20)]
    eval_starts: usize,
    /// The held-out starts to evaluate on: `validation` (what any tuning looks at) or `test`
    /// (the starts reported figures come from). Both are disjoint from every training start.
    #[arg(long, value_enum, default_value = "validation")]
    split: SplitArg,
    /// Demonstration episode. Without one, a demonstration is recorded into
    /// OUT/artefacts/demo: the robot for block-on-block and block-in-bowl, the hand for
    /// ring-on-tower.
    #[arg(long)]
    demo: Option<PathBuf>,
    /// Black-out patches of a recorded demonstration (and so of the rollouts' frames) and of
    /// the detector's clutter demos, COUNT or COUNT,MAX_SIZE, or `none` (default for
    /// block-in-bowl: 4,16; none for the others). A given --demo keeps its own settings.
    #[arg(long, value_name = "COUNT[,MAX_SIZE]|none")]
    blackout: Option<BlackOutSetting>,
    /// Detector model (for ours); without one it is trained into OUT/artefacts/detector.
    #[arg(long)]
    detector: Option<PathBuf>,
    /// Object time-contrastive embedding (for ours); without one it is trained on the
    /// demonstration into OUT/artefacts/embedding.
    #[arg(long)]
    embedding: Option<PathBuf>,
    /// Frame-wide time-contrastive embedding (for tcn); without one it is trained on the
    /// demonstration into OUT/artefacts/frame-embedding.
    #[arg(long)]
    frame_embedding: Option<PathBuf>,
    /// Budget of a detector trained here, in wall-clock minutes (instead of steps: faster on
    /// a loaded machine, but the detector then depends on the load).
    #[arg(long, conflicts_with = "detector_steps")]
    detector_minutes: Option<f64>,
    /// Budget of a detector trained here, in optimizer steps (the quickstart's; past the
    /// plan's time cap training keeps its last checkpoint and the stage says it was cut short).
    #[arg(long, default_value_t = recipe::DETECTOR_STEPS)]
    detector_steps: u64,
    /// Wall-clock cap (minutes) on a detector trained here, past which it keeps its last
    /// checkpoint. Default none: an experiment's detector reaches its step budget however
    /// loaded the machine is, so its figures do not depend on the load (the quickstart's cap
    /// is there to keep it within its time).
    #[arg(long, value_parser = recipe::parse_cap)]
    detector_max_minutes: Option<f64>,
    /// Extra demonstrations, recorded camera-only and cut into clutter for the detector's
    /// dreaming like the demonstration (0: the demonstration alone, which is all the method
    /// has).
    #[arg(long, default_value_t = 0)]
    extra_demos: usize,
    /// Rounds of re-dreaming on the demonstration after each detector's training (0: none).
    #[arg(long, default_value_t = 0)]
    redream_rounds: usize,
    /// The camera the recordings and the rollouts are seen through: ideal, realsense or
    /// kinect (the published error models, `sim demo --help`). Artefacts already under
    /// OUT/artefacts are reused as they are: give another --out for another sensor.
    #[arg(long, default_value = "ideal", value_name = "ideal|realsense|kinect")]
    sensor: dreamitate_core::SensorModel,
    /// How often the dreamed images of a detector trained here show the task's carried
    /// object held from above by the arm or the hand (default: the task's plan, 0.4; see
    /// `DreamConfig::held_probability`).
    #[arg(long)]
    held_probability: Option<f32>,
    /// Training steps of an embedding trained here.
    #[arg(long, default_value_t = recipe::EMBED_STEPS)]
    embed_steps: usize,
    #[command(flatten)]
    tracking: TrackingArgs,
    /// Weight of φ's appearance entries in the cost relative to the spatial ones (ours).
    #[arg(long, default_value_t = 0.01)]
    appearance_weight: f64,
    /// Principal components of φ's appearance entries kept in the state (ours; 0 keeps all
    /// 32 per object, the paper's state).
    #[arg(long, default_value_t = 2)]
    appearance_components: usize,
    /// Detections scoring below this count as missed (ours), or, with the tracker's score
    /// floor, are weighed by score.
    #[arg(long, default_value_t = 0.5)]
    min_score: f32,
    /// Weight of the imitation cost's last 4 steps (the step before the release and the
    /// object's fall) relative to the others, GPS's final-step ramp.
    #[arg(long, default_value_t = LearnConfig::default().final_weight)]
    final_weight: f64,
    /// Output folder: results.json, results.csv, success.png, cost.png, report.md, runs/.
    #[arg(long)]
    out: PathBuf,
}

/// One learning run's figures (also `runs/<method>-s<seed>/experiment.json`, which lets a
/// rerun skip runs already done).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct RunResult {
    method: Method,
    seed: u64,
    /// The detector instance the run perceived through (methods that use one).
    #[serde(default)]
    detector_seed: Option<u64>,
    /// Per iteration: the training rollouts' success rate and mean cost, the dynamics fit's
    /// one-step error on φ's spatial entries, and the fraction of object-frames bridged by
    /// the tracker (perception misses).
    success: Vec<f64>,
    cost: Vec<f64>,
    model_error_spatial: Vec<Option<f64>>,
    /// The same over all of φ's entries (appearance included).
    #[serde(default)]
    model_error_phi: Vec<Option<f64>>,
    tracked_fraction: Vec<f64>,
    /// The final controller's success on the held-out starts.
    heldout_success: f64,
    heldout_tracked_fraction: f64,
    /// Median xy distance (mm) of the placed object from its goal over the held-out starts,
    /// where the success test reports it.
    heldout_median_offset_mm: Option<f64>,
    /// Median over the demonstration's steps of the distance (mm) between φ's spatial part
    /// as this method perceives it and as the episode's segmentation gives it (none for the
    /// frame-wide state, which has no spatial part).
    #[serde(default)]
    demo_spatial_error_mm: Option<f64>,
    seconds: f64,
    /// Why the run stopped, when it did not finish.
    error: Option<String>,
}

/// Per method: mean and spread over seeds of every per-iteration figure.
#[derive(Debug, Clone, Serialize)]
struct MethodSummary {
    method: Method,
    runs: usize,
    failed_runs: usize,
    success_mean: Vec<f64>,
    success_std: Vec<f64>,
    /// Mean cost relative to the same run's iteration 0 (methods' costs have different
    /// scales: φ has different entries).
    relative_cost_mean: Vec<f64>,
    relative_cost_std: Vec<f64>,
    model_error_spatial_mean: Vec<f64>,
    model_error_phi_mean: Vec<f64>,
    tracked_fraction_mean: Vec<f64>,
    heldout_mean: f64,
    heldout_std: f64,
    /// 95 % interval of the mean held-out success over every run (Student's t).
    heldout_ci95: [f64; 2],
    /// Per detector seed (none for methods without one): the mean held-out success of its runs.
    heldout_per_detector: Vec<(Option<u64>, f64)>,
    heldout_tracked_fraction_mean: f64,
    heldout_median_offset_mm_mean: f64,
    demo_spatial_error_mm_mean: f64,
}

fn summarise(method: Method, runs: &[&RunResult], iterations: usize) -> MethodSummary {
    let ok: Vec<&&RunResult> = runs.iter().filter(|r| r.error.is_none()).collect();
    let column = |f: &dyn Fn(&RunResult, usize) -> f64| -> (Vec<f64>, Vec<f64>) {
        (0..iterations)
            .map(|i| mean_std(&ok.iter().map(|r| f(r, i)).collect::<Vec<_>>()))
            .unzip()
    };
    let get = |v: &[f64], i: usize| v.get(i).copied().unwrap_or(f64::NAN);
    let (success_mean, success_std) = column(&|r, i| get(&r.success, i));
    let (relative_cost_mean, relative_cost_std) = column(&|r, i| get(&r.cost, i) / get(&r.cost, 0));
    let (model_error_spatial_mean, _) = column(&|r, i| {
        r.model_error_spatial
            .get(i)
            .copied()
            .flatten()
            .unwrap_or(f64::NAN)
    });
    let (model_error_phi_mean, _) = column(&|r, i| {
        r.model_error_phi
            .get(i)
            .copied()
            .flatten()
            .unwrap_or(f64::NAN)
    });
    let (tracked_fraction_mean, _) = column(&|r, i| get(&r.tracked_fraction, i));
    let each =
        |f: &dyn Fn(&RunResult) -> f64| mean_std(&ok.iter().map(|r| f(r)).collect::<Vec<_>>());
    let (heldout_mean, heldout_std) = each(&|r| r.heldout_success);
    let half = t95_half_width(&ok.iter().map(|r| r.heldout_success).collect::<Vec<_>>());
    let mut detector_seeds: Vec<Option<u64>> = ok.iter().map(|r| r.detector_seed).collect();
    detector_seeds.sort_unstable();
    detector_seeds.dedup();
    let heldout_per_detector = detector_seeds
        .into_iter()
        .map(|d| {
            let v: Vec<f64> = ok
                .iter()
                .filter(|r| r.detector_seed == d)
                .map(|r| r.heldout_success)
                .collect();
            (d, mean_std(&v).0)
        })
        .collect();
    MethodSummary {
        method,
        runs: runs.len(),
        failed_runs: runs.len() - ok.len(),
        success_mean,
        success_std,
        relative_cost_mean,
        relative_cost_std,
        model_error_spatial_mean,
        model_error_phi_mean,
        tracked_fraction_mean,
        heldout_mean,
        heldout_std,
        heldout_ci95: [heldout_mean - half, heldout_mean + half],
        heldout_per_detector,
        heldout_tracked_fraction_mean: each(&|r| r.heldout_tracked_fraction).0,
        heldout_median_offset_mm_mean: each(&|r| r.heldout_median_offset_mm.unwrap_or(f64::NAN)).0,
        demo_spatial_error_mm_mean: each(&|r| r.demo_spatial_error_mm.unwrap_or(f64::NAN)).0,
    }
}

#[derive(Debug, Serialize)]
struct Results<'a> {
    task: TaskKind,
    inputs: &'a Inputs,
    /// The artefact stages this call ran or found complete (given paths have none).
    artefacts: &'a [StageRecord],
    iterations: usize,
    samples: usize,
    eval_starts: usize,
    target: f64,
    methods: Vec<MethodSummary>,
    runs: &'a [RunResult],
}

/// `--split`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum SplitArg {
    Validation,
    Test,
}

impl From<SplitArg> for Split {
    fn from(s: SplitArg) -> Self {
        match s {
            SplitArg::Validation => Split::Validation,
            SplitArg::Test => Split::Test,
        }
    }
}

/// The seed of the held-out starts whose rollouts are rendered as pictures.
const EVAL_SEED: u64 = 1000;
const RUN_FILE: &str = "experiment.json";

/// The paths every run reads: given or built.
#[derive(Debug, Clone, Default, Serialize)]
struct Inputs {
    /// The demonstration every method learns from (camera-only when built here).
    demo: PathBuf,
    /// The same demonstration with its ground truth, for the truth method and the perception
    /// diagnostic alone.
    demo_truth: PathBuf,
    /// Where the simulator set the demonstration's objects (the trials' scene), when built here.
    start_xy: Option<Vec<[f64; 2]>>,
    /// The trials' scene options (distractors, occluders, black-out), when built here; a given
    /// demonstration's own otherwise.
    options: Option<TaskOptions>,
    /// The blob baseline's colours, from the object bank, when built here; a given
    /// demonstration's record of its objects otherwise.
    blob_colours: Option<Vec<dreamitate_embed::blob::BlobColour>>,
    /// Per detector seed, its detector and the object embedding on its tubes.
    detectors: Vec<DetectorInputs>,
    frame_embedding: Option<PathBuf>,
}

/// One detector instance and what was built on it.
#[derive(Debug, Clone, Serialize)]
struct DetectorInputs {
    /// `None` for a detector given with --detector.
    seed: Option<u64>,
    detector: PathBuf,
    embedding: Option<PathBuf>,
}

/// The artefacts the methods need: each given path, or built under OUT/artefacts.
/// The task's plan with the command line's settings, checked before anything is written.
fn plan(a: &ExperimentArgs) -> anyhow::Result<TaskPlan> {
    let mut plan = TaskPlan::for_task(a.task, 0)?;
    if let Some(b) = a.blackout {
        plan.recipe.blackout = b.0;
    }
    plan.set_detector_steps(a.detector_steps)?;
    if let Some(m) = a.detector_minutes {
        plan.detector_budget = Budget::Minutes(m);
    }
    plan.embed_steps = a.embed_steps;
    plan.extra_demos = a.extra_demos;
    plan.redream_rounds = a.redream_rounds;
    plan.sensor.model = a.sensor;
    plan.detector_max_minutes = a.detector_max_minutes;
    if let Some(p) = a.held_probability {
        plan.recipe.dream.held_probability = p;
        plan.recipe
            .dream
            .validate()
            .context("--held-probability must be a probability (0 to 1)")?;
    }
    Ok(plan)
}

fn inputs(
    a: &ExperimentArgs,
    plan: &TaskPlan,
    methods: &[Method],
    stages: &mut Stages,
) -> anyhow::Result<Inputs> {
    let (demo, demo_truth, start_xy, options, blob_colours) = match &a.demo {
        Some(d) => (Recording::open(d)?, d.clone(), None, None, None),
        None => {
            let demo = artefacts::demo(stages, plan)?;
            let truth = stages.root().join("demo-truth");
            if !truth.join("episode.json").exists() {
                record_truth_copy(plan, &truth)?;
            }
            let options = plan.scene(plan.recipe.demonstrator).options;
            let colours = if methods.contains(&Method::Blob) {
                let bank = dreamitate_dream::ObjectBank::load(&artefacts::bank(stages, plan)?)?;
                Some(artefacts::blob_colours(&bank)?)
            } else {
                None
            };
            (
                demo,
                truth,
                artefacts::demo_start_xy(stages)?,
                Some(options),
                colours,
            )
        }
    };
    let ours = methods.contains(&Method::Ours);
    let detector_needed = ours || methods.contains(&Method::OursSpatial);
    let mut detectors = Vec::new();
    match (&a.detector, detector_needed) {
        (Some(d), _) => detectors.push(DetectorInputs {
            seed: None,
            detector: d.clone(),
            embedding: a.embedding.clone(),
        }),
        (None, true) => {
            for k in 0..a.detector_seeds {
                // Each detector's stages in a folder of its own (the recordings in it are the
                // same: recording is deterministic).
                let mut own = Stages::new(stages.root().join(format!("detector-seed-{k}")));
                let plan = TaskPlan {
                    detector_seed: k,
                    ..plan.clone()
                };
                let detector = artefacts::refined_detector(&mut own, &plan)?;
                let embedding = match (&a.embedding, ours) {
                    (Some(e), _) => Some(e.clone()),
                    (None, true) => Some(artefacts::embedding(&mut own, &plan, &demo, &detector)?),
                    (None, false) => None,
                };
                stages.absorb(own, &format!("detector-seed-{k}/"));
                detectors.push(DetectorInputs {
                    seed: Some(k),
                    detector,
                    embedding,
                });
            }
        }
        (None, false) => {}
    }
    let frame_embedding = match (&a.frame_embedding, methods.contains(&Method::Tcn)) {
        (Some(e), _) => Some(e.clone()),
        (None, true) => Some(artefacts::frame_embedding(stages, plan, &demo)?),
        (None, false) => None,
    };
    Ok(Inputs {
        demo: demo.dir().to_owned(),
        demo_truth,
        start_xy,
        options,
        blob_colours,
        detectors,
        frame_embedding,
    })
}

/// The demonstration recorded again from its seed with ground truth (the same pixels:
/// recording is deterministic), for the truth method and the perception diagnostic; no stage
/// of the pipeline reads it.
fn record_truth_copy(plan: &TaskPlan, out: &Path) -> anyhow::Result<()> {
    use dreamitate_sim::record::{self, RecordConfig};
    record::record_demo(
        plan.task(),
        &plan.scene(plan.recipe.demonstrator),
        plan.seed,
        &RecordConfig {
            views: recipe::DEMO_VIEWS,
            fps: Some(recipe::DEMO_FPS),
            overwrite: true,
            sensor: plan.sensor.model,
            jpeg_quality: plan.sensor.jpeg_quality,
            ..RecordConfig::default()
        },
        out,
        &|_, _| {},
    )?;
    Ok(())
}

fn spec_of(
    a: &ExperimentArgs,
    inputs: &Inputs,
    method: Method,
    det: Option<&DetectorInputs>,
    seed: u64,
) -> anyhow::Result<RunSpec> {
    let need = |p: Option<&PathBuf>, what: &str| {
        p.cloned()
            .with_context(|| format!("method {} needs {what}", method.name()))
    };
    let (perception, detector, embedding) = match method {
        Method::Ours => (
            PerceptionKind::Detector,
            Some(need(det.map(|d| &d.detector), "a detector")?),
            Some(need(
                det.and_then(|d| d.embedding.as_ref()),
                "an object embedding",
            )?),
        ),
        Method::OursSpatial => (
            PerceptionKind::Detector,
            Some(need(det.map(|d| &d.detector), "a detector")?),
            None,
        ),
        // The frame-wide state never asks for objects; the perception is unused.
        Method::Tcn => (
            PerceptionKind::Gt,
            None,
            Some(need(
                inputs.frame_embedding.as_ref(),
                "a frame-wide embedding",
            )?),
        ),
        Method::Blob => (PerceptionKind::Blob, None, None),
        Method::Truth => (PerceptionKind::Gt, None, None),
    };
    let mut learn = LearnConfig {
        iterations: a.iterations,
        samples: a.samples,
        seed,
        final_weight: a.final_weight,
        ..LearnConfig::default()
    };
    learn
        .reward
        .block_weights
        .insert(BlockKind::Appearance, a.appearance_weight);
    Ok(RunSpec {
        task: a.task,
        demo: if method == Method::Truth {
            inputs.demo_truth.clone()
        } else {
            inputs.demo.clone()
        },
        view: 0,
        perception,
        detector,
        state: StateConfig {
            appearance: method == Method::Ours,
            min_score: a.min_score,
            ..StateConfig::default()
        },
        embedding,
        tracking: a.tracking.tracking(perception, a.min_score)?,
        start_radius: 0.10,
        starts: Starts::Random,
        learn,
        options: inputs.options.clone(),
        appearance_components: (a.appearance_components > 0).then_some(a.appearance_components),
        start_xy: inputs.start_xy.clone(),
        blob_colours: inputs.blob_colours.clone(),
    })
}

fn tracked_fraction(records: &[RolloutRecord], steps: usize, objects: usize) -> f64 {
    let frames = (records.len() * steps * objects).max(1) as f64;
    records.iter().map(|r| r.tracked_frames).sum::<usize>() as f64 / frames
}

/// The placement's offset from its target in millimetres, where the success test measured it.
fn offset_mm(r: &RolloutRecord) -> Option<f64> {
    Some(r.verdict.as_ref()?.placement_offset_m? * 1e3)
}

/// The folder of one run: `METHOD-dD-sS` for a run with detector seed D, `METHOD-sS` else.
fn run_dir(out: &Path, method: Method, detector_seed: Option<u64>, seed: u64) -> PathBuf {
    let d = detector_seed.map_or(String::new(), |d| format!("-d{d}"));
    out.join("runs")
        .join(format!("{}{d}-s{seed}", method.name()))
}

fn one_run(
    a: &ExperimentArgs,
    inputs: &Inputs,
    method: Method,
    det: Option<&DetectorInputs>,
    seed: u64,
) -> anyhow::Result<RunResult> {
    let detector_seed = det.and_then(|d| d.seed);
    let dir = run_dir(&a.out, method, detector_seed, seed);
    let t0 = Instant::now();
    let spec = spec_of(a, inputs, method, det, seed)?;
    let mut s = setup(&spec)?;
    let (cost, init) = s.problem(&spec.learn, seed)?;
    let objects = if s.layout.phi_kinds.contains(&BlockKind::Spatial) {
        s.demo.start_xy.as_ref().map_or(2, Vec::len)
    } else {
        0
    };
    let steps = s.horizon;
    let demo_spatial_error_mm = if objects > 0 {
        // A diagnostic: the perception along the demonstration against its ground truth.
        let e = demonstration_perception_error(&RunSpec {
            demo: inputs.demo_truth.clone(),
            ..spec.clone()
        })?;
        Some(1e3 * median(&e))
    } else {
        None
    };
    let bar = crate::progress::bar(a.iterations as u64, method.name());
    let (controller, records) = learn(
        &s.agent,
        cost,
        init,
        &spec.learn,
        &mut |r: &IterationRecord| {
            bar.set_message(format!(
                "s{seed} cost {:.3} success {}/{}",
                r.mean_cost, r.successes, r.rollouts
            ));
            bar.inc(1);
        },
    )?;
    bar.finish_and_clear();
    save_run(&dir, &spec, &controller, &records)?;
    let heldout = evaluate_split(&s.agent, &controller, a.eval_starts, a.split.into())?;
    io::write_json(&dir.join(EVALUATION_FILE), &heldout)?;
    write_rendered_rollouts(&dir, &s.agent, &controller, 1, EVAL_SEED)?;
    let passed = heldout
        .iter()
        .filter(|r| r.verdict.as_ref().is_some_and(|v| v.success))
        .count();
    Ok(RunResult {
        method,
        seed,
        detector_seed,
        success: records.iter().map(IterationRecord::success_rate).collect(),
        cost: records.iter().map(|r| r.mean_cost).collect(),
        model_error_spatial: records
            .iter()
            .map(|r| r.model_error.map(|e| e.spatial))
            .collect(),
        model_error_phi: records
            .iter()
            .map(|r| r.model_error.map(|e| e.phi))
            .collect(),
        tracked_fraction: records
            .iter()
            .map(|r| tracked_fraction(&r.records, steps, objects))
            .collect(),
        heldout_success: passed as f64 / a.eval_starts.max(1) as f64,
        heldout_tracked_fraction: tracked_fraction(&heldout, steps, objects),
        heldout_median_offset_mm: {
            let offsets: Vec<f64> = heldout.iter().filter_map(offset_mm).collect();
            (!offsets.is_empty()).then(|| median(&offsets))
        },
        demo_spatial_error_mm,
        seconds: t0.elapsed().as_secs_f64(),
        error: None,
    })
}

pub fn run(a: ExperimentArgs) -> anyhow::Result<()> {
    if a.seeds == 0 || a.iterations == 0 || a.eval_starts == 0 || a.methods.is_empty() {
        bail!("--seeds, --iterations, --eval-starts and --methods must not be zero or empty");
    }
    let plan = plan(&a)?;
    a.tracking.tracker(PerceptionKind::Detector, a.min_score)?;
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let mut methods = a.methods.clone();
    methods.dedup();
    let mut stages = Stages::new(a.out.join("artefacts"));
    let inputs = inputs(&a, &plan, &methods, &mut stages)?;
    let mut runs = Vec::new();
    for &method in &methods {
        let uses_detector = matches!(method, Method::Ours | Method::OursSpatial);
        let dets: Vec<Option<&DetectorInputs>> = if uses_detector {
            inputs.detectors.iter().map(Some).collect()
        } else {
            vec![None]
        };
        for det in dets {
            for seed in 0..a.seeds {
                let detector_seed = det.and_then(|d| d.seed);
                let file = run_dir(&a.out, method, detector_seed, seed).join(RUN_FILE);
                if let Ok(done) = io::read_json::<RunResult>(&file)
                    && done.success.len() == a.iterations
                {
                    tracing::info!("{} seed {seed}: done earlier, kept", method.name());
                    runs.push(done);
                    continue;
                }
                let r = one_run(&a, &inputs, method, det, seed).unwrap_or_else(|e| {
                    tracing::warn!("{} seed {seed} failed: {e:#}", method.name());
                    RunResult {
                        method,
                        seed,
                        detector_seed,
                        success: Vec::new(),
                        cost: Vec::new(),
                        model_error_spatial: Vec::new(),
                        model_error_phi: Vec::new(),
                        tracked_fraction: Vec::new(),
                        heldout_success: f64::NAN,
                        heldout_tracked_fraction: f64::NAN,
                        heldout_median_offset_mm: None,
                        demo_spatial_error_mm: None,
                        seconds: 0.0,
                        error: Some(format!("{e:#}")),
                    }
                });
                if r.error.is_none() {
                    io::write_json(&file, &r)?;
                }
                tracing::info!(
                    "{}{} seed {seed}: success per iteration {:?}, held-out {:.2} ({:.0} s)",
                    method.name(),
                    detector_seed.map_or(String::new(), |d| format!(" detector {d}")),
                    r.success,
                    r.heldout_success,
                    r.seconds
                );
                runs.push(r);
            }
        }
    }
    let summaries: Vec<MethodSummary> = methods
        .iter()
        .map(|&m| {
            let rs: Vec<&RunResult> = runs.iter().filter(|r| r.method == m).collect();
            summarise(m, &rs, a.iterations)
        })
        .collect();
    let results = Results {
        task: a.task,
        inputs: &inputs,
        artefacts: stages.records(),
        iterations: a.iterations,
        samples: a.samples,
        eval_starts: a.eval_starts,
        target: target(a.task),
        methods: summaries,
        runs: &runs,
    };
    io::write_json(&a.out.join("results.json"), &results)?;
    io::write_atomic(&a.out.join("results.csv"), results_csv(&runs).as_bytes())?;
    write_plots(&a.out, &results)?;
    io::write_atomic(&a.out.join("report.md"), report(&results).as_bytes())?;
    print!("{}", table(&results));
    println!("{}", a.out.join("report.md").display());
    println!(
        "{}",
        dreamitate_report::experiment::write(&a.out)?.display()
    );
    Ok(())
}

fn results_csv(runs: &[RunResult]) -> String {
    let mut s = String::from(
        "method,seed,iteration,success_rate,mean_cost,model_error_spatial,tracked_fraction\n",
    );
    let num = |v: Option<f64>| v.map_or(String::new(), |x| format!("{x}"));
    for r in runs {
        for i in 0..r.success.len() {
            let _ = writeln!(
                s,
                "{},{},{i},{},{},{},{}",
                r.method.name(),
                r.seed,
                r.success[i],
                r.cost[i],
                num(r.model_error_spatial.get(i).copied().flatten()),
                r.tracked_fraction[i]
            );
        }
        let _ = writeln!(
            s,
            "{},{},heldout,{},,,{}",
            r.method.name(),
            r.seed,
            r.heldout_success,
            r.heldout_tracked_fraction
        );
    }
    s
}

fn write_plots(out: &Path, r: &Results) -> anyhow::Result<()> {
    let xs: Vec<f64> = (0..r.iterations).map(|i| i as f64).collect();
    let mut success = LinePlot::new(
        format!(
            "{}: success rate of the training rollouts (mean ± sd over seeds)",
            r.task
        ),
        "iteration",
        "success rate",
    )
    .y_range(0.0, 1.0);
    let mut cost = LinePlot::new(
        format!(
            "{}: cost relative to iteration 0 (mean ± sd over seeds)",
            r.task
        ),
        "iteration",
        "cost / cost at iteration 0",
    );
    for m in &r.methods {
        let clean = |v: &[f64]| {
            v.iter()
                .map(|x| if x.is_finite() { *x } else { 0.0 })
                .collect()
        };
        success = success.series(
            Series::xy(m.method.name(), xs.clone(), clean(&m.success_mean))
                .with_spread(clean(&m.success_std)),
        );
        cost = cost.series(
            Series::xy(m.method.name(), xs.clone(), clean(&m.relative_cost_mean))
                .with_spread(clean(&m.relative_cost_std)),
        );
    }
    success.write_png(&out.join("success.png"))?;
    cost.write_png(&out.join("cost.png"))?;
    Ok(())
}

fn pct(m: f64, s: f64) -> String {
    if m.is_finite() {
        format!("{:.0} ± {:.0} %", 100.0 * m, 100.0 * s)
    } else {
        "–".into()
    }
}

fn table(r: &Results) -> String {
    let mut t = String::from("| method |");
    for i in 0..r.iterations {
        let _ = write!(t, " iteration {i} |");
    }
    t.push_str(" held-out (final controller) | 95 % interval | per detector | runs |\n|---|");
    for _ in 0..=r.iterations {
        t.push_str("---:|");
    }
    t.push_str("---:|---|---:|\n");
    for m in &r.methods {
        let _ = write!(t, "| {} |", m.method.name());
        for i in 0..r.iterations {
            let _ = write!(t, " {} |", pct(m.success_mean[i], m.success_std[i]));
        }
        let per: Vec<String> = m
            .heldout_per_detector
            .iter()
            .filter_map(|(d, v)| Some(format!("d{}: {:.0} %", (*d)?, 100.0 * v)))
            .collect();
        let _ = writeln!(
            t,
            " **{}** | {} | {} | {}{} |",
            pct(m.heldout_mean, m.heldout_std),
            if m.heldout_ci95[0].is_finite() {
                format!(
                    "{:.0}–{:.0} %",
                    100.0 * m.heldout_ci95[0].max(0.0),
                    100.0 * m.heldout_ci95[1].min(1.0)
                )
            } else {
                "–".into()
            },
            if per.is_empty() {
                "–".into()
            } else {
                per.join(", ")
            },
            m.runs - m.failed_runs,
            if m.failed_runs > 0 {
                format!(" ({} failed)", m.failed_runs)
            } else {
                String::new()
            }
        );
    }
    t
}

fn report(r: &Results) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Imitation experiment: {}\n\nDemonstration `{}`; {} PILQR iterations × {} rollouts \
         per run, a new start within 10 cm of the demonstration's for every rollout; the final \
         controller's mean is run from {} held-out starts (the same for every run). Success is \
         the simulator's physical test, recorded and never used for learning. Iteration k's \
         column is the success rate of the rollouts of the controller after k updates (mean ± \
         sd over seeds).\n",
        r.task,
        r.inputs.demo.display(),
        r.iterations,
        r.samples,
        r.eval_starts
    );
    s.push_str(&table(r));
    let _ = writeln!(s, "\n## Artefacts\n");
    let given = |p: &Option<PathBuf>| {
        p.as_ref()
            .map_or("–".into(), |p| format!("`{}`", p.display()))
    };
    for d in &r.inputs.detectors {
        let _ = writeln!(
            s,
            "Detector{} `{}`, object embedding {}.",
            d.seed.map_or(String::new(), |k| format!(" (seed {k})")),
            d.detector.display(),
            given(&d.embedding),
        );
    }
    let _ = writeln!(
        s,
        "Frame-wide embedding {}.\n",
        given(&r.inputs.frame_embedding)
    );
    if r.artefacts.is_empty() {
        let _ = writeln!(s, "All given as paths: nothing was built.");
    } else {
        let (t, sum) =
            dreamitate_pipeline::time_table(r.artefacts, "built by an earlier call, kept");
        let _ = writeln!(
            s,
            "Built under `artefacts/` (time per stage; the figures of each stage are in its \
             `stage.json`):\n\n{t}| **all** | **{sum:.1}** | |"
        );
    }
    let _ = writeln!(
        s,
        "\n![success](success.png)\n\n![cost](cost.png)\n\nTarget for ours: ≥ {:.0} % after ≤ 2 \
         iterations.\n\n## Where each method stands\n\n| method | cost at the last iteration \
         / iteration 0 | dynamics one-step error on φ's spatial part (last iteration) | \
         object-frames bridged by the tracker (held-out) | φ's spatial part along the \
         demonstration vs the segmentation's (median mm) | median xy offset of the placed \
         object (held-out, mm) |\n|---|---:|---:|---:|---:|---:|",
        100.0 * r.target
    );
    let last = r.iterations - 1;
    let num = |v: f64, digits: usize| {
        if v.is_finite() {
            format!("{v:.digits$}")
        } else {
            "–".into()
        }
    };
    for m in &r.methods {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} |",
            m.method.name(),
            num(m.relative_cost_mean[last], 3),
            num(m.model_error_spatial_mean[last], 3),
            num(m.heldout_tracked_fraction_mean, 3),
            num(m.demo_spatial_error_mm_mean, 1),
            num(m.heldout_median_offset_mm_mean, 1),
        );
    }
    let find = |method: Method| r.methods.iter().find(|m| m.method == method);
    if let (Some(o), Some(sp)) = (find(Method::Ours), find(Method::OursSpatial)) {
        let _ = writeln!(
            s,
            "\nOurs and ours-spatial differ only in φ's appearance entries: the dynamics' \
             one-step error over all of φ (last iteration) is {} with them and {} without \
             (0 = exact, 1 = no better than \"nothing moves\").",
            num(o.model_error_phi_mean[last], 3),
            num(sp.model_error_phi_mean[last], 3)
        );
    }
    if let Some(ours) = r.methods.iter().find(|m| m.method == Method::Ours) {
        let _ = writeln!(s, "\n## Ours against the target\n");
        let reached = ours.heldout_mean >= r.target;
        if reached {
            let _ = writeln!(
                s,
                "Ours reaches {} on held-out starts (target {:.0} %).",
                pct(ours.heldout_mean, ours.heldout_std),
                100.0 * r.target
            );
        } else {
            let _ = writeln!(
                s,
                "Ours reaches {} on held-out starts, short of {:.0} %. Evidence by stage \
                 (`truth` is the same learner with perfect masks, so the gap between them is \
                 what perception costs):\n",
                pct(ours.heldout_mean, ours.heldout_std),
                100.0 * r.target
            );
            let truth = r.methods.iter().find(|m| m.method == Method::Truth);
            let _ = writeln!(
                s,
                "- **Perception**: along the demonstration, φ's spatial part with the detector \
                 lies a median {} mm from the segmentation's; {} of object-frames on held-out \
                 starts were bridged by the tracker (detector misses){}.",
                num(ours.demo_spatial_error_mm_mean, 1),
                num(ours.heldout_tracked_fraction_mean, 3),
                truth.map_or(String::new(), |t| format!(
                    "; truth: {}, held-out success {}",
                    num(t.heldout_tracked_fraction_mean, 3),
                    pct(t.heldout_mean, t.heldout_std)
                ))
            );
            let _ = writeln!(
                s,
                "- **Dynamics fit**: one-step error of the fitted linear dynamics on the next \
                 iteration's rollouts, φ's spatial part: {} (0 = exact, 1 = no better than \
                 \"nothing moves\"){}.",
                num(ours.model_error_spatial_mean[last], 3),
                truth.map_or(String::new(), |t| format!(
                    "; truth: {}",
                    num(t.model_error_spatial_mean[last], 3)
                ))
            );
            let _ = writeln!(
                s,
                "- **Cost**: the last iteration's cost is {} of iteration 0's{}; the placed \
                 object ends a median {} mm from its goal on held-out starts.",
                num(ours.relative_cost_mean[last], 3),
                truth.map_or(String::new(), |t| format!(
                    " (truth: {})",
                    num(t.relative_cost_mean[last], 3)
                )),
                num(ours.heldout_median_offset_mm_mean, 1)
            );
        }
    }
    let failed: Vec<&RunResult> = r.runs.iter().filter(|x| x.error.is_some()).collect();
    if !failed.is_empty() {
        let _ = writeln!(s, "\n## Runs that did not finish\n");
        for f in failed {
            let _ = writeln!(
                s,
                "- {} seed {}: {}",
                f.method.name(),
                f.seed,
                f.error.as_deref().unwrap_or("")
            );
        }
    }
    let _ = writeln!(
        s,
        "\nPer run: `runs/<method>-s<seed>/` (controller, per-iteration statistics with each \
         rollout's verdict, held-out evaluation, a rendered held-out rollout in `rollouts/`). \
         All figures: `results.json`, `results.csv`."
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run_result(method: Method, seed: u64, success: Vec<f64>, heldout: f64) -> RunResult {
        let n = success.len();
        RunResult {
            method,
            seed,
            detector_seed: None,
            cost: (0..n).map(|i| 10.0 / (i + 1) as f64).collect(),
            success,
            model_error_spatial: vec![None; n],
            model_error_phi: vec![None; n],
            tracked_fraction: vec![0.0; n],
            heldout_success: heldout,
            heldout_tracked_fraction: 0.1,
            heldout_median_offset_mm: Some(12.0),
            demo_spatial_error_mm: Some(4.0),
            seconds: 1.0,
            error: None,
        }
    }

    /// The experiment's arguments as the binary parses them.
    #[derive(clap::Parser)]
    struct ExperimentCli {
        #[command(flatten)]
        args: ExperimentArgs,
    }

    #[test]
    fn probabilities_and_minutes_are_checked() {
        let parse = |args: &[&str]| {
            let mut argv = vec!["experiment", "--task", "block-on-block", "--out", "x"];
            argv.extend(args);
            <ExperimentCli as clap::Parser>::try_parse_from(argv).map(|c| c.args)
        };
        let held = |p: &str| {
            let a = parse(&["--held-probability", p]).map_err(|e| e.to_string())?;
            let plan = plan(&a).map_err(|e| e.to_string())?;
            Ok::<f32, String>(plan.recipe.dream.held_probability)
        };
        assert_eq!(held("0.4"), Ok(0.4));
        assert_eq!(held("0"), Ok(0.0));
        for bad in ["1.5", "-0.1", "NaN", "often"] {
            assert!(held(bad).is_err(), "{bad}");
        }
        assert_eq!(recipe::parse_cap("12"), Ok(12.0));
        for bad in ["0", "-3", "inf", "NaN", "soon"] {
            assert!(recipe::parse_cap(bad).is_err(), "{bad}");
            assert!(parse(&["--detector-max-minutes", bad]).is_err(), "{bad}");
        }
    }

    #[test]
    fn summary_averages_seeds_and_skips_failed_runs() {
        let a = run_result(Method::Ours, 0, vec![0.0, 0.5], 1.0);
        let b = run_result(Method::Ours, 1, vec![0.0, 1.0], 0.5);
        let mut c = run_result(Method::Ours, 2, vec![], f64::NAN);
        c.error = Some("detector lost the bowl".into());
        let s = summarise(Method::Ours, &[&a, &b, &c], 2);
        assert_eq!((s.runs, s.failed_runs), (3, 1));
        assert_eq!(s.success_mean, vec![0.0, 0.75]);
        assert_eq!(s.success_std[1], 0.25);
        assert_eq!(s.relative_cost_mean, vec![1.0, 0.5]);
        assert_eq!(s.heldout_mean, 0.75);
        let results = Results {
            task: TaskKind::BlockOnBlock,
            inputs: &Inputs {
                demo: PathBuf::from("demo"),
                ..Inputs::default()
            },
            artefacts: &[StageRecord {
                name: "detector".into(),
                seconds: 300.0,
                figures: serde_json::json!({}),
                skipped: true,
            }],
            iterations: 2,
            samples: 15,
            eval_starts: 20,
            target: 0.95,
            methods: vec![s],
            runs: &[a, b, c],
        };
        let t = table(&results);
        assert!(
            t.contains(
                "| ours | 0 ± 0 % | 75 ± 25 % | **75 ± 25 %** | 0–100 % | – | 2 (1 failed) |"
            ),
            "{t}"
        );
        let rep = report(&results);
        assert!(rep.contains("short of 95 %"), "{rep}");
        assert!(rep.contains("detector lost the bowl"));
        assert!(
            rep.contains("| detector | 300.0 | built by an earlier call, kept |"),
            "{rep}"
        );
        let csv = results_csv(results.runs);
        assert!(csv.contains("ours,1,1,1,5,,0\n"), "{csv}");
        assert!(csv.contains("ours,0,heldout,1,,,0.1\n"), "{csv}");
    }

    #[test]
    fn a_summary_gives_each_detectors_mean_and_a_t_interval_over_every_run() {
        let runs: Vec<RunResult> = (0..6)
            .map(|k| RunResult {
                detector_seed: Some(k % 2),
                ..run_result(
                    Method::OursSpatial,
                    k / 2,
                    vec![0.5],
                    [0.8, 1.0][k as usize % 2],
                )
            })
            .collect();
        let refs: Vec<&RunResult> = runs.iter().collect();
        let s = summarise(Method::OursSpatial, &refs, 1);
        let per: Vec<(Option<u64>, f64)> = s.heldout_per_detector.clone();
        assert_eq!(
            per.iter().map(|p| p.0).collect::<Vec<_>>(),
            [Some(0), Some(1)]
        );
        assert!(
            (per[0].1 - 0.8).abs() < 1e-12 && (per[1].1 - 1.0).abs() < 1e-12,
            "{per:?}"
        );
        assert!((s.heldout_mean - 0.9).abs() < 1e-12);
        // Sample sd of three 0.8s and three 1.0s: 0.1095; t(5, 0.975) = 2.5706 (the table's
        // four digits, hence the tolerance).
        let half = 2.5706 * (0.06f64 / 5.0).sqrt() / 6f64.sqrt();
        assert!(
            (s.heldout_ci95[1] - 0.9 - half).abs() < 1e-5,
            "{:?}",
            s.heldout_ci95
        );
        assert!((0.9 - s.heldout_ci95[0] - half).abs() < 1e-5);
        assert!(
            run_dir(Path::new("o"), Method::OursSpatial, Some(2), 4)
                .ends_with("ours-spatial-d2-s4")
        );
        assert!(run_dir(Path::new("o"), Method::Blob, None, 4).ends_with("blob-s4"));
    }

    #[test]
    fn the_report_says_what_separates_ours_from_ours_spatial() {
        let mut a = run_result(Method::Ours, 0, vec![0.0, 0.5], 0.5);
        a.model_error_phi = vec![None, Some(1.5)];
        let mut b = run_result(Method::OursSpatial, 0, vec![0.0, 1.0], 1.0);
        b.model_error_phi = vec![None, Some(0.3)];
        let methods = vec![
            summarise(Method::Ours, &[&a], 2),
            summarise(Method::OursSpatial, &[&b], 2),
        ];
        let inputs = Inputs {
            demo: PathBuf::from("demo"),
            ..Inputs::default()
        };
        let runs = [a.clone(), b.clone()];
        let results = Results {
            task: TaskKind::BlockOnBlock,
            inputs: &inputs,
            artefacts: &[],
            iterations: 2,
            samples: 15,
            eval_starts: 20,
            target: 0.95,
            methods,
            runs: &runs,
        };
        let rep = report(&results);
        assert!(
            rep.contains("over all of φ (last iteration) is 1.500 with them and 0.300 without"),
            "{rep}"
        );
        assert!(table(&results).contains("| ours-spatial |"));
        // Without both methods the line is left out.
        let results = Results {
            methods: vec![summarise(Method::Ours, &[&a], 2)],
            ..results
        };
        assert!(!report(&results).contains("differ only"));
    }
}

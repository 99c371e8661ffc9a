//! The experiment as jobs: what each one builds, what it needs, and how it runs.
//!
//! Three phases, each job of a phase independent of the others of its phase:
//!
//! 0. `artefacts`: what every run shares, under `OUT/artefacts` (the demonstration, its copy
//!    with ground truth, the object bank for the blobs' colours, the frame-wide embedding);
//! 1. `detector-dK`, one per detector seed K: that detector and the object embedding on its
//!    tubes, under `OUT/artefacts/detector-seed-K` (needs `artefacts`: the embedding is trained
//!    on the demonstration);
//! 2. `run-METHOD[-dK]-sS`, one per method, detector seed and learning seed: learn, evaluate on
//!    the held-out starts, under `OUT/runs/METHOD[-dK]-sS` (needs `artefacts`, and
//!    `detector-dK` for a detector method).
//!
//! A shared artefact is built by exactly one job, the one that owns its folder, never by the
//! jobs that read it: a run job whose artefact job has not finished refuses to start (naming
//! it) instead of building the artefact itself, as several runs doing that at once on a shared
//! folder would race. Every job ends by writing its marker `OUT/jobs/ID.json` atomically, and a
//! job is complete once its marker exists, so a job killed half-way runs again (its stages
//! resume: [`dreamitate_pipeline::Stages`]). Every random choice is seeded by the job's seeds,
//! so a job's figures do not depend on which machine runs it, or when.

use crate::config::{ExperimentConfig, Method};
use crate::error::{ExperimentError, Result};
use crate::merge::{Merged, merge};
use dreamitate_core::stats::median;
use dreamitate_core::{Recording, io};
use dreamitate_embed::blob::BlobColour;
use dreamitate_embed::centroid::{CentroidConfig, OPEN_SIDE_MARGIN_M};
use dreamitate_embed::state::{BlockKind, StateConfig};
use dreamitate_imitate::agent::{RolloutRecord, Starts, evaluate_split};
use dreamitate_imitate::learn::{IterationRecord, LearnConfig, learn};
use dreamitate_imitate::run::{
    EVALUATION_FILE, PerceptionKind, Room, RunSpec, demonstration_perception_error, save_run,
    setup, write_rendered_rollouts,
};
use dreamitate_imitate::wide::{learn_wide, merged_records, save_wide};
use dreamitate_pipeline::{Progress, StageRecord, Stages, TaskPlan, artefacts, plan as recipe};
use dreamitate_sim::tasks::TaskOptions;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The seed of the held-out starts whose rollouts are rendered as pictures.
const EVAL_SEED: u64 = 1000;
/// Each run's record in its folder (the report page reads it too).
pub const RUN_FILE: &str = "experiment.json";
/// The folder of the jobs' completion markers.
pub const JOBS_DIR: &str = "jobs";
/// The folder of the runs.
pub const RUNS_DIR: &str = "runs";
/// The id of the shared-artefact job.
pub const ARTEFACTS_JOB: &str = "artefacts";

/// Cores a job keeps busy, the scheduler's request: the detector's training and the rollouts
/// are multi-threaded, recording and the embeddings' training less so.
const ARTEFACTS_CPUS: usize = 2;
const DETECTOR_CPUS: usize = 4;
const RUN_CPUS: usize = 2;

/// What a job does.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum JobKind {
    /// The artefacts every run shares.
    Artefacts,
    /// One detector seed's detector and object embedding.
    Detector { seed: u64 },
    /// One learning run.
    Run {
        method: Method,
        detector_seed: Option<u64>,
        seed: u64,
    },
}

/// One job of the list: its id (unique in the experiment), its phase (0, 1, 2: a job needs
/// only jobs of earlier phases), what it does, which jobs must have finished before it starts,
/// the cores it asks for, and the folder it writes.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Job {
    pub id: String,
    pub phase: u8,
    #[serde(flatten)]
    pub kind: JobKind,
    pub needs: Vec<String>,
    pub cpus: usize,
    pub out: PathBuf,
}

fn detector_job_id(seed: u64) -> String {
    format!("detector-d{seed}")
}

/// The folder of one run: `METHOD-dD-sS` for a run with detector seed D, `METHOD-sS` else.
pub fn run_name(method: Method, detector_seed: Option<u64>, seed: u64) -> String {
    let d = detector_seed.map_or(String::new(), |d| format!("-d{d}"));
    format!("{}{d}-s{seed}", method.name())
}

fn run_dir(out: &Path, method: Method, detector_seed: Option<u64>, seed: u64) -> PathBuf {
    out.join(RUNS_DIR)
        .join(run_name(method, detector_seed, seed))
}

fn detector_root(cfg: &ExperimentConfig, seed: u64) -> PathBuf {
    cfg.out
        .join("artefacts")
        .join(format!("detector-seed-{seed}"))
}

/// Every job of the experiment, phase by phase, in the order a one-machine run takes them:
/// the same list on every machine for the same settings.
pub fn jobs(cfg: &ExperimentConfig) -> Result<Vec<Job>> {
    cfg.validate()?;
    let mut list = vec![Job {
        id: ARTEFACTS_JOB.into(),
        phase: 0,
        kind: JobKind::Artefacts,
        needs: Vec::new(),
        cpus: ARTEFACTS_CPUS,
        out: cfg.out.join("artefacts"),
    }];
    for d in cfg.detector_instances().into_iter().flatten() {
        list.push(Job {
            id: detector_job_id(d),
            phase: 1,
            kind: JobKind::Detector { seed: d },
            needs: vec![ARTEFACTS_JOB.into()],
            cpus: DETECTOR_CPUS,
            out: detector_root(cfg, d),
        });
    }
    for method in cfg.methods() {
        let dets = if method.uses_detector() {
            cfg.detector_instances()
        } else {
            vec![None]
        };
        for det in dets {
            for seed in 0..cfg.seeds {
                let mut needs = vec![ARTEFACTS_JOB.to_string()];
                needs.extend(det.map(detector_job_id));
                list.push(Job {
                    id: format!("run-{}", run_name(method, det, seed)),
                    phase: 2,
                    kind: JobKind::Run {
                        method,
                        detector_seed: det,
                        seed,
                    },
                    needs,
                    cpus: RUN_CPUS,
                    out: run_dir(&cfg.out, method, det, seed),
                });
            }
        }
    }
    Ok(list)
}

/// A job's completion marker.
fn marker(cfg: &ExperimentConfig, id: &str) -> PathBuf {
    cfg.out.join(JOBS_DIR).join(format!("{id}.json"))
}

/// What a job's marker holds.
#[derive(Debug, Serialize, Deserialize)]
struct Done {
    id: String,
    seconds: f64,
    /// The methods the job built for: an artefact job of an earlier call with fewer methods
    /// (no frame-wide embedding for a tcn added since) does not count as finished for them.
    #[serde(default)]
    methods: Vec<Method>,
}

/// Whether job `id` has finished (its marker exists; see [`run_job`] for what a later
/// experiment with more methods asks of it).
pub fn is_done(cfg: &ExperimentConfig, id: &str) -> bool {
    marker(cfg, id).is_file()
}

/// Whether job `id` has finished, building for every one of `methods`.
fn finished_for(cfg: &ExperimentConfig, id: &str, methods: &[Method]) -> bool {
    io::read_json::<Done>(&marker(cfg, id))
        .is_ok_and(|d| methods.iter().all(|m| d.methods.contains(m)))
}

/// Fails unless every job `job` needs has finished, for the methods `job` builds for: a job
/// never builds what another job owns (several doing so at once on a shared folder would race).
fn require_done(cfg: &ExperimentConfig, job: &Job) -> Result<()> {
    let mine = job_methods(cfg, job);
    let missing: Vec<&str> = job
        .needs
        .iter()
        .filter(|n| !finished_for(cfg, n, &mine))
        .map(String::as_str)
        .collect();
    if missing.is_empty() {
        Ok(())
    } else {
        Err(ExperimentError::Invalid(format!(
            "job {} needs job(s) {} to finish first, for its method(s) {} (see their markers \
             under {})",
            job.id,
            missing.join(", "),
            mine.iter().map(|m| m.name()).collect::<Vec<_>>().join(", "),
            cfg.out.join(JOBS_DIR).display()
        )))
    }
}

/// The methods a job builds for: a run's own, every method of the experiment for an
/// artefact job (a detector job builds for the detector methods alone).
fn job_methods(cfg: &ExperimentConfig, job: &Job) -> Vec<Method> {
    match &job.kind {
        JobKind::Run { method, .. } => vec![*method],
        JobKind::Artefacts => cfg.methods(),
        JobKind::Detector { .. } => cfg
            .methods()
            .into_iter()
            .filter(|m| m.uses_detector())
            .collect(),
    }
}

/// One learning run's figures (`runs/<name>/experiment.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunResult {
    pub method: Method,
    pub seed: u64,
    /// The detector instance the run perceived through (methods that use one).
    #[serde(default)]
    pub detector_seed: Option<u64>,
    /// Per iteration: the training rollouts' success rate and mean cost, the dynamics fit's
    /// one-step error on φ's spatial entries, and the fraction of object-frames bridged by
    /// the tracker (perception misses).
    #[serde(deserialize_with = "nan_for_null::vec")]
    pub success: Vec<f64>,
    #[serde(deserialize_with = "nan_for_null::vec")]
    pub cost: Vec<f64>,
    pub model_error_spatial: Vec<Option<f64>>,
    /// The same over all of φ's entries (appearance included).
    #[serde(default)]
    pub model_error_phi: Vec<Option<f64>>,
    #[serde(deserialize_with = "nan_for_null::vec")]
    pub tracked_fraction: Vec<f64>,
    /// The final controller's success on the held-out starts.
    #[serde(deserialize_with = "nan_for_null::one")]
    pub heldout_success: f64,
    #[serde(deserialize_with = "nan_for_null::one")]
    pub heldout_tracked_fraction: f64,
    /// Median xy distance (mm) of the placed object from its goal over the held-out starts,
    /// where the success test reports it.
    pub heldout_median_offset_mm: Option<f64>,
    /// Median over the demonstration's steps of the distance (mm) between φ's spatial part
    /// as this method perceives it and as the episode's segmentation gives it (none for the
    /// frame-wide state, which has no spatial part).
    #[serde(default)]
    pub demo_spatial_error_mm: Option<f64>,
    #[serde(deserialize_with = "nan_for_null::one")]
    pub seconds: f64,
    /// Why the run stopped, when it did not finish.
    pub error: Option<String>,
}

/// JSON has no NaN: serde_json writes a NaN (no finite value: a run that did not finish, a
/// cost that diverged) as `null`, and these read it back as NaN, so a record reads as written.
mod nan_for_null {
    use serde::{Deserialize, Deserializer};

    pub fn one<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }

    pub fn vec<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        Ok(Vec::<Option<f64>>::deserialize(d)?
            .into_iter()
            .map(|x| x.unwrap_or(f64::NAN))
            .collect())
    }
}

impl RunResult {
    /// A run that did not finish, for `why`.
    pub fn failed(method: Method, detector_seed: Option<u64>, seed: u64, why: String) -> Self {
        Self {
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
            error: Some(why),
        }
    }
}

/// The paths every run reads: given or built.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Inputs {
    /// The demonstration every method learns from (camera-only when built here).
    pub demo: PathBuf,
    /// The same demonstration with its ground truth, for the truth method and the perception
    /// diagnostic alone.
    pub demo_truth: PathBuf,
    /// Where the simulator set the demonstration's objects (the trials' scene), when built
    /// here.
    pub start_xy: Option<Vec<[f64; 2]>>,
    /// The trials' scene options (distractors, occluders, black-out), when built here; a
    /// given demonstration's own otherwise.
    pub options: Option<TaskOptions>,
    /// The room the runs' rollouts are seen in, when built here and textured (a camera-only
    /// demonstration keeps no record of it); a given demonstration's own otherwise.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scene: Option<Room>,
    /// The blob baseline's colours, from the object bank, when built here; a given
    /// demonstration's record of its objects otherwise.
    pub blob_colours: Option<Vec<BlobColour>>,
    /// Per detector seed, its detector and the object embedding on its tubes.
    pub detectors: Vec<DetectorInputs>,
    pub frame_embedding: Option<PathBuf>,
}

/// One detector instance and what was built on it.
#[derive(Debug, Clone, Serialize)]
pub struct DetectorInputs {
    /// `None` for a given detector.
    pub seed: Option<u64>,
    pub detector: PathBuf,
    pub embedding: Option<PathBuf>,
}

/// The shared artefacts, built by the `artefacts` job and opened (every stage found complete)
/// by the others; `stages` is rooted at `OUT/artefacts`.
fn shared(cfg: &ExperimentConfig, stages: &mut Stages) -> Result<Inputs> {
    let methods = cfg.methods();
    let mut inputs = match &cfg.demo {
        Some(d) => Inputs {
            demo: Recording::open(d)?.dir().to_owned(),
            demo_truth: d.clone(),
            ..Inputs::default()
        },
        None => {
            let demo = artefacts::demo(stages, &cfg.plan)?;
            let truth = stages.root().join("demo-truth");
            if !truth.join("episode.json").exists() {
                record_truth_copy(&cfg.plan, &truth)?;
            }
            let colours = if methods.contains(&Method::Blob) {
                let bank =
                    dreamitate_dream::ObjectBank::load(&artefacts::bank(stages, &cfg.plan)?)?;
                Some(artefacts::blob_colours(&bank)?)
            } else {
                None
            };
            Inputs {
                demo: demo.dir().to_owned(),
                demo_truth: truth,
                start_xy: artefacts::demo_start_xy(stages)?,
                options: Some(cfg.plan.scene(cfg.plan.recipe.demonstrator).options),
                scene: cfg.plan.room(),
                blob_colours: colours,
                ..Inputs::default()
            }
        }
    };
    inputs.frame_embedding = match (&cfg.frame_embedding, methods.contains(&Method::Tcn)) {
        (Some(e), _) => Some(e.clone()),
        (None, true) => {
            let demo = Recording::open(&inputs.demo)?;
            Some(artefacts::frame_embedding(stages, &cfg.plan, &demo)?)
        }
        (None, false) => None,
    };
    Ok(inputs)
}

/// Detector seed `seed`'s detector and object embedding, in a folder of its own, trained on
/// the experiment's demonstration `demo` (the background and object frames in it are the
/// shared ones again: recording is deterministic); its stage records go into `stages` under
/// `detector-seed-K/`.
fn detector_instance(
    cfg: &ExperimentConfig,
    seed: Option<u64>,
    demo: &Path,
    stages: &mut Stages,
) -> Result<DetectorInputs> {
    let Some(k) = seed else {
        let detector = cfg.detector.clone().ok_or_else(|| {
            ExperimentError::Invalid("a detector instance without a seed needs --detector".into())
        })?;
        return Ok(DetectorInputs {
            seed: None,
            detector,
            embedding: cfg.embedding.clone(),
        });
    };
    let ours = cfg.methods.contains(&Method::Ours);
    let mut own = Stages::with_progress(detector_root(cfg, k), stages.progress());
    let plan = TaskPlan {
        detector_seed: k,
        ..cfg.plan.clone()
    };
    // The experiment's demonstration (a given --demo, or the one recorded into the artefacts),
    // not one the detector's folder would record for itself.
    let demo = Recording::open(demo)?;
    let detector = artefacts::refined_detector(&mut own, &plan, &demo)?;
    let embedding = match (&cfg.embedding, ours) {
        (Some(e), _) => Some(e.clone()),
        (None, true) => Some(artefacts::embedding(&mut own, &plan, &demo, &detector)?),
        (None, false) => None,
    };
    stages.absorb(own, &format!("detector-seed-{k}/"));
    Ok(DetectorInputs {
        seed: Some(k),
        detector,
        embedding,
    })
}

/// Every input of the experiment and the records of the stages that built them, read from the
/// finished artefact jobs' folders (the merge's view); fails naming an artefact job that has
/// not finished.
pub(crate) fn finished_inputs(
    cfg: &ExperimentConfig,
    list: &[Job],
) -> Result<(Inputs, Vec<StageRecord>)> {
    let unfinished: Vec<&str> = list
        .iter()
        .filter(|j| j.phase < 2 && !finished_for(cfg, &j.id, &job_methods(cfg, j)))
        .map(|j| j.id.as_str())
        .collect();
    if !unfinished.is_empty() {
        return Err(ExperimentError::Invalid(format!(
            "the artefact job(s) {} have not finished: run them before the merge",
            unfinished.join(", ")
        )));
    }
    let mut stages = Stages::new(cfg.out.join("artefacts"));
    let mut inputs = shared(cfg, &mut stages)?;
    for d in cfg.detector_instances() {
        let det = detector_instance(cfg, d, &inputs.demo, &mut stages)?;
        inputs.detectors.push(det);
    }
    Ok((inputs, stages.records().to_vec()))
}

/// The demonstration recorded again from its seed with ground truth (the same pixels:
/// recording is deterministic), for the truth method and the perception diagnostic; no stage
/// of the pipeline reads it.
fn record_truth_copy(plan: &TaskPlan, out: &Path) -> Result<()> {
    use dreamitate_sim::record::{self, RecordConfig};
    record::record_demo(
        plan.task(),
        &plan.scene(plan.recipe.demonstrator),
        plan.seed,
        &plan.in_room(RecordConfig {
            views: recipe::DEMO_VIEWS,
            fps: Some(recipe::DEMO_FPS),
            overwrite: true,
            sensor: plan.sensor.model,
            jpeg_quality: plan.sensor.jpeg_quality,
            ..RecordConfig::default()
        }),
        out,
        &|_, _| {},
    )?;
    Ok(())
}

/// What a job left.
#[derive(Debug)]
pub enum JobOutcome {
    /// An artefact job finished (or had finished before).
    Built,
    /// A run job's figures, which say whether the run finished.
    Run(Box<RunResult>),
}

/// Runs the job `id` of the experiment (see [`jobs`]), reporting to `progress`, and writes its
/// marker. Fails without writing anything when a job it needs has not finished. A run whose
/// learning fails is a result, not a failed job: its record keeps the error and the merge
/// lists it; the job itself fails only where it cannot read or write its folders.
pub fn run_job(cfg: &ExperimentConfig, id: &str, progress: &dyn Progress) -> Result<JobOutcome> {
    let list = jobs(cfg)?;
    let job = list.iter().find(|j| j.id == id).ok_or_else(|| {
        let ids: Vec<&str> = list.iter().map(|j| j.id.as_str()).collect();
        ExperimentError::Invalid(format!(
            "the experiment has no job '{id}'; its jobs are {}",
            ids.join(", ")
        ))
    })?;
    require_done(cfg, job)?;
    let t0 = Instant::now();
    let mut stages = Stages::with_progress(cfg.out.join("artefacts"), progress);
    let outcome = match &job.kind {
        JobKind::Artefacts => {
            shared(cfg, &mut stages)?;
            JobOutcome::Built
        }
        JobKind::Detector { seed } => {
            let inputs = shared(cfg, &mut stages)?;
            detector_instance(cfg, Some(*seed), &inputs.demo, &mut stages)?;
            JobOutcome::Built
        }
        JobKind::Run {
            method,
            detector_seed,
            seed,
        } => {
            let inputs = shared(cfg, &mut stages)?;
            let det = match (method.uses_detector(), detector_seed) {
                (false, _) => None,
                (true, d) => Some(detector_instance(cfg, *d, &inputs.demo, &mut stages)?),
            };
            let dir = run_dir(&cfg.out, *method, *detector_seed, *seed);
            let file = dir.join(RUN_FILE);
            let result = match io::read_json::<RunResult>(&file) {
                Ok(done) if done.error.is_none() && done.success.len() == cfg.iterations => {
                    tracing::info!("{}: done earlier, kept", job.id);
                    done
                }
                _ => {
                    let r = one_run(cfg, &inputs, *method, det.as_ref(), *seed, &dir, progress)
                        .unwrap_or_else(|e| {
                            tracing::warn!("{} failed: {e}", job.id);
                            RunResult::failed(*method, *detector_seed, *seed, e.to_string())
                        });
                    io::write_json(&file, &r)?;
                    r
                }
            };
            tracing::info!(
                "{}: success per iteration {:?}, held-out {:.2} ({:.0} s)",
                job.id,
                result.success,
                result.heldout_success,
                result.seconds
            );
            JobOutcome::Run(Box::new(result))
        }
    };
    io::write_json(
        &marker(cfg, id),
        &Done {
            id: id.to_string(),
            seconds: t0.elapsed().as_secs_f64(),
            methods: job_methods(cfg, job),
        },
    )?;
    Ok(outcome)
}

/// The one-machine experiment: every job in the list's order, then the merge. The artefact
/// jobs always run (each finds its complete stages and keeps them, so a rerun that adds a
/// method or a detector seed builds what it adds); a learning run already recorded is kept
/// unless its record says it failed, when it runs again.
pub fn run_all(cfg: &ExperimentConfig, progress: &dyn Progress) -> Result<Merged> {
    for job in jobs(cfg)? {
        let kept = matches!(job.kind, JobKind::Run { .. })
            && is_done(cfg, &job.id)
            && io::read_json::<RunResult>(&job.out.join(RUN_FILE))
                .is_ok_and(|r| r.error.is_none() && r.success.len() == cfg.iterations);
        if !kept {
            run_job(cfg, &job.id, progress)?;
        }
    }
    merge(cfg)
}

fn spec_of(
    cfg: &ExperimentConfig,
    inputs: &Inputs,
    method: Method,
    det: Option<&DetectorInputs>,
    seed: u64,
) -> Result<RunSpec> {
    let need = |p: Option<&PathBuf>, what: &str| {
        p.cloned().ok_or_else(|| {
            ExperimentError::Invalid(format!("method {} needs {what}", method.name()))
        })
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
    let r = &cfg.runs;
    let mut learn = LearnConfig {
        iterations: cfg.iterations,
        samples: cfg.samples,
        seed,
        final_weight: r.final_weight,
        ..r.learn.clone()
    };
    learn
        .reward
        .block_weights
        .insert(BlockKind::Appearance, r.appearance_weight);
    // The frame-wide baseline's embedding (its leading components, as ours' appearance):
    // its own weight, since its φ has no spatial entries to weigh it against.
    if method == Method::Tcn {
        learn
            .reward
            .block_weights
            .insert(BlockKind::Frame, r.frame_weight);
    }
    Ok(RunSpec {
        task: cfg.task,
        demo: if method == Method::Truth {
            inputs.demo_truth.clone()
        } else {
            inputs.demo.clone()
        },
        view: 0,
        fused_views: r.fused_views.clone(),
        perception,
        detector,
        state: StateConfig {
            appearance: method == Method::Ours,
            min_score: r.min_score,
            tracking: r.tracking.of(perception),
            centroid: textured_centroid(inputs.scene.is_some(), perception),
            ..StateConfig::default()
        },
        embedding,
        start_radius: r.start_radius,
        starts: Starts::Random,
        learn,
        options: inputs.options.clone(),
        scene: inputs.scene,
        appearance_components: (r.appearance_components > 0).then_some(r.appearance_components),
        start_xy: inputs.start_xy.clone(),
        blob_colours: inputs.blob_colours.clone(),
    })
}

/// The centroid settings of a run: a detector in a textured room has its amodal boxes brought
/// in to the mask where nothing hides the object
/// ([`CentroidConfig::open_side_margin_m`]: its boxes of an unoccluded cube on a photographed
/// table are a few pixels too large, and the placed cube's centroid 8 mm too deep); the flat
/// room and the other perceptions keep the default, so their runs are as before.
pub fn textured_centroid(textured: bool, perception: PerceptionKind) -> CentroidConfig {
    CentroidConfig {
        open_side_margin_m: (textured && perception == PerceptionKind::Detector)
            .then_some(OPEN_SIDE_MARGIN_M),
        ..CentroidConfig::default()
    }
}

fn tracked_fraction(records: &[RolloutRecord], steps: usize, objects: usize) -> f64 {
    let frames = (records.len() * steps * objects).max(1) as f64;
    records.iter().map(|r| r.tracked_frames).sum::<usize>() as f64 / frames
}

/// The placement's offset from its target in millimetres, where the success test measured it.
fn offset_mm(r: &RolloutRecord) -> Option<f64> {
    Some(r.verdict.as_ref()?.placement_offset_m? * 1e3)
}

fn one_run(
    cfg: &ExperimentConfig,
    inputs: &Inputs,
    method: Method,
    det: Option<&DetectorInputs>,
    seed: u64,
    dir: &Path,
    progress: &dyn Progress,
) -> Result<RunResult> {
    let detector_seed = det.and_then(|d| d.seed);
    let t0 = Instant::now();
    let spec = spec_of(cfg, inputs, method, det, seed)?;
    let mut s = setup(&spec)?;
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
    let what = run_name(method, detector_seed, seed);
    let (controller, records) = match &cfg.runs.local {
        None => {
            let (cost, init) = s.problem(&spec.learn, seed)?;
            learn(
                &s.agent,
                cost,
                init,
                &spec.learn,
                &mut |r: &IterationRecord| {
                    progress.update(
                        &what,
                        r.iteration as u64 + 1,
                        Some(cfg.iterations as u64),
                        Some(r.mean_cost),
                    );
                },
            )?
        }
        Some(local) => {
            let total = (cfg.iterations * local.controllers) as u64;
            let w = learn_wide(&spec, local, &mut |i, r: &IterationRecord| {
                progress.update(
                    &what,
                    (i * cfg.iterations + r.iteration) as u64 + 1,
                    Some(total),
                    Some(r.mean_cost),
                );
            })?;
            save_wide(dir, &s.agent, &w, Some((cfg.eval_starts, cfg.split)))?;
            (w.global, merged_records(&w.locals))
        }
    };
    progress.finish(&what);
    save_run(dir, &spec, &controller, &records)?;
    let heldout = evaluate_split(&s.agent, &controller, cfg.eval_starts, cfg.split)?;
    io::write_json(&dir.join(EVALUATION_FILE), &heldout)?;
    write_rendered_rollouts(dir, &s.agent, &controller, 1, EVAL_SEED)?;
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
        heldout_success: passed as f64 / cfg.eval_starts.max(1) as f64,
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A one-seed, one-iteration Block-on-Block experiment of `methods` with hold-last
    /// tracking and the given frame weight, for the tests that read its run specs.
    fn tiny_config(
        methods: Vec<Method>,
        plan: TaskPlan,
        frame_weight: f64,
        out: PathBuf,
    ) -> ExperimentConfig {
        let tracking = dreamitate_embed::track::Tracking::HoldLast;
        ExperimentConfig {
            task: dreamitate_sim::tasks::TaskKind::BlockOnBlock,
            methods,
            seeds: 1,
            detector_seeds: 0,
            iterations: 1,
            samples: 3,
            eval_starts: 1,
            split: dreamitate_imitate::agent::Split::Validation,
            demo: None,
            detector: None,
            embedding: None,
            frame_embedding: None,
            plan,
            runs: crate::config::RunSettings {
                appearance_weight: 0.01,
                appearance_components: 2,
                frame_weight,
                min_score: 0.5,
                final_weight: LearnConfig::default().final_weight,
                learn: LearnConfig::default(),
                tracking: crate::config::TrackingByPerception {
                    detector: tracking,
                    segmentation: tracking,
                    blob: tracking,
                },
                fused_views: Vec::new(),
                start_radius: 0.10,
                local: None,
            },
            out,
        }
    }
    use dreamitate_imitate::agent::HELD_OUT_BIT;
    use dreamitate_imitate::robot::Robot;

    #[test]
    fn a_failed_runs_record_reads_back_with_its_nans() {
        let r = RunResult::failed(Method::Blob, None, 3, "lost".into());
        let text = serde_json::to_string(&r).unwrap();
        assert!(text.contains("\"heldout_success\":null"), "{text}");
        let back: RunResult = serde_json::from_str(&text).unwrap();
        assert!(back.heldout_success.is_nan() && back.heldout_tracked_fraction.is_nan());
        assert_eq!((back.seed, back.error.as_deref()), (3, Some("lost")));
        let mut ok = RunResult::failed(Method::Blob, None, 0, String::new());
        ok.success = vec![0.5, f64::NAN];
        let back: RunResult = serde_json::from_str(&serde_json::to_string(&ok).unwrap()).unwrap();
        assert_eq!(back.success[0], 0.5);
        assert!(back.success[1].is_nan());
    }

    /// The frame-wide TCN's embedding gets its own weight and the reduction ours' appearance
    /// gets; the other methods' rewards have no frame weight, as before it existed.
    #[test]
    fn the_frame_wide_baseline_is_weighted_and_reduced_as_ours_appearance() {
        use dreamitate_sim::tasks::TaskKind;
        let cfg = tiny_config(
            vec![Method::Tcn, Method::Blob],
            TaskPlan::for_task(TaskKind::BlockOnBlock, 0).unwrap(),
            0.3,
            PathBuf::from("exp"),
        );
        let inputs = Inputs {
            frame_embedding: Some(PathBuf::from("frame-embedding")),
            ..Inputs::default()
        };
        let tcn = spec_of(&cfg, &inputs, Method::Tcn, None, 0).unwrap();
        assert_eq!(tcn.learn.reward.weight(BlockKind::Frame), 0.3);
        assert_eq!(tcn.appearance_components, Some(2));
        let blob = spec_of(&cfg, &inputs, Method::Blob, None, 0).unwrap();
        assert_eq!(
            blob.learn.reward.block_weights.keys().collect::<Vec<_>>(),
            [&BlockKind::Appearance]
        );
    }

    #[test]
    fn run_folders_name_the_detector_seed_when_there_is_one() {
        assert_eq!(
            run_name(Method::OursSpatial, Some(2), 4),
            "ours-spatial-d2-s4"
        );
        assert_eq!(run_name(Method::Blob, None, 4), "blob-s4");
    }

    /// Of the pixels where both frames show the table (`truth`'s instance image and the
    /// rollout's segmentation), the fraction with the same colour in `frame` and the rollout.
    fn same_table_colour(
        robot: &mut dyn Robot,
        frame: &dreamitate_core::Frame,
        truth: &dreamitate_core::InstanceImage,
    ) -> f64 {
        use dreamitate_sim::world::TABLE_ID;
        robot.reset(HELD_OUT_BIT | 11).unwrap();
        let view = robot.observe().unwrap().views.remove(0);
        let seg = view.segmentation.expect("the simulator segments its views");
        let (mut both, mut same) = (0usize, 0usize);
        for y in 0..frame.height() {
            for x in 0..frame.width() {
                if seg.image.get(x, y) == TABLE_ID && truth.get(x, y) == TABLE_ID {
                    both += 1;
                    same += usize::from(
                        view.frame.rgb().get_pixel(x, y) == frame.rgb().get_pixel(x, y),
                    );
                }
            }
        }
        assert!(both > 1000, "{both} table pixels in both frames");
        same as f64 / both as f64
    }

    /// A textured experiment records its demonstration and background camera-only (no record
    /// of the room in them) and still hands the room to its runs: a run's rollouts show the
    /// demonstration's table photograph under its light; the flat plan's runs name no room,
    /// as before.
    #[test]
    fn a_textured_experiments_runs_roll_out_in_the_demonstrations_room() {
        use dreamitate_imitate::run::{Room, scene_of, setup_with_robots};
        use dreamitate_sim::surfaces::SceneStyle;
        use dreamitate_sim::tasks::TaskKind;
        let tmp = tempfile::tempdir().unwrap();
        let mut plan = TaskPlan::for_task(TaskKind::BlockOnBlock, 0).unwrap();
        plan.scene = SceneStyle::Textured;
        let cfg = tiny_config(vec![Method::Blob], plan, 1.0, tmp.path().to_owned());
        let mut stages = Stages::new(tmp.path().join("artefacts"));
        let inputs = shared(&cfg, &mut stages).unwrap();
        let spec = spec_of(&cfg, &inputs, Method::Blob, None, 0).unwrap();
        let room = Room {
            style: SceneStyle::Textured,
            seed: 0,
        };
        assert_eq!(spec.scene, Some(room));
        let demo = dreamitate_core::Episode::open(&inputs.demo).unwrap();
        assert_eq!(scene_of(&demo).0, SceneStyle::Flat, "camera-only");
        // The truth method's copy is the demonstration's pixels, and knows its room.
        let truth = dreamitate_core::Episode::open(&inputs.demo_truth).unwrap();
        assert_eq!(scene_of(&truth), (room.style, room.seed));
        let first = demo.frame(0, 0).unwrap();
        assert_eq!(first, truth.frame(0, 0).unwrap());
        let mask = truth.instance(0, 0).unwrap().unwrap();
        // The bank's background episode (its empty table) was recorded in the same room.
        let bg_dir = stages.dir(artefacts::stage::BACKGROUND).join("episode");
        let empty = dreamitate_core::Episode::open(&bg_dir)
            .unwrap()
            .frame(0, 0)
            .unwrap();
        let (mut table, mut same) = (0usize, 0usize);
        for y in 0..first.height() {
            for x in 0..first.width() {
                if mask.get(x, y) == dreamitate_sim::world::TABLE_ID {
                    table += 1;
                    same += usize::from(empty.rgb().get_pixel(x, y) == first.rgb().get_pixel(x, y));
                }
            }
        }
        assert!(same as f64 > 0.95 * table as f64, "{same} of {table}");
        let robot_of = |spec: &RunSpec| {
            let mut made = None;
            setup_with_robots(spec, |sim| {
                made = Some(sim().unwrap());
                sim
            })
            .unwrap();
            made.expect("the setup asks for its robots")
        };
        let in_the_room = same_table_colour(&mut *robot_of(&spec), &first, &mask);
        assert!(in_the_room > 0.99, "{in_the_room}");
        // The flat plan's spec names no room (its run.json is an earlier build's) and reads
        // the camera-only demonstration's: flat, not this table.
        let flat_cfg = ExperimentConfig {
            plan: TaskPlan::for_task(TaskKind::BlockOnBlock, 0).unwrap(),
            ..cfg.clone()
        };
        let flat = spec_of(
            &flat_cfg,
            &Inputs {
                scene: flat_cfg.plan.room(),
                ..inputs
            },
            Method::Blob,
            None,
            0,
        )
        .unwrap();
        assert_eq!(flat.scene, None);
        let flat_table = same_table_colour(&mut *robot_of(&flat), &first, &mask);
        assert!(flat_table < 0.2, "{flat_table}");
    }

    /// Only a detector's runs in a textured room bring their boxes in to the mask; a flat room
    /// and the segmentation and blob perceptions keep the default centroid settings, so their
    /// run.json and rollouts are an earlier build's.
    #[test]
    fn only_a_detector_in_a_textured_room_tightens_its_boxes() {
        use dreamitate_embed::centroid::CentroidConfig;
        for p in [
            PerceptionKind::Detector,
            PerceptionKind::Gt,
            PerceptionKind::Blob,
        ] {
            assert_eq!(
                textured_centroid(false, p),
                CentroidConfig::default(),
                "{p:?}"
            );
        }
        assert_eq!(
            textured_centroid(true, PerceptionKind::Gt),
            CentroidConfig::default()
        );
        let on = textured_centroid(true, PerceptionKind::Detector);
        assert_eq!(on.open_side_margin_m, Some(OPEN_SIDE_MARGIN_M));
        assert!(on.validate().is_ok());
        assert_eq!(
            CentroidConfig {
                open_side_margin_m: None,
                ..on
            },
            CentroidConfig::default()
        );
    }
}

//! The artefacts one task's imitation is learned from, built from nothing: the demonstration,
//! the background episode, the object bank (background subtraction), training-only clutter
//! (distractor crops and painted-out scenes), the detector (trained on dreamed images), and the
//! object and frame-wide time-contrastive embeddings.
//!
//! `quickstart` and `experiment` both build through here, so every stage exists once. Each
//! stage writes into its own folder under a root; it is complete once that folder holds
//! `stage.json` (its time and figures), written last and atomically after every other output,
//! so a later call skips exactly the complete stages and reruns an interrupted one (each
//! library writer being atomic itself). The detector and dreaming settings are the libraries'
//! defaults (`TrainConfig::default()`, `DreamConfig::default()`, `ModelConfig::new`): whatever
//! the detector crate settles on is what both commands get, except held objects in dreaming,
//! which need the task's carried object (`HELD_PROBABILITY`).

use crate::progress::{self, TrainingBar};
use anyhow::{Context, bail};
use dreamitate_core::{Episode, io};
use dreamitate_detect::{
    Budget, Detector, DreamSource, ModelConfig, Progress, SampleSource, Start, TrainConfig,
    TrainReport,
};
use dreamitate_dream::{
    DreamConfig, Dreamer, LabelSpec, ObjectBank, SegmentConfig, add_extracted,
    add_instance_distractors, extract_from_episode, iou_against_ground_truth, load_backgrounds,
    paint_out,
};
use dreamitate_embed::model::EmbeddingKind;
use dreamitate_embed::perception::{GroundTruth, Perception};
use dreamitate_embed::pipeline::collect_tubes;
use dreamitate_embed::tube::CropConfig;
use dreamitate_sim::env::EnvConfig;
use dreamitate_sim::record::{self, RecordConfig};
use dreamitate_sim::tasks::{BlackOut, Task, TaskKind, TaskOptions};
use dreamitate_sim::world::EffectorKind;
use serde::{Deserialize, Serialize};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Instant;

const MARKER: &str = "stage.json";

/// What a finished stage leaves in its `stage.json`: the marker of completion and the figures
/// a report shows.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StageRecord {
    pub name: String,
    pub seconds: f64,
    pub figures: serde_json::Value,
    /// Found complete from an earlier call rather than run by this one.
    #[serde(skip)]
    pub skipped: bool,
}

/// Runs stages into folders under one root, skipping the complete ones, and keeps their
/// records in the order they were asked for.
pub struct Stages {
    root: PathBuf,
    records: Vec<StageRecord>,
}

impl Stages {
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self {
            root: root.into(),
            records: Vec::new(),
        }
    }

    /// The folder of stage `name`.
    pub fn dir(&self, name: &str) -> PathBuf {
        self.root.join(name)
    }

    /// Every stage run or skipped so far, in order.
    pub fn records(&self) -> &[StageRecord] {
        &self.records
    }

    /// The record of stage `name`, once it ran or was found complete.
    pub fn get(&self, name: &str) -> Option<&StageRecord> {
        self.records.iter().find(|r| r.name == name)
    }

    /// Runs `work` into the folder of stage `name` unless that stage is complete; `work`
    /// returns the stage's figures. A stage asked for twice runs once.
    pub fn run(
        &mut self,
        name: &str,
        title: &str,
        work: impl FnOnce(&Path) -> anyhow::Result<serde_json::Value>,
    ) -> anyhow::Result<()> {
        if self.get(name).is_some() {
            return Ok(());
        }
        let dir = self.dir(name);
        let marker = dir.join(MARKER);
        if marker.exists() {
            let mut rec: StageRecord = io::read_json(&marker).with_context(|| {
                format!(
                    "stage {name}: its completion marker {} is unreadable; delete it to run \
                     the stage again",
                    marker.display()
                )
            })?;
            rec.skipped = true;
            tracing::info!("[{name}] {title}: complete, kept ({:.1} s)", rec.seconds);
            self.records.push(rec);
            return Ok(());
        }
        tracing::info!("[{name}] {title} …");
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        let start = Instant::now();
        let figures = work(&dir).with_context(|| format!("stage {name} ({title}) failed"))?;
        let rec = StageRecord {
            name: name.to_string(),
            seconds: start.elapsed().as_secs_f64(),
            figures,
            skipped: false,
        };
        io::write_json(&marker, &rec)?;
        tracing::info!("[{name}] {title}: done in {:.1} s", rec.seconds);
        self.records.push(rec);
        Ok(())
    }
}

/// The rows of a markdown table of stage times (`| stage | seconds | note |`, header
/// included) and their sum; `kept_note` marks the stages found complete from an earlier call.
pub fn time_table(records: &[StageRecord], kept_note: &str) -> (String, f64) {
    use std::fmt::Write;
    let mut t = String::from("| stage | seconds | |\n|---|---:|---|\n");
    let mut sum = 0.0;
    for s in records {
        sum += s.seconds;
        let note = if s.skipped { kept_note } else { "" };
        let _ = writeln!(t, "| {} | {:.1} | {note} |", s.name, s.seconds);
    }
    (t, sum)
}

/// How one task's artefacts are made.
#[derive(Debug, Clone)]
pub struct TaskPlan {
    pub task: TaskKind,
    /// Seed of the demonstration and the background; every other random choice derives
    /// from it.
    pub seed: u64,
    /// Who demonstrates: the robot, or the hand (the human stand-in).
    pub demonstrator: EffectorKind,
    /// Black-out patches in the demonstration's and the clutter demos' frames.
    pub blackout: Option<BlackOut>,
    /// How the detector's training images are dreamed.
    pub dream: DreamConfig,
    pub detector_budget: Budget,
    /// A wall-clock cap on the detector's training (the safety net of a step budget on a
    /// machine slower than the budget was sized for): past it, the run stops at its last
    /// checkpoint and the stage's figures say it was cut short.
    pub detector_max_minutes: Option<f64>,
    pub embed_steps: usize,
    /// Training-only demonstrations (robot and hand in turn) cut into distractor crops and
    /// painted-out scene backgrounds; 0 dreams on the empty scene with the bank alone.
    pub clutter_demos: usize,
}

/// Views of the demonstration: the default view plus random ones, for multi-view TCN tubes
/// (the last is held out to measure time ordering).
pub const DEMO_VIEWS: usize = 3;
/// Frames per simulated second of the demonstration (control runs at 2 Hz): dense enough
/// that the TCN's positive window (4 frames) spans half a control step.
pub const DEMO_FPS: f64 = 8.0;
/// The detector's training budget in optimizer steps. Steps, not minutes, so that the
/// detector, and every figure after it, is the same on a quiet and on a loaded machine: the
/// quickstart's former 8 minutes gave 2,199 steps on a quiet 2-core machine (7 / 10 held-out
/// starts) and 1,106 on a loaded one (0 / 10). At the 0.22 s per step of that quiet run,
/// 2,400 steps take about 8.8 minutes, which with the other stages' half minute keeps the
/// quickstart near 9.5 of its 15 minutes. Fewer are not enough in the 30° view: on one
/// quickstart's artefacts (seed 0), ours reached 3 of 20 held-out starts with the detector at
/// 1,700 steps (stopped by the cap) and 1 of 20 with a 1,715-step run whose schedule was
/// fitted to the cap, against 15 of 20 with that first run continued to 2,400 steps (the
/// placed cube 35 / 30 / 16 mm from its goal; ground-truth masks 18 of 20).
pub const DETECTOR_STEPS: u64 = 2_400;
/// The cap on the detector's wall-clock time: 2,400 steps fit within it up to 0.3 s per step
/// (1.4× the quiet pace); beyond that the run is cut short, and the quickstart still ends
/// within about 13.5 minutes.
pub const DETECTOR_MAX_MINUTES: f64 = 12.0;
/// The detector's time cap (minutes) from the command line, refused as the training would
/// refuse it, before any stage runs.
pub fn parse_cap(s: &str) -> Result<f64, String> {
    check_cap(s.parse().map_err(|e| format!("'{s}': {e}"))?)
}

fn check_cap(m: f64) -> Result<f64, String> {
    if m.is_finite() && m > 0.0 {
        Ok(m)
    } else {
        Err(format!(
            "the detector's time cap must be a positive number of minutes, not {m}"
        ))
    }
}

/// Checkpoint interval of a capped run: a cut-short run keeps its last checkpoint, and one
/// costs about 1 MB and a few milliseconds, so a short interval loses few steps.
const CAPPED_CHECKPOINT_EVERY: u64 = 50;
/// How often the dreamed images show the task's carried object held from above by the arm or
/// the hand (`DreamConfig::held_probability`, `held_labels`). 2,400-step per-task detectors,
/// 10 learning seeds, 3 updates, 20 held-out starts, one detector seed: holding every label,
/// ours went 68 ± 29 → 89 ± 13 % on Block-on-Block but 90 ± 8 → 18 ± 15 % on Block-in-Bowl
/// (the bowl, the anchor, 6.4 → 11.6 mm off at 40–60 % visible); holding the carried object
/// only, detector + centroids (ours-spatial) reach Block-on-Block 95 ± 5 % (86 ± 21 % without
/// held objects), Block-in-Bowl 92 ± 6 % (88 ± 11 %), Ring-on-Tower 99 ± 2 % (97 ± 6 %), and
/// ours 84 ± 19 % (68 ± 34 %), 89 ± 16 % (90 ± 8 %), 92 ± 11 % (96 ± 9 %).
pub const HELD_PROBABILITY: f32 = 0.4;
/// Training steps of the time-contrastive networks.
pub const EMBED_STEPS: usize = 300;
/// Training-only demonstrations cut into clutter for dreaming.
pub const CLUTTER_DEMOS: usize = 4;
/// Seeds of the clutter demonstrations start here, far from every demonstration,
/// trial and evaluation seed the commands use.
const CLUTTER_SEED: u64 = 300;

/// The label of the object the task's demonstrator carries: the only one an arm or a hand
/// holds from above in its frames, so the only one dreamed held.
fn held_label(task: TaskKind) -> Option<String> {
    // The default options always build the task; were they ever not to, every label may be
    // held, as before labels could be named.
    let t = Task::new(task, &TaskOptions::default()).ok()?;
    t.labels().get(t.held).cloned()
}

impl TaskPlan {
    /// The paper's setting per task: the robot demonstrates Block-on-Block and Block-in-Bowl,
    /// the hand Ring-on-Tower; Block-in-Bowl's frames carry 4 black-out patches of up to 16 px.
    pub fn for_task(task: TaskKind, seed: u64) -> Self {
        Self {
            task,
            seed,
            demonstrator: if task == TaskKind::RingOnTower {
                EffectorKind::Hand
            } else {
                EffectorKind::Robot
            },
            blackout: (task == TaskKind::BlockInBowl).then_some(BlackOut {
                count: 4,
                max_size: 16,
            }),
            dream: DreamConfig {
                held_probability: HELD_PROBABILITY,
                held_labels: held_label(task).into_iter().collect(),
                ..DreamConfig::default()
            },
            detector_budget: Budget::Steps(DETECTOR_STEPS),
            detector_max_minutes: Some(DETECTOR_MAX_MINUTES),
            embed_steps: EMBED_STEPS,
            clutter_demos: CLUTTER_DEMOS,
        }
    }

    fn scene(&self, effector: EffectorKind) -> EnvConfig {
        EnvConfig {
            effector,
            options: TaskOptions {
                blackout: self.blackout,
                ..TaskOptions::default()
            },
            ..EnvConfig::default()
        }
    }
}

/// Stage names and the paths of their outputs.
pub mod stage {
    pub const DEMO: &str = "demo";
    pub const BACKGROUND: &str = "background";
    pub const BANK: &str = "bank";
    pub const CLUTTER: &str = "clutter";
    pub const DETECTOR: &str = "detector";
    pub const EMBEDDING: &str = "embedding";
    pub const FRAME_EMBEDDING: &str = "frame-embedding";
}

fn episode_dir(stages: &Stages, name: &str) -> PathBuf {
    stages.dir(name).join("episode")
}
fn model_dir(stages: &Stages, name: &str) -> PathBuf {
    stages.dir(name).join("model")
}

/// Records the demonstration (several views, dense frames) and returns its episode folder.
pub fn demo(stages: &mut Stages, plan: &TaskPlan) -> anyhow::Result<PathBuf> {
    let out = episode_dir(stages, stage::DEMO);
    stages.run(stage::DEMO, "record the demonstration", |_| {
        let rec = RecordConfig {
            views: DEMO_VIEWS,
            fps: Some(DEMO_FPS),
            overwrite: true,
            ..RecordConfig::default()
        };
        let s = record::record_demo(
            plan.task,
            &plan.scene(plan.demonstrator),
            plan.seed,
            &rec,
            &out,
            &|_, _| {},
        )?
        .expect_success(true)
        .context("the demonstration")?;
        Ok(serde_json::json!({
            "frames": s.frames, "views": s.views, "success": s.success,
            "demonstrator": format!("{:?}", plan.demonstrator).to_lowercase(),
            "blackout": plan.blackout,
        }))
    })?;
    Ok(out)
}

/// Records the background episode: frame 0 the empty scene, frames 1.. the objects apart
/// (no black-out: background subtraction needs clean frames).
pub fn background(stages: &mut Stages, plan: &TaskPlan) -> anyhow::Result<PathBuf> {
    let out = episode_dir(stages, stage::BACKGROUND);
    stages.run(stage::BACKGROUND, "record the background episode", |_| {
        let rec = RecordConfig {
            overwrite: true,
            ..RecordConfig::default()
        };
        let s = record::record_background(
            plan.task,
            &EnvConfig::default(),
            plan.seed,
            4,
            &rec,
            &out,
            &|_, _| {},
        )?;
        Ok(serde_json::json!({"frames": s.frames, "views": s.views}))
    })?;
    Ok(out)
}

/// A pixel inside `label`'s ground-truth mask in `frame` of view 0: the seed that names the
/// object, as a user clicking on it would (segmentation itself uses no ground truth).
fn seed_pixel(ep: &Episode, frame: usize, label: &str) -> anyhow::Result<(u32, u32)> {
    let id = ep
        .meta()
        .instance_id(label)
        .with_context(|| format!("{}: no instance id for '{label}'", ep.dir().display()))?;
    let inst = ep
        .instance(0, frame)?
        .with_context(|| format!("{}: no instance images", ep.dir().display()))?;
    let mask = inst.mask_of(id);
    let b = mask
        .bbox()
        .with_context(|| format!("'{label}' is not visible in background frame {frame}"))?;
    let (cx, cy) = ((b.x + b.w / 2.0) as u32, (b.y + b.h / 2.0) as u32);
    if mask.get(cx, cy) {
        return Ok((cx, cy));
    }
    // A non-convex mask: take its first pixel in raster order instead.
    (0..mask.height())
        .flat_map(|y| (0..mask.width()).map(move |x| (x, y)))
        .find(|&(x, y)| mask.get(x, y))
        .with_context(|| format!("'{label}' has an empty mask"))
}

/// Cuts the objects out of the background episode by background subtraction (mask IoU
/// against ground truth in `iou.json`) and returns the bank's folder.
pub fn bank(stages: &mut Stages, plan: &TaskPlan) -> anyhow::Result<PathBuf> {
    let bg = background(stages, plan)?;
    let out = stages.dir(stage::BANK).join("bank");
    stages.run(stage::BANK, "object bank (background subtraction)", |dir| {
        let ep = Episode::open(&bg)?;
        let labels = ep.meta().labels.clone();
        let frames: Vec<usize> = (1..ep.num_frames()).collect();
        let seeds = labels
            .iter()
            .map(|lab| {
                let (x, y) = seed_pixel(&ep, frames[0], lab)?;
                Ok((lab.clone(), x, y))
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        let found = extract_from_episode(
            &ep,
            0,
            0,
            &frames,
            &LabelSpec::Seeds(seeds),
            &SegmentConfig::default(),
        )?;
        let mut bank = ObjectBank::new();
        add_extracted(&mut bank, &ep, 0, &found, false)?;
        bank.save(&out)?;
        let iou = iou_against_ground_truth(&ep, 0, &found)?;
        io::write_json(&dir.join("iou.json"), &iou)?;
        Ok(serde_json::json!({
            "crops": bank.crops().len(),
            "labels": bank.labels(),
            "iou_mean": iou.mean,
            "iou_min": iou.min,
        }))
    })?;
    Ok(out)
}

/// Clutter for dreaming, from training-only demonstrations of the task (robot and hand in
/// turn, the task's scene options): the arm, the hand, distractor objects and occluder panels
/// cut into the bank as unlabelled distractors, and demonstration frames with the task
/// objects painted out by the empty scene as cluttered backgrounds (with Block-in-Bowl's
/// black-out patches: unlabelled dark patches teach the detector they are not objects).
/// Returns the bank with distractors and the folder of scene backgrounds.
pub fn clutter(stages: &mut Stages, plan: &TaskPlan) -> anyhow::Result<(PathBuf, PathBuf)> {
    let bank_dir = bank(stages, plan)?;
    let bg = background(stages, plan)?;
    let out_bank = stages.dir(stage::CLUTTER).join("bank");
    let out_scenes = stages.dir(stage::CLUTTER).join("scenes");
    stages.run(
        stage::CLUTTER,
        "distractors and painted-out scenes",
        |dir| {
            let mut bank = ObjectBank::load(&bank_dir)?;
            let empty_ep = Episode::open(&bg)?;
            let empty = empty_ep.frame(0, 0)?;
            let parts: Vec<String> = ["robot", "hand", "distractor_", "occluder_"]
                .map(String::from)
                .to_vec();
            let rec = RecordConfig {
                overwrite: true,
                ..RecordConfig::default()
            };
            let bar = progress::bar(plan.clutter_demos as u64, "clutter");
            let mut scenes = 0;
            for k in 0..plan.clutter_demos {
                let effector = if k % 2 == 0 {
                    EffectorKind::Robot
                } else {
                    EffectorKind::Hand
                };
                let ep_dir = dir.join(format!("demo-{k}"));
                let seed = CLUTTER_SEED + plan.seed * 100 + k as u64;
                record::record_demo(
                    plan.task,
                    &plan.scene(effector),
                    seed,
                    &rec,
                    &ep_dir,
                    &|_, _| {},
                )?;
                let ep = Episode::open(&ep_dir)?;
                let every_4th: Vec<usize> = (0..ep.num_frames()).step_by(4).collect();
                add_instance_distractors(&mut bank, &ep, 0, &every_4th, &parts, 30)?;
                let meta = ep.meta();
                let ids: Vec<u16> = meta
                    .labels
                    .iter()
                    .filter_map(|l| meta.instance_id(l))
                    .collect();
                for f in (0..ep.num_frames()).step_by(2) {
                    let inst = ep.instance(0, f)?.with_context(|| {
                        format!("{}: frame {f} has no instance image", ep_dir.display())
                    })?;
                    let painted = paint_out(&ep.frame(0, f)?, &empty, &inst, &ids)?;
                    io::write_rgb_png(
                        &out_scenes.join(format!("demo{k}_{f:06}.png")),
                        painted.rgb(),
                    )?;
                    scenes += 1;
                }
                bar.inc(1);
            }
            bar.finish_and_clear();
            bank.save(&out_bank)?;
            Ok(serde_json::json!({
                "demos": plan.clutter_demos,
                "crops": bank.crops().len(),
                "distractors": bank.distractors().count(),
                "scenes": scenes,
            }))
        },
    )?;
    Ok((out_bank, out_scenes))
}

/// Trains the detector on images dreamed on the fly from the bank (with the clutter's
/// distractors and scenes when the plan has clutter demos), the libraries' default settings,
/// and the plan's budget and cap; returns the model folder. An interrupted training continues
/// from its last checkpoint.
pub fn detector(stages: &mut Stages, plan: &TaskPlan) -> anyhow::Result<PathBuf> {
    let bg = background(stages, plan)?;
    let (bank_dir, scenes) = if plan.clutter_demos > 0 {
        let (b, s) = clutter(stages, plan)?;
        (b, Some(s))
    } else {
        (bank(stages, plan)?, None)
    };
    let out = model_dir(stages, stage::DETECTOR);
    stages.run(
        stage::DETECTOR,
        "train the detector on dreamed images",
        |_| {
            let bank = ObjectBank::load(&bank_dir)?;
            let mut paths = vec![bg.clone()];
            paths.extend(scenes.clone());
            let backgrounds = load_backgrounds(&paths, &[0], 0, true)?;
            let (w, h) = (backgrounds[0].width(), backgrounds[0].height());
            let n_backgrounds = backgrounds.len();
            let dreamer = Dreamer::new(bank, backgrounds, plan.dream.clone(), plan.seed)?;
            let source = DreamSource::new(dreamer);
            let labels = dreamitate_detect::SampleSource::labels(&source).to_vec();
            let round = |v: u32| (v / 8 * 8).max(8);
            let model = ModelConfig::new(labels, round(w), round(h));
            let defaults = TrainConfig::default();
            let cfg = TrainConfig {
                budget: plan.detector_budget,
                seed: plan.seed,
                checkpoint_every: match plan.detector_max_minutes {
                    Some(_) => CAPPED_CHECKPOINT_EVERY,
                    None => defaults.checkpoint_every,
                },
                ..defaults
            };
            let bar = TrainingBar::new("detector");
            let run = train_detector(
                &source,
                model,
                cfg,
                &out,
                plan.detector_max_minutes,
                &mut |p| bar.step(p.step, p.total_steps, f64::from(p.loss)),
            )?;
            bar.finish();
            if run.cut_short {
                tracing::warn!(
                    "the detector's {}-minute cap stopped its training: the model is the \
                     checkpoint at step {} of {}",
                    plan.detector_max_minutes.unwrap_or_default(),
                    run.kept_step,
                    run.planned_steps
                );
            }
            Detector::load(&out).context("the trained detector does not load")?;
            Ok(serde_json::json!({
                "steps": run.kept_step,
                "planned_steps": run.planned_steps,
                "reached_steps": run.report.steps,
                "cut_short": run.cut_short,
                "max_minutes": plan.detector_max_minutes,
                "train_seconds": run.report.elapsed_s,
                "first_loss": run.report.first_loss,
                "last_loss": run.report.last_loss,
                "backgrounds": n_backgrounds,
                "held_probability": plan.dream.held_probability,
                "held_labels": plan.dream.held_labels,
            }))
        },
    )?;
    Ok(out)
}

/// How a detector run under a wall-clock cap ended.
#[derive(Debug)]
struct DetectorRun {
    report: TrainReport,
    /// The step of the checkpoint the model folder holds: the last planned step, or, when the
    /// cap stopped the run, its last checkpoint before that.
    kept_step: u64,
    /// The steps the run was to take (a step budget's, or a time budget's estimate).
    planned_steps: u64,
    /// The cap stopped the run before its planned steps.
    cut_short: bool,
}

/// Trains into `out` (continuing the checkpoint there, if any), stopping the run at its last
/// checkpoint once its training time, over every session of the run, passes `max_minutes`.
/// The detector crate's step budget has no deadline, and its time budget would make the
/// step count depend on the machine's load, which a step budget exists to avoid. Restarting
/// with a schedule fitted to the time left, once the pace shows the budget cannot fit, was
/// tried and measured no better (see [`DETECTOR_STEPS`]), so the simpler stop stays.
fn train_detector(
    source: &dyn SampleSource,
    model: ModelConfig,
    cfg: TrainConfig,
    out: &Path,
    max_minutes: Option<f64>,
    on_step: &mut dyn FnMut(&Progress),
) -> anyhow::Result<DetectorRun> {
    if let Some(m) = max_minutes {
        check_cap(m).map_err(anyhow::Error::msg)?;
    }
    let start = if out.join("train.json").exists() {
        tracing::info!("continuing the detector checkpoint in {}", out.display());
        Start::Resume
    } else {
        Start::Fresh
    };
    let mut stopped_at = None;
    let report = dreamitate_detect::train(source, model, cfg, out, start, &mut |p| {
        on_step(p);
        // Not at the planned last step: its checkpoint is written after this call.
        let over = max_minutes.is_some_and(|m| p.elapsed_s >= m * 60.0);
        if over && p.total_steps != Some(p.step) {
            stopped_at = Some(p.step);
            return ControlFlow::Break(());
        }
        ControlFlow::Continue(())
    })?;
    if !out.join("train.json").exists() {
        bail!(
            "the detector's {}-minute cap stopped its training at step {} before its first \
             checkpoint",
            max_minutes.unwrap_or_default(),
            stopped_at.unwrap_or(report.steps)
        );
    }
    let (_, state) = dreamitate_detect::store::read_train_state(out)
        .context("reading the detector's training state")?;
    Ok(DetectorRun {
        report,
        kept_step: state.step,
        planned_steps: state.total_steps.unwrap_or(state.step),
        cut_short: stopped_at.is_some(),
    })
}

/// Trains a time-contrastive network on `demo` (object tubes from ground-truth masks, as
/// `embed train` does by default, or whole frames for the frame-wide baseline), holding out
/// the last view to measure time ordering on a view it never saw; returns the model folder.
fn tcn(
    stages: &mut Stages,
    plan: &TaskPlan,
    demo: &Path,
    kind: EmbeddingKind,
) -> anyhow::Result<PathBuf> {
    let (name, title) = match kind {
        EmbeddingKind::ObjectTubes => (stage::EMBEDDING, "train the object embedding"),
        EmbeddingKind::FrameWide => (stage::FRAME_EMBEDDING, "train the frame-wide embedding"),
    };
    let out = model_dir(stages, name);
    stages.run(name, title, |_| {
        let demo = Episode::open(demo)?;
        let labels = match kind {
            EmbeddingKind::ObjectTubes => demo.meta().labels.clone(),
            EmbeddingKind::FrameWide => Vec::new(),
        };
        let crop = CropConfig::default();
        let tubes = collect_tubes(
            std::slice::from_ref(&demo),
            kind,
            &labels,
            &crop,
            0.5,
            &mut |ep| Ok(Box::new(GroundTruth::new(ep.clone())) as Box<dyn Perception>),
        )?;
        let held_view = demo.num_views().saturating_sub(1);
        let (heldout, train_tubes): (Vec<_>, Vec<_>) = tubes
            .into_iter()
            .partition(|t| demo.num_views() > 1 && t.view == held_view);
        if train_tubes.is_empty() {
            bail!("no training tubes: nothing was observed in the demonstration");
        }
        let config = dreamitate_embed::train::TrainConfig {
            steps: plan.embed_steps,
            seed: plan.seed,
            ..Default::default()
        };
        let bar = TrainingBar::new("tcn");
        let trained = dreamitate_embed::train::train(
            &train_tubes,
            &heldout,
            kind,
            labels,
            dreamitate_embed::net::NetConfig::default(),
            crop,
            &config,
            "gt",
            &mut |step, loss| {
                bar.step(
                    step as u64 + 1,
                    Some(plan.embed_steps as u64),
                    f64::from(loss),
                )
            },
        )?;
        bar.finish();
        trained.embedding.save(&out)?;
        let s = &trained.embedding.config.training;
        Ok(serde_json::json!({
            "steps": s.steps,
            "first_loss": s.first_loss,
            "final_loss": s.final_loss,
            "train_order_accuracy": s.train_order_accuracy,
            "heldout_order_accuracy": s.heldout_order_accuracy,
            "heldout_view": held_view,
        }))
    })?;
    Ok(out)
}

/// The object time-contrastive embedding of `demo`.
pub fn embedding(stages: &mut Stages, plan: &TaskPlan, demo: &Path) -> anyhow::Result<PathBuf> {
    tcn(stages, plan, demo, EmbeddingKind::ObjectTubes)
}

/// The frame-wide time-contrastive embedding of `demo` (the TCN baseline).
pub fn frame_embedding(
    stages: &mut Stages,
    plan: &TaskPlan,
    demo: &Path,
) -> anyhow::Result<PathBuf> {
    tcn(stages, plan, demo, EmbeddingKind::FrameWide)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("artefacts-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn a_complete_stage_is_skipped_and_an_interrupted_one_reruns() {
        let root = scratch("resume");
        let mut s = Stages::new(&root);
        s.run("a", "first", |dir| {
            std::fs::write(dir.join("out.txt"), "a")?;
            Ok(serde_json::json!({"n": 1}))
        })
        .unwrap();
        let err = s
            .run("b", "second", |_| anyhow::bail!("killed"))
            .unwrap_err();
        assert!(format!("{err:#}").contains("killed"), "{err:#}");
        assert!(!root.join("b").join(MARKER).exists());

        let mut again = Stages::new(&root);
        let mut ran = Vec::new();
        again
            .run("a", "first", |_| {
                ran.push("a");
                Ok(serde_json::json!({}))
            })
            .unwrap();
        again
            .run("b", "second", |_| {
                ran.push("b");
                Ok(serde_json::json!({"n": 2}))
            })
            .unwrap();
        // Asked twice in one call: runs once.
        again
            .run("b", "second", |_| {
                ran.push("b again");
                Ok(serde_json::json!({}))
            })
            .unwrap();
        assert_eq!(ran, ["b"]);
        let a = again.get("a").unwrap();
        assert!(a.skipped);
        assert_eq!(a.figures["n"], 1);
        assert!(!again.get("b").unwrap().skipped);
        assert_eq!(again.records().len(), 2);
        std::fs::remove_dir_all(&root).unwrap();
    }

    fn synthetic_run(
        out: &Path,
        steps: u64,
        max_minutes: Option<f64>,
    ) -> anyhow::Result<DetectorRun> {
        use dreamitate_detect::synthetic::Synthetic;
        let source = Synthetic::new(2, 32, 24, 3)?;
        let model = ModelConfig::new(source.labels().to_vec(), 32, 24);
        let cfg = TrainConfig {
            budget: Budget::Steps(steps),
            batch_size: 2,
            warmup_steps: 2,
            checkpoint_every: 5,
            ..TrainConfig::default()
        };
        train_detector(&source, model, cfg, out, max_minutes, &mut |_| {})
    }

    #[test]
    fn the_detector_cap_cuts_a_step_budget_short_at_its_last_checkpoint() {
        let root = scratch("cap");
        // Within the cap: every planned step, not cut short.
        let done = synthetic_run(&root.join("within"), 7, Some(10.0)).unwrap();
        assert_eq!((done.kept_step, done.planned_steps), (7, 7));
        assert!(!done.cut_short);
        // A cap of 1.2 s on 100,000 steps: stopped, the model is its last checkpoint.
        let out = root.join("capped");
        let cut = synthetic_run(&out, 100_000, Some(0.02)).unwrap();
        assert!(cut.cut_short);
        assert_eq!(cut.planned_steps, 100_000);
        assert!(
            cut.kept_step >= 5 && cut.kept_step.is_multiple_of(5),
            "{cut:?}"
        );
        assert!(cut.kept_step <= cut.report.steps, "{cut:?}");
        assert!(cut.report.elapsed_s >= 1.2, "{cut:?}");
        Detector::load(&out).unwrap();
        // A bad cap is refused by name.
        let err = synthetic_run(&root.join("bad"), 3, Some(0.0)).unwrap_err();
        assert!(err.to_string().contains("time cap"), "{err}");
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn a_corrupt_marker_is_named_with_what_to_do() {
        let root = scratch("corrupt");
        std::fs::create_dir_all(root.join("a")).unwrap();
        std::fs::write(root.join("a").join(MARKER), "{\"name\": \"a\", \"seco").unwrap();
        let err = Stages::new(&root)
            .run("a", "first", |_| panic!("a stage with a marker is not run"))
            .unwrap_err();
        let msg = format!("{err:#}");
        assert!(
            msg.starts_with("stage a: its completion marker") && msg.contains("delete it"),
            "{msg}"
        );
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn plans_follow_the_paper_per_task() {
        let rot = TaskPlan::for_task(TaskKind::RingOnTower, 0);
        assert_eq!(rot.demonstrator, EffectorKind::Hand);
        assert_eq!(rot.blackout, None);
        let bib = TaskPlan::for_task(TaskKind::BlockInBowl, 0);
        assert_eq!(bib.demonstrator, EffectorKind::Robot);
        assert_eq!(bib.scene(EffectorKind::Hand).options.blackout, bib.blackout);
        assert!(bib.blackout.is_some());
        let bob = TaskPlan::for_task(TaskKind::BlockOnBlock, 0);
        for plan in [&bob, &bib, &rot] {
            assert_eq!(plan.dream.held_probability, HELD_PROBABILITY);
        }
        // Only the carried object, never the anchor, is dreamed held.
        assert_eq!(bob.dream.held_labels, ["red_cube"]);
        assert_eq!(bib.dream.held_labels, ["red_cube"]);
        assert_eq!(rot.dream.held_labels, ["ring"]);
        assert_eq!(
            DreamConfig::default().held_probability,
            0.0,
            "off unless a task's plan turns it on"
        );
    }
}

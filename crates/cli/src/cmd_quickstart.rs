//! `dreamitate quickstart`: the paper on Block-on-Block from nothing, stage by stage, with a
//! report.
//!
//! Every stage calls the library crates directly and writes into its own folder under `--out`.
//! A stage is complete once its folder holds `stage.json` (its time and figures); that marker
//! is written last, atomically, after every output of the stage is in place, so `--resume`
//! skips exactly the stages that finished and reruns a stage that was interrupted (its partial
//! outputs are replaced, each library writer being atomic itself).

use crate::cmd_embed::DetectorPerception;
use crate::progress;
use anyhow::{Context, bail};
use dreamitate_core::{Episode, io};
use dreamitate_detect::eval;
use dreamitate_detect::{Budget, DatasetSource, Detector, ModelConfig, Start, TrainConfig};
use dreamitate_dream::{
    Dataset, DreamConfig, Dreamer, LabelSpec, ObjectBank, SegmentConfig, add_extracted,
    extract_from_episode, iou_against_ground_truth, load_backgrounds, write_dataset,
};
use dreamitate_embed::model::{Embedding, EmbeddingKind};
use dreamitate_embed::perception::{GroundTruth, Perception};
use dreamitate_embed::pipeline::{collect_tubes, states_of_episode, step_rewards};
use dreamitate_embed::plot::{Series, reward_plot};
use dreamitate_embed::reward::RewardConfig;
use dreamitate_embed::state::{FrameState, StateConfig};
use dreamitate_embed::tube::CropConfig;
use dreamitate_sim::demo::{Mistake, MistakePolicy};
use dreamitate_sim::env::{Env, EnvConfig};
use dreamitate_sim::record::{self, Policy, RecordConfig};
use dreamitate_sim::tasks::TaskKind;
use serde::{Deserialize, Serialize};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Run the paper on Block-on-Block from nothing and write a report.
///
/// Stages: record the demonstration (several views, denser frames for the time-contrastive
/// network), a background episode and two trials (a correct one and one that sets the cube
/// beside the other); cut the objects out by background subtraction (mask IoU against ground
/// truth); dream a dataset; train the detector; evaluate it on held-out simulated frames (AP);
/// train the embedding; compute φ along the demonstration and the reward of both trials;
/// learn with PILQR (perception in the loop) and evaluate on held-out starts.
/// Everything goes to OUT/<stage>/ and OUT/report.md.
///
/// Example: dreamitate quickstart --out runs/quickstart
#[derive(Debug, clap::Args)]
pub struct QuickstartArgs {
    /// Output folder (one subfolder per stage, and report.md).
    #[arg(long, default_value = "runs/quickstart")]
    out: PathBuf,
    /// Skip the stages whose outputs are complete (their stage.json exists).
    #[arg(long)]
    resume: bool,
    /// Seed of every random choice (the demonstration uses SEED, the trials SEED + 1).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Detector training budget in wall-clock minutes: the largest share of the run, sized so
    /// the whole quickstart stays within 15 minutes on a loaded 2-core machine.
    #[arg(long, default_value_t = 8.0)]
    detector_minutes: f64,
    /// Dreamed images in the dataset.
    #[arg(long, default_value_t = 2000)]
    dream_images: u64,
    /// Training steps of the time-contrastive network.
    #[arg(long, default_value_t = 300)]
    embed_steps: usize,
    /// PILQR iterations (each runs --samples rollouts with perception in the loop).
    #[arg(long, default_value_t = 3)]
    iterations: usize,
    /// Rollouts per PILQR iteration: the dynamics prior needs more (state, action) points
    /// than the state has dimensions (15 × 20 steps for a state of about 170 values).
    #[arg(long, default_value_t = 15)]
    samples: usize,
    /// Held-out starts the learned controller is evaluated on.
    #[arg(long, default_value_t = 10)]
    eval_starts: usize,
}

/// What a finished stage leaves in its `stage.json`: the marker of completion and the
/// figures the report shows.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct StageRecord {
    name: String,
    seconds: f64,
    figures: serde_json::Value,
}

/// One stage: reads earlier stages' outputs under the layout, returns its figures.
type StageFn = fn(&Layout, &QuickstartArgs) -> anyhow::Result<serde_json::Value>;

const MARKER: &str = "stage.json";
/// Principal components of φ's appearance entries the learner keeps (as `experiment`).
const APPEARANCE_COMPONENTS: usize = 2;
const TASK: TaskKind = TaskKind::BlockOnBlock;
/// Views of the demonstration: the default view plus random ones, for multi-view TCN tubes.
const DEMO_VIEWS: usize = 3;
/// Frames per simulated second of the demonstration (control runs at 2 Hz): dense enough that
/// the TCN's positive window (4 frames) spans half a control step.
const DEMO_FPS: f64 = 8.0;

struct Layout {
    root: PathBuf,
}

impl Layout {
    fn stage(&self, name: &str) -> PathBuf {
        self.root.join(name)
    }
    fn demo(&self) -> PathBuf {
        self.stage("1-record").join("demo")
    }
    fn background(&self) -> PathBuf {
        self.stage("1-record").join("background")
    }
    fn trial_ok(&self) -> PathBuf {
        self.stage("1-record").join("trial-correct")
    }
    fn trial_wrong(&self) -> PathBuf {
        self.stage("1-record").join("trial-wrong")
    }
    fn bank(&self) -> PathBuf {
        self.stage("2-bank").join("bank")
    }
    fn dataset(&self) -> PathBuf {
        self.stage("3-dream").join("dataset")
    }
    fn detector(&self) -> PathBuf {
        self.stage("4-detector").join("model")
    }
    fn embedding(&self) -> PathBuf {
        self.stage("6-embed").join("model")
    }
}

pub fn run(a: QuickstartArgs) -> anyhow::Result<()> {
    if !(a.detector_minutes.is_finite() && a.detector_minutes > 0.0) {
        bail!("--detector-minutes must be a positive number of minutes");
    }
    if a.dream_images == 0 || a.embed_steps == 0 {
        bail!("--dream-images and --embed-steps must be at least 1");
    }
    let has_stages = a.out.exists()
        && std::fs::read_dir(&a.out)
            .with_context(|| format!("cannot read {}", a.out.display()))?
            .next()
            .is_some();
    if has_stages && !a.resume {
        bail!(
            "{} is not empty: pass --resume to continue it, or choose another --out",
            a.out.display()
        );
    }
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let l = Layout {
        root: a.out.clone(),
    };
    let total = Instant::now();
    let mut records = Vec::new();
    let stages: [(&str, &str, StageFn); 8] = [
        ("1-record", "record episodes", stage_record as StageFn),
        ("2-bank", "object bank", stage_bank as StageFn),
        ("3-dream", "dream dataset", stage_dream as StageFn),
        ("4-detector", "train detector", stage_detector as StageFn),
        ("5-eval", "evaluate detector", stage_eval as StageFn),
        ("6-embed", "train embedding", stage_embed as StageFn),
        ("7-reward", "state and reward", stage_reward as StageFn),
        ("8-learn", "learn with PILQR", stage_learn as StageFn),
    ];
    let n = stages.len();
    for (i, (dir, title, f)) in stages.iter().enumerate() {
        let marker = l.stage(dir).join(MARKER);
        if a.resume && marker.exists() {
            let rec: StageRecord = io::read_json(&marker)
                .with_context(|| format!("cannot read the marker {}", marker.display()))?;
            tracing::info!("[{}/{n}] {title}: complete, skipped (--resume)", i + 1);
            records.push((rec, true));
            continue;
        }
        tracing::info!("[{}/{n}] {title} …", i + 1);
        std::fs::create_dir_all(l.stage(dir))?;
        let start = Instant::now();
        let figures = f(&l, &a).with_context(|| format!("stage {dir} ({title}) failed"))?;
        let rec = StageRecord {
            name: dir.to_string(),
            seconds: start.elapsed().as_secs_f64(),
            figures,
        };
        io::write_json(&marker, &rec)?;
        tracing::info!("[{}/{n}] {title}: done in {:.1} s", i + 1, rec.seconds);
        records.push((rec, false));
    }
    let report = render_report(&a, &records, total.elapsed().as_secs_f64());
    io::write_atomic(&a.out.join("report.md"), report.as_bytes())?;
    println!("{}", a.out.join("report.md").display());
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Stage 1: episodes.

fn stage_record(l: &Layout, a: &QuickstartArgs) -> anyhow::Result<serde_json::Value> {
    let cfg = EnvConfig::default();
    let bar = progress::bar(4, "record");
    let cb = |_d: u64, _t: u64| {};
    let demo_rec = RecordConfig {
        views: DEMO_VIEWS,
        fps: Some(DEMO_FPS),
        overwrite: true,
        ..RecordConfig::default()
    };
    let demo = record::record_demo(TASK, &cfg, a.seed, &demo_rec, &l.demo(), &cb)?;
    bar.inc(1);
    let bg_rec = RecordConfig {
        overwrite: true,
        ..RecordConfig::default()
    };
    let bg = record::record_background(TASK, &cfg, a.seed, 4, &bg_rec, &l.background(), &cb)?;
    bar.inc(1);
    // The correct trial is a second demonstration from another start; two views so the
    // detector is also evaluated on a view it never saw dreamed backgrounds of.
    let trial_rec = RecordConfig {
        views: 2,
        overwrite: true,
        ..RecordConfig::default()
    };
    let ok = record::record_demo(TASK, &cfg, a.seed + 1, &trial_rec, &l.trial_ok(), &cb)?;
    bar.inc(1);
    let wrong = record_wrong_trial(&cfg, a.seed + 1, &trial_rec, &l.trial_wrong())?;
    bar.inc(1);
    bar.finish_and_clear();
    if demo.success != Some(true) {
        tracing::warn!(
            "the demonstration failed its success test ({}); later figures are still computed",
            demo.detail.clone().unwrap_or_default()
        );
    }
    Ok(serde_json::json!({
        "demo": {"frames": demo.frames, "views": demo.views, "success": demo.success},
        "background": {"frames": bg.frames, "views": bg.views},
        "trial_correct": {"frames": ok.frames, "success": ok.success},
        "trial_wrong": {"frames": wrong.0, "success": wrong.1},
    }))
}

/// A wrong execution for the reward check: the simulator's scripted "beside" mistake (the
/// demonstrator's grasp, carry and release, set down on the table beside the anchor cube),
/// recorded by the simulator's policy recorder like any other episode.
fn record_wrong_trial(
    cfg: &EnvConfig,
    seed: u64,
    rec: &RecordConfig,
    out: &Path,
) -> anyhow::Result<(usize, Option<bool>)> {
    let mut mistake = MistakePolicy::new(Mistake::Beside, TASK)?;
    let mut act = |env: &Env| mistake.action(env);
    let mut policy = Policy::new("mistake-beside", &mut act);
    let s = record::record_policy(TASK, cfg, seed, rec, out, &mut policy, &|_, _| {})?;
    Ok((s.frames, s.success))
}

// ---------------------------------------------------------------------------------------------
// Stage 2: object bank by background subtraction.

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

fn stage_bank(l: &Layout, _a: &QuickstartArgs) -> anyhow::Result<serde_json::Value> {
    let ep = Episode::open(l.background())?;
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
    bank.save(&l.bank())?;
    let iou = iou_against_ground_truth(&ep, 0, &found)?;
    io::write_json(&l.stage("2-bank").join("iou.json"), &iou)?;
    for o in &iou.objects {
        tracing::info!("  frame {} {:<12} mask IoU {:.4}", o.frame, o.label, o.iou);
    }
    Ok(serde_json::json!({
        "crops": bank.crops().len(),
        "labels": bank.labels(),
        "iou_mean": iou.mean,
        "iou_min": iou.min,
        "iou": iou.objects.iter().map(|o| serde_json::json!({
            "frame": o.frame, "label": o.label, "iou": o.iou})).collect::<Vec<_>>(),
    }))
}

// ---------------------------------------------------------------------------------------------
// Stage 3: dreaming.

fn stage_dream(l: &Layout, a: &QuickstartArgs) -> anyhow::Result<serde_json::Value> {
    let bank = ObjectBank::load(&l.bank())?;
    let backgrounds = load_backgrounds(&[l.background()], &[0], 0, false)?;
    let dreamer = Dreamer::new(bank, backgrounds, DreamConfig::default(), a.seed)?;
    let bar = progress::bar(a.dream_images, "dreaming");
    let start = Instant::now();
    let s = write_dataset(&l.dataset(), &dreamer, a.dream_images, &|d| {
        bar.set_position(d)
    })?;
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    Ok(serde_json::json!({
        "images": s.images,
        "annotations": s.annotations,
        "dropped_occluded": s.dropped_occluded,
        "size": [s.width, s.height],
        "images_per_s": s.images as f64 / secs.max(1e-9),
    }))
}

// ---------------------------------------------------------------------------------------------
// Stage 4: detector.

fn stage_detector(l: &Layout, a: &QuickstartArgs) -> anyhow::Result<serde_json::Value> {
    let dataset = Dataset::open(&l.dataset())?;
    let first = dataset.get(0)?;
    let (w, h) = (first.frame.width(), first.frame.height());
    let source = DatasetSource::new(dataset, a.seed)?;
    let labels = dreamitate_detect::SampleSource::labels(&source).to_vec();
    let round = |v: u32| (v / 8 * 8).max(8);
    let model = ModelConfig::new(labels, round(w), round(h));
    let cfg = TrainConfig {
        budget: Budget::Minutes(a.detector_minutes),
        seed: a.seed,
        ..TrainConfig::default()
    };
    let out = l.detector();
    // An interrupted run left a checkpoint: continue it rather than start over.
    let start = if out.join("train.json").exists() {
        tracing::info!("continuing the detector checkpoint in {}", out.display());
        Start::Resume
    } else {
        Start::Fresh
    };
    let bar = progress::bar(0, "training");
    let mut on_step = |p: &dreamitate_detect::Progress| {
        if let Some(t) = p.total_steps {
            bar.set_length(t);
        }
        bar.set_position(p.step);
        bar.set_message(format!("loss {:.3}", p.loss));
        ControlFlow::Continue(())
    };
    let r = dreamitate_detect::train(&source, model, cfg, &out, start, &mut on_step)?;
    bar.finish_and_clear();
    Ok(serde_json::json!({
        "steps": r.steps,
        "train_seconds": r.elapsed_s,
        "first_loss": r.first_loss,
        "last_loss": r.last_loss,
    }))
}

// ---------------------------------------------------------------------------------------------
// Stage 5: detector evaluation on held-out simulated frames.

fn stage_eval(l: &Layout, _a: &QuickstartArgs) -> anyhow::Result<serde_json::Value> {
    let detector = Detector::load(l.detector())?;
    let dirs = [l.trial_ok(), l.trial_wrong()];
    let paths: Vec<&Path> = dirs.iter().map(PathBuf::as_path).collect();
    let set = eval::from_episodes(&detector, &paths)?;
    let report = set.evaluate()?;
    let dir = l.stage("5-eval");
    io::write_json(&dir.join("ap.json"), &report)?;
    set.write_results(&dir.join("detections.json"))?;
    let table = eval::format_table(&report);
    io::write_atomic(&dir.join("ap.txt"), table.as_bytes())?;
    print!("{table}");
    // Overlays of the demonstration's default view: what the later stages see.
    let demo = Episode::open(l.demo())?;
    let labels = detector.labels().to_vec();
    let overlays = dir.join("overlays");
    let n = demo.num_frames().max(1);
    let picks: Vec<usize> = (0..6).map(|k| k * (n - 1) / 5).collect();
    let mut files = Vec::new();
    for &i in &picks {
        let frame = demo.frame(0, i)?;
        let img = dreamitate_detect::overlay::draw(frame.rgb(), &detector.detect(&frame), &labels);
        let name = format!("demo-{i:06}.png");
        io::write_rgb_png(&overlays.join(&name), &img)?;
        files.push(format!("5-eval/overlays/{name}"));
    }
    Ok(serde_json::json!({
        "images": report.images,
        "table": table,
        "overall_box_ap": report.overall.box_ap,
        "overall_box_ap50": report.overall.box_ap50,
        "overall_mask_ap": report.overall.mask_ap,
        "overlays": files,
    }))
}

// ---------------------------------------------------------------------------------------------
// Stage 6: embedding.

fn stage_embed(l: &Layout, a: &QuickstartArgs) -> anyhow::Result<serde_json::Value> {
    let demo = Episode::open(l.demo())?;
    let labels = demo.meta().labels.clone();
    let crop = CropConfig::default();
    // Tubes from ground-truth masks, as `embed train` does by default: the TCN learns the
    // demonstration's time structure, independent of how well the short detector run did.
    let tubes = collect_tubes(
        std::slice::from_ref(&demo),
        EmbeddingKind::ObjectTubes,
        &labels,
        &crop,
        0.5,
        &mut |ep| Ok(Box::new(GroundTruth::new(ep.clone())) as Box<dyn Perception>),
    )?;
    // The last view is held out to measure time ordering on a view the network never saw.
    let held_view = demo.num_views().saturating_sub(1);
    let (heldout, train_tubes): (Vec<_>, Vec<_>) = tubes
        .into_iter()
        .partition(|t| demo.num_views() > 1 && t.view == held_view);
    if train_tubes.is_empty() {
        bail!("no training tubes: no task object was observed in the demonstration");
    }
    let config = dreamitate_embed::train::TrainConfig {
        steps: a.embed_steps,
        seed: a.seed,
        ..Default::default()
    };
    let bar = progress::bar(a.embed_steps as u64, "tcn");
    let trained = dreamitate_embed::train::train(
        &train_tubes,
        &heldout,
        EmbeddingKind::ObjectTubes,
        labels,
        dreamitate_embed::net::NetConfig::default(),
        crop,
        &config,
        "gt",
        &mut |step, loss| {
            bar.set_position(step as u64 + 1);
            if step % 25 == 0 {
                bar.set_message(format!("loss {loss:.3}"));
            }
        },
    )?;
    bar.finish_and_clear();
    trained.embedding.save(&l.embedding())?;
    let s = &trained.embedding.config.training;
    Ok(serde_json::json!({
        "steps": s.steps,
        "first_loss": s.first_loss,
        "final_loss": s.final_loss,
        "train_order_accuracy": s.train_order_accuracy,
        "heldout_order_accuracy": s.heldout_order_accuracy,
        "heldout_view": held_view,
    }))
}

// ---------------------------------------------------------------------------------------------
// Stage 7: states and rewards.

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n;
    (m, var.sqrt())
}

fn stage_reward(l: &Layout, _a: &QuickstartArgs) -> anyhow::Result<serde_json::Value> {
    let detector = Detector::load(l.detector())?;
    let embedding = Embedding::load(&l.embedding())?;
    let demo = Episode::open(l.demo())?;
    let trials = [
        ("correct", Episode::open(l.trial_ok())?),
        ("wrong", Episode::open(l.trial_wrong())?),
    ];
    let labels = embedding.config.labels.clone();
    let state_cfg = StateConfig::default();
    let reward_cfg = RewardConfig::default();
    let dir = l.stage("7-reward");
    let mut out = serde_json::Map::new();
    for perception in ["detector", "gt"] {
        let states = |ep: &Episode| -> anyhow::Result<Vec<FrameState>> {
            let mut p: Box<dyn Perception + '_> = if perception == "detector" {
                Box::new(DetectorPerception::new(detector.clone()))
            } else {
                Box::new(GroundTruth::new(ep.clone()))
            };
            Ok(states_of_episode(
                Some(&embedding),
                ep,
                0,
                &labels,
                &state_cfg,
                p.as_mut(),
            )?)
        };
        let demo_states = states(&demo)?;
        io::write_json(
            &dir.join(format!("demo-states-{perception}.json")),
            &demo_states,
        )?;
        let mut curves = Vec::new();
        let mut per = serde_json::Map::new();
        for (name, ep) in &trials {
            let steps = step_rewards(&reward_cfg, &labels, &demo_states, &states(ep)?)?;
            let values: Vec<f64> = steps.iter().map(|s| s.reward).collect();
            let (m, s) = mean_std(&values);
            let last = values.last().copied().unwrap_or(f64::NAN);
            io::write_json(
                &dir.join(format!("reward-{name}-{perception}.json")),
                &steps,
            )?;
            per.insert(
                name.to_string(),
                serde_json::json!({"mean": m, "std": s, "final": last}),
            );
            curves.push((format!("{name} ({perception})"), values));
        }
        let series: Vec<Series> = curves
            .iter()
            .map(|(n, v)| Series { name: n, values: v })
            .collect();
        reward_plot(
            &format!("reward against the demonstration (Eq. 1, {perception} perception)"),
            "control step",
            "reward",
            &series,
        )
        .write_png(&dir.join(format!("reward-{perception}.png")))?;
        let (m_ok, s_ok) = mean_std(&curves[0].1);
        let (m_bad, s_bad) = mean_std(&curves[1].1);
        let spread = 0.5 * (s_ok + s_bad);
        per.insert("gap".into(), serde_json::json!(m_ok - m_bad));
        per.insert(
            "discrimination".into(),
            serde_json::json!(if spread > 0.0 {
                (m_ok - m_bad) / spread
            } else {
                f64::INFINITY
            }),
        );
        per.insert(
            "plot".into(),
            serde_json::json!(format!("7-reward/reward-{perception}.png")),
        );
        per.insert(
            "state_dims".into(),
            serde_json::json!(demo_states.first().map_or(0, |s| s.state.vector().len())),
        );
        tracing::info!(
            "  {perception}: mean reward correct {m_ok:.5}, wrong {m_bad:.5}, gap {:.5}",
            m_ok - m_bad
        );
        out.insert(perception.into(), serde_json::Value::Object(per));
    }
    Ok(serde_json::Value::Object(out))
}

// ---------------------------------------------------------------------------------------------
// Stage 8: imitation with PILQR, perception in the loop.

/// Learns with the detector in the loop; where the detector loses an object that the
/// imitation crate needs from the first frame (it then refuses the rollout), learns again with
/// ground-truth perception so the stage still shows PILQR, and the report says which was used.
fn stage_learn(l: &Layout, a: &QuickstartArgs) -> anyhow::Result<serde_json::Value> {
    use dreamitate_imitate::run::PerceptionKind;
    match learn_with(l, a, PerceptionKind::Detector) {
        Ok(v) => Ok(v),
        Err(e) => {
            tracing::warn!(
                "learning with the detector failed ({e:#}); learning with ground-truth \
                 perception instead"
            );
            let mut v = learn_with(l, a, PerceptionKind::Gt)?;
            v["detector_failure"] = serde_json::json!(format!("{e:#}"));
            Ok(v)
        }
    }
}

fn learn_with(
    l: &Layout,
    a: &QuickstartArgs,
    perception: dreamitate_imitate::run::PerceptionKind,
) -> anyhow::Result<serde_json::Value> {
    use dreamitate_imitate::agent::{Starts, evaluate};
    use dreamitate_imitate::learn::{IterationRecord, LearnConfig, learn};
    use dreamitate_imitate::run::{PerceptionKind, RunSpec, save_run, setup};
    let name = match perception {
        PerceptionKind::Detector => "detector",
        PerceptionKind::Gt => "gt",
        _ => "other",
    };
    use dreamitate_imitate::state::Tracking;
    use dreamitate_imitate::track::TrackerConfig;
    if a.iterations == 0 || a.samples == 0 || a.eval_starts == 0 {
        bail!("--iterations, --samples and --eval-starts must be at least 1");
    }
    let spec = RunSpec {
        task: TASK,
        demo: l.demo(),
        view: 0,
        perception,
        detector: Some(l.detector()),
        embedding: Some(l.embedding()),
        state: StateConfig::default(),
        tracking: Tracking::Kalman(TrackerConfig::default()),
        start_radius: 0.10,
        starts: Starts::Random,
        learn: LearnConfig {
            iterations: a.iterations,
            samples: a.samples,
            seed: a.seed,
            reward: RewardConfig {
                // As `dreamitate experiment` measured: at weight 1 the 64 appearance entries
                // dominate the cost and learning stalls.
                block_weights: [("appearance".to_string(), 0.01)].into(),
                ..RewardConfig::default()
            },
            ..LearnConfig::default()
        },
        options: None,
        appearance_components: Some(APPEARANCE_COMPONENTS),
    };
    let mut s = setup(&spec)?;
    let cfg = &spec.learn;
    let (cost, init) = s.problem(cfg, a.seed)?;
    let bar = progress::bar(cfg.iterations as u64, "pilqr");
    let mut per_iteration = Vec::new();
    let (controller, records) = learn(&s.agent, cost, init, cfg, &mut |r: &IterationRecord| {
        bar.set_message(format!("cost {:.3}", r.mean_cost));
        bar.inc(1);
        per_iteration.push(format!(
            "{}: {:.3}, {}/{}",
            r.iteration, r.mean_cost, r.successes, r.rollouts
        ));
    })?;
    bar.finish_and_clear();
    let run_dir = l.stage("8-learn").join("run");
    save_run(&run_dir, &spec, &controller, &records)?;
    // Held-out starts: seeds far from the training start's.
    let rollouts = evaluate(&s.agent, &controller, a.eval_starts, a.seed + 1000)?;
    let successes = rollouts
        .iter()
        .filter(|r| r.verdict.as_ref().is_some_and(|v| v.success))
        .count();
    io::write_json(&run_dir.join("quickstart-evaluation.json"), &rollouts)?;
    tracing::info!("  held-out starts: {successes}/{} succeeded", a.eval_starts);
    Ok(serde_json::json!({
        "iterations": a.iterations,
        "samples": a.samples,
        "starts": a.eval_starts,
        "successes": successes,
        "success_rate": successes as f64 / a.eval_starts as f64,
        "per_iteration": per_iteration.join("; "),
        "perception": name,
    }))
}

// ---------------------------------------------------------------------------------------------
// Report.

fn fig(v: &serde_json::Value, path: &[&str]) -> String {
    let mut v = v;
    for p in path {
        v = &v[*p];
    }
    match v {
        serde_json::Value::Number(n) => match n.as_f64() {
            Some(f) if f.fract() != 0.0 => format!("{f:.4}"),
            _ => n.to_string(),
        },
        serde_json::Value::Null => "–".into(),
        serde_json::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

fn render_report(a: &QuickstartArgs, records: &[(StageRecord, bool)], total_s: f64) -> String {
    use std::fmt::Write;
    let mut r = String::new();
    let get = |name: &str| {
        records
            .iter()
            .find(|(s, _)| s.name == name)
            .map(|(s, _)| &s.figures)
    };
    let _ = writeln!(
        r,
        "# dreamitate quickstart: Block-on-Block (seed {})\n",
        a.seed
    );
    let _ = writeln!(
        r,
        "## Time per stage\n\n| stage | seconds | |\n|---|---:|---|"
    );
    let mut sum = 0.0;
    for (s, skipped) in records {
        sum += s.seconds;
        let note = if *skipped {
            "from an earlier run (--resume)"
        } else {
            ""
        };
        let _ = writeln!(r, "| {} | {:.1} | {note} |", s.name, s.seconds);
    }
    let _ = writeln!(
        r,
        "| **all stages** | **{sum:.1}** | this invocation's wall time: {total_s:.1} s |\n"
    );
    let _ = writeln!(
        r,
        "Target: the whole quickstart within 15 minutes; the stages took {:.1} min ({}).\n",
        sum / 60.0,
        if sum <= 900.0 { "met" } else { "NOT met" }
    );
    if let Some(f) = get("1-record") {
        let _ = writeln!(
            r,
            "## 1. Episodes\n\nDemonstration: {} frames × {} views, success {}; background: {} \
             frames; correct trial (seed {}): success {}; wrong trial (the cube set down beside \
             the other): success {}. Folders: `1-record/`.\n",
            fig(f, &["demo", "frames"]),
            fig(f, &["demo", "views"]),
            fig(f, &["demo", "success"]),
            fig(f, &["background", "frames"]),
            a.seed + 1,
            fig(f, &["trial_correct", "success"]),
            fig(f, &["trial_wrong", "success"]),
        );
    }
    if let Some(f) = get("2-bank") {
        let _ = writeln!(
            r,
            "## 2. Object bank (background subtraction)\n\n{} crops of {}; mask IoU against \
             ground truth: mean {}, min {} (per mask: `2-bank/iou.json`).\n",
            fig(f, &["crops"]),
            fig(f, &["labels"]),
            fig(f, &["iou_mean"]),
            fig(f, &["iou_min"]),
        );
    }
    if let Some(f) = get("3-dream") {
        let _ = writeln!(
            r,
            "## 3. Dreamed dataset\n\n{} images, {} annotations ({} hidden objects dropped), \
             {} images/s: `3-dream/dataset/`.\n",
            fig(f, &["images"]),
            fig(f, &["annotations"]),
            fig(f, &["dropped_occluded"]),
            fig(f, &["images_per_s"]),
        );
    }
    if let Some(f) = get("4-detector") {
        let _ = writeln!(
            r,
            "## 4. Detector\n\n{} steps in {} s, loss {} → {}: `4-detector/model/`.\n",
            fig(f, &["steps"]),
            fig(f, &["train_seconds"]),
            fig(f, &["first_loss"]),
            fig(f, &["last_loss"]),
        );
    }
    if let Some(f) = get("5-eval") {
        let _ = writeln!(
            r,
            "## 5. Detector on held-out simulated frames\n\n{} frames of the two trials \
             (seed {}, 2 views each), never dreamed from.\n\n```\n{}```\n",
            fig(f, &["images"]),
            a.seed + 1,
            fig(f, &["table"]),
        );
        if let Some(list) = f["overlays"].as_array() {
            let links: Vec<String> = list
                .iter()
                .filter_map(|v| v.as_str())
                .map(|p| format!("[{}]({p})", p.rsplit('/').next().unwrap_or(p)))
                .collect();
            let _ = writeln!(r, "Overlays on the demonstration: {}\n", links.join(", "));
        }
    }
    if let Some(f) = get("6-embed") {
        let _ = writeln!(
            r,
            "## 6. Embedding (time-contrastive network on object tubes)\n\n{} steps, loss {} → \
             {}; time-order accuracy {} (training views), {} (held-out view {}): \
             `6-embed/model/`.\n",
            fig(f, &["steps"]),
            fig(f, &["first_loss"]),
            fig(f, &["final_loss"]),
            fig(f, &["train_order_accuracy"]),
            fig(f, &["heldout_order_accuracy"]),
            fig(f, &["heldout_view"]),
        );
    }
    if let Some(f) = get("7-reward") {
        let _ = writeln!(
            r,
            "## 7. State and reward (Eq. 1)\n\nφ has {} values per frame. Mean reward per step \
             against the demonstration (and at the last step, where the placement shows):\n\n\
             | perception | correct | wrong | gap | gap / spread | last step: correct | wrong \
             | plot |\n|---|---:|---:|---:|---:|---:|---:|---|",
            fig(f, &["detector", "state_dims"]),
        );
        for p in ["detector", "gt"] {
            let _ = writeln!(
                r,
                "| {p} | {} | {} | {} | {} | {} | {} | [png]({}) |",
                fig(f, &[p, "correct", "mean"]),
                fig(f, &[p, "wrong", "mean"]),
                fig(f, &[p, "gap"]),
                fig(f, &[p, "discrimination"]),
                fig(f, &[p, "correct", "final"]),
                fig(f, &[p, "wrong", "final"]),
                fig(f, &[p, "plot"]),
            );
        }
        let separates = f["detector"]["gap"].as_f64().is_some_and(|g| g > 0.0);
        let _ = writeln!(
            r,
            "\nWith the detector, the reward {} the correct execution from the wrong one.\n",
            if separates {
                "separates"
            } else {
                "does NOT separate"
            }
        );
    }
    if let Some(f) = get("8-learn") {
        let _ = writeln!(
            r,
            "## 8. Imitation (PILQR, {} perception + embedding)\n\n{} iterations × {} \
             rollouts, a new start within 10 cm of the demonstration's for each; held-out \
             starts (seed {}+): **{} / {} succeeded** ({}). Per iteration (mean cost, successes): {}. Run: `8-learn/run/`.\n",
            fig(f, &["perception"]),
            fig(f, &["iterations"]),
            fig(f, &["samples"]),
            a.seed + 1000,
            fig(f, &["successes"]),
            fig(f, &["starts"]),
            fig(f, &["success_rate"]),
            fig(f, &["per_iteration"]),
        );
        if let Some(why) = f["detector_failure"].as_str() {
            let _ = writeln!(
                r,
                "Learning with the detector in the loop failed: {why}. The figures above use \
                 ground-truth perception.\n"
            );
        }
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args() -> QuickstartArgs {
        QuickstartArgs {
            out: PathBuf::from("unused"),
            resume: true,
            seed: 3,
            detector_minutes: 1.0,
            dream_images: 1,
            embed_steps: 1,
            iterations: 1,
            samples: 1,
            eval_starts: 1,
        }
    }

    #[test]
    fn figures_print_whole_numbers_plain_and_missing_ones_as_a_dash() {
        let v = serde_json::json!({"a": {"b": 0.123456}, "n": 7, "s": "x"});
        assert_eq!(fig(&v, &["a", "b"]), "0.1235");
        assert_eq!(fig(&v, &["n"]), "7");
        assert_eq!(fig(&v, &["s"]), "x");
        assert_eq!(fig(&v, &["nothing", "here"]), "–");
    }

    #[test]
    fn report_names_resumed_stages_and_the_time_target() {
        let records = vec![
            (
                StageRecord {
                    name: "2-bank".into(),
                    seconds: 1.5,
                    figures: serde_json::json!({"crops": 8, "labels": ["a"], "iou_mean": 0.97,
                        "iou_min": 0.9}),
                },
                true,
            ),
            (
                StageRecord {
                    name: "7-reward".into(),
                    seconds: 1000.0,
                    figures: serde_json::json!({
                        "detector": {"state_dims": 67, "gap": -1.0},
                        "gt": {"gap": 2.0}}),
                },
                false,
            ),
        ];
        let r = render_report(&args(), &records, 1001.5);
        assert!(r.contains("| 2-bank | 1.5 | from an earlier run (--resume) |"));
        assert!(r.contains("mean 0.97"));
        assert!(r.contains("NOT met"));
        assert!(r.contains("does NOT separate"));
        assert!(r.contains("seed 3"));
    }

    #[test]
    fn a_nonempty_output_folder_needs_resume() {
        let dir = std::env::temp_dir().join(format!("qs-test-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("1-record")).unwrap();
        let a = QuickstartArgs {
            out: dir.clone(),
            resume: false,
            ..args()
        };
        let e = run(a).unwrap_err().to_string();
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(e.contains("--resume"), "{e}");
    }
}

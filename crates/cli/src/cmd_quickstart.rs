//! `dreamitate quickstart`: the paper on Block-on-Block from nothing, stage by stage, with a
//! report.
//!
//! The artefacts (demonstration, background, bank, clutter, detector, embedding) are built by
//! [`crate::artefacts`], the same stages `dreamitate experiment` builds from; the quickstart
//! adds its own: two trials, the detector's evaluation, the reward check and learning. Every
//! stage writes into its own folder under `--out` and is complete once that folder holds
//! `stage.json`, so `--resume` skips exactly the stages that finished.

use crate::progress;
use anyhow::{Context, bail};
use dreamitate_core::{Episode, Recording, SensorModel, io};
use dreamitate_detect::{Detector, eval};
use dreamitate_dream::{extract_from_episode, iou_against_ground_truth};
use dreamitate_embed::discriminate::discrimination;
use dreamitate_embed::model::Embedding;
use dreamitate_embed::pipeline::{states_of_episode, step_rewards};
use dreamitate_embed::plot::{Series, reward_plot};
use dreamitate_embed::reward::RewardConfig;
use dreamitate_embed::state::{FrameState, StateConfig};
use dreamitate_imitate::perceive::Detected;
use dreamitate_pipeline::artefacts::{self, stage};
use dreamitate_pipeline::figures::{
    BankEvalFigures, EvalFigures, LearnFigures, PerceptionReward, RewardCurve, RewardFigures,
    TrialFigures, TrialsFigures,
};
use dreamitate_pipeline::{StageRecord, Stages, TaskPlan, plan, time_table};
use dreamitate_sim::demo::{Mistake, MistakePolicy};
use dreamitate_sim::env::{Env, EnvConfig};
use dreamitate_sim::record::{self, Policy, RecordConfig};
use dreamitate_sim::surfaces::SceneStyle;
use dreamitate_sim::tasks::TaskKind;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Run the paper on Block-on-Block from nothing and write a report.
///
/// Stages: record the demonstration (several views, denser frames for the time-contrastive
/// network) and a background episode, both camera-only (no ground truth); cut the objects out
/// by background subtraction, named by a click on each; train the detector on images dreamed
/// on the fly from the bank; cut what else the demonstration shows (arm, clutter) into
/// distractors and painted-out scenes and train the detector on, with them; train the
/// embedding on the detector's tubes; compute φ along the demonstration and the reward of a
/// correct and a wrong trial; learn with PILQR (the detector in the loop) and evaluate on the
/// test starts. Evaluation alone reads ground truth (mask IoU, detector AP on the trials,
/// success tests). Everything goes to `OUT/<stage>/` and `OUT/report.md`.
///
/// Example: dreamitate quickstart --out runs/quickstart
#[derive(Debug, clap::Args)]
pub struct QuickstartArgs {
    /// Output folder (one subfolder per stage, and report.md).
    #[arg(long, default_value = "runs/quickstart")]
    out: PathBuf,
    /// Skip the stages whose outputs are complete (their stage.json exists). Every other flag
    /// but --detector-max-minutes must be what the folder was made with (kept in its
    /// settings.json).
    #[arg(long)]
    resume: bool,
    /// Seed of every random choice (the demonstration uses SEED, the trials SEED + 1).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Detector training budget in optimizer steps over both rounds (a third on the bank
    /// alone, the rest with the demonstration's clutter), the largest share of the run: a
    /// step budget gives the same detector, and the same figures, on any machine.
    #[arg(long, default_value_t = plan::DETECTOR_STEPS)]
    detector_steps: u64,
    /// Safety net of the 15-minute target on a slower or loaded machine: past this many
    /// minutes of training the detector keeps its last checkpoint, and the report says the
    /// run was cut short (its figures then depend on the machine's speed).
    #[arg(long, default_value_t = plan::DETECTOR_MAX_MINUTES, value_parser = plan::parse_cap)]
    detector_max_minutes: f64,
    /// Extra demonstrations, recorded camera-only and cut into clutter for dreaming like the
    /// demonstration (0: the demonstration alone, which is all the method has).
    #[arg(long, default_value_t = 0)]
    extra_demos: usize,
    /// Rounds of re-dreaming after the detector's training: where the detector loses a task
    /// object along the demonstration, its last confident detection is cut into the bank and
    /// the detector fine-tuned on images dreamed with it (0: none).
    #[arg(long, default_value_t = 0)]
    redream_rounds: usize,
    /// Training steps of the time-contrastive network.
    #[arg(long, default_value_t = plan::EMBED_STEPS)]
    embed_steps: usize,
    /// PILQR iterations (each runs --samples rollouts with perception in the loop).
    #[arg(long, default_value_t = 3)]
    iterations: usize,
    /// Rollouts per PILQR iteration: the dynamics prior needs more (state, action) points
    /// than the state has dimensions.
    #[arg(long, default_value_t = 15)]
    samples: usize,
    /// Test starts the learned controller is evaluated on (the first of the test split,
    /// disjoint from the training and validation starts).
    #[arg(long, default_value_t = 10)]
    eval_starts: usize,
    /// The camera every recording and rollout is seen through: `ideal` (the renderer's exact
    /// images), `realsense` (an Intel RealSense D435) or `kinect` (a first Kinect), whose
    /// published depth and colour errors are applied after rendering (`sim demo --help`).
    #[arg(long, default_value = "ideal", value_name = "ideal|realsense|kinect")]
    sensor: SensorModel,
    /// The room every recording and rollout is seen in: `flat` (the plain speckled table) or
    /// `textured` (a bundled photograph on the table and another on a wall behind it, and the
    /// light's direction and intensity, all drawn from --seed): the demonstration, background, trials, learning rollouts and test
    /// starts are all seen in that one room (`sim demo --help`).
    #[arg(long, default_value = "flat", value_name = "flat|textured")]
    scene: SceneStyle,
}

const TASK: TaskKind = TaskKind::BlockOnBlock;
use dreamitate_report::quickstart::stage::{BANK_EVAL, EVAL, LEARN, REWARD, TRIALS};

/// The artefacts the quickstart's own stages read.
struct Paths {
    demo: PathBuf,
    /// Where the simulator set the demonstration's objects: the trials' scene.
    start_xy: Option<Vec<[f64; 2]>>,
    detector: PathBuf,
    embedding: PathBuf,
    trial_ok: PathBuf,
    trial_wrong: PathBuf,
}

pub fn run(a: QuickstartArgs) -> anyhow::Result<()> {
    if a.detector_steps == 0 {
        bail!("--detector-steps must be at least 1");
    }
    if a.embed_steps == 0 {
        bail!("--embed-steps must be at least 1");
    }
    if a.iterations == 0 || a.samples == 0 || a.eval_starts == 0 {
        bail!("--iterations, --samples and --eval-starts must be at least 1");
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
    check_settings(&a)?;
    let total = Instant::now();
    let mut plan = TaskPlan::for_task(TASK, a.seed)?;
    plan.set_detector_steps(a.detector_steps)?;
    plan.detector_max_minutes = Some(a.detector_max_minutes);
    plan.embed_steps = a.embed_steps;
    plan.extra_demos = a.extra_demos;
    plan.redream_rounds = a.redream_rounds;
    plan.sensor.model = a.sensor;
    plan.scene = a.scene;
    let bars = progress::Bars::default();
    let mut st = Stages::with_progress(&a.out, &bars);
    let demo = artefacts::demo(&mut st, &plan)?;
    let detector = artefacts::refined_detector(&mut st, &plan, &demo)?;
    let background = artefacts::background(&mut st, &plan)?;
    let clicks = artefacts::clicks(&st)?;
    st.run(
        BANK_EVAL,
        "evaluate the bank's masks against ground truth",
        |dir| staged(stage_bank_eval(&background, &clicks, &plan, dir)),
    )?;
    let trial_dir = st.dir(TRIALS);
    let paths = Paths {
        embedding: artefacts::embedding(&mut st, &plan, &demo, &detector)?,
        demo: demo.dir().to_owned(),
        start_xy: artefacts::demo_start_xy(&st)?,
        detector,
        trial_ok: trial_dir.join("correct"),
        trial_wrong: trial_dir.join("wrong"),
    };
    st.run(TRIALS, "record a correct and a wrong trial", |_| {
        staged(stage_trials(&paths, &plan))
    })?;
    st.run(EVAL, "evaluate the detector", |dir| {
        staged(stage_eval(&paths, dir))
    })?;
    st.run(REWARD, "state and reward", |dir| {
        staged(stage_reward(&paths, dir))
    })?;
    st.run(LEARN, "learn with PILQR", |dir| {
        staged(stage_learn(&paths, &a, &plan, dir))
    })?;
    let report = render_report(&a, st.records(), total.elapsed().as_secs_f64())?;
    io::write_atomic(&a.out.join("report.md"), report.as_bytes())?;
    println!("{}", a.out.join("report.md").display());
    let page = dreamitate_report::quickstart::write(&a.out, &plan)?;
    println!("{}", page.display());
    Ok(())
}

/// A stage of the binary's own as the pipeline's stage runner takes it.
fn staged<T>(r: anyhow::Result<T>) -> dreamitate_pipeline::Result<T> {
    r.map_err(|e| dreamitate_pipeline::PipelineError::Other(e.into()))
}

/// Evaluation of the bank stage: the background recorded again from the same seed with its
/// ground truth (the same pixels: recording is deterministic), and the IoU of the masks the
/// clicks name against the instance masks.
fn stage_bank_eval(
    background: &Recording,
    clicks: &[artefacts::Click],
    plan: &TaskPlan,
    dir: &Path,
) -> anyhow::Result<BankEvalFigures> {
    let truth_dir = dir.join("truth");
    // The bank stage's own spec: its empty frames, object frames and thresholds.
    let spec = artefacts::bank_spec(background, clicks);
    let empty = spec.background_frames.len();
    record::record_background(
        plan.task(),
        &EnvConfig::default(),
        plan.seed,
        background.num_frames() - empty,
        &plan.in_room(RecordConfig {
            overwrite: true,
            sensor: plan.sensor.model,
            empty_frames: empty,
            ..RecordConfig::default()
        }),
        &truth_dir,
        &|_, _| {},
    )?;
    let truth = Episode::open(&truth_dir)?;
    if truth.frame(0, empty)? != background.frame(0, empty)? {
        bail!("the background recorded again differs from the pipeline's: no evaluation");
    }
    let found = extract_from_episode(
        background,
        0,
        &spec.background_frames,
        &spec.frames,
        &spec.names,
        &spec.segment,
    )?;
    let iou = iou_against_ground_truth(&truth, 0, &found)?;
    io::write_json(&dir.join("iou.json"), &iou)?;
    Ok(BankEvalFigures {
        iou_mean: iou.mean,
        iou_min: iou.min,
    })
}

/// The file under `--out` that keeps the settings its stages were made with.
const SETTINGS: &str = "settings.json";

/// The flags that decide what the stages make (the time cap only stops a slow run), as
/// [`SETTINGS`] keeps them. Versioned, so a folder written by an older build is migrated on
/// resume by one function ([`Settings::read`]) rather than patched field by field, and one
/// written by a newer build is refused instead of misread.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
struct Settings {
    /// [`Settings::VERSION`] for files this build writes.
    version: u32,
    seed: u64,
    detector_steps: u64,
    extra_demos: usize,
    redream_rounds: usize,
    embed_steps: usize,
    iterations: usize,
    samples: usize,
    eval_starts: usize,
    sensor: SensorModel,
    /// Left out when flat, so the file of a flat folder is the one the builds before the
    /// setting wrote (and theirs resume as flat).
    #[serde(default, skip_serializing_if = "is_flat")]
    scene: SceneStyle,
}

fn is_flat(s: &SceneStyle) -> bool {
    *s == SceneStyle::Flat
}

/// Settings files from before the version field (version 1): the same flags, the sensor
/// absent from folders made before it was a setting.
#[derive(Debug, serde::Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
struct SettingsV1 {
    seed: u64,
    detector_steps: u64,
    extra_demos: usize,
    redream_rounds: usize,
    embed_steps: usize,
    iterations: usize,
    samples: usize,
    eval_starts: usize,
    sensor: Option<SensorModel>,
}

impl Settings {
    /// The layout this build writes: 2 added `version` and made `sensor` required.
    const VERSION: u32 = 2;

    fn of(a: &QuickstartArgs) -> Self {
        Self {
            version: Self::VERSION,
            seed: a.seed,
            detector_steps: a.detector_steps,
            extra_demos: a.extra_demos,
            redream_rounds: a.redream_rounds,
            embed_steps: a.embed_steps,
            iterations: a.iterations,
            samples: a.samples,
            eval_starts: a.eval_starts,
            sensor: a.sensor,
            scene: a.scene,
        }
    }

    /// Reads a settings file of any version this build knows, migrated to the current one.
    fn read(path: &Path) -> anyhow::Result<Self> {
        let raw: serde_json::Value = io::read_json(path)?;
        let version = match raw.get("version") {
            None => 1,
            Some(v) => v
                .as_u64()
                .and_then(|v| u32::try_from(v).ok())
                .with_context(|| format!("{}: version {v} is not a number", path.display()))?,
        };
        let parse = |e: serde_json::Error| anyhow::anyhow!("{}: {e}", path.display());
        match version {
            1 => Ok(Self::from_v1(serde_json::from_value(raw).map_err(parse)?)),
            Self::VERSION => serde_json::from_value(raw).map_err(parse),
            v => bail!(
                "{}: settings version {v}, but this build knows versions 1 to {}: resume the \
                 folder with the build that made it, or choose another --out",
                path.display(),
                Self::VERSION
            ),
        }
    }

    /// Version 1 to the current version. Folders from before the sensor was a setting were
    /// recorded through the ideal camera.
    fn from_v1(old: SettingsV1) -> Self {
        Self {
            version: Self::VERSION,
            seed: old.seed,
            detector_steps: old.detector_steps,
            extra_demos: old.extra_demos,
            redream_rounds: old.redream_rounds,
            embed_steps: old.embed_steps,
            iterations: old.iterations,
            samples: old.samples,
            eval_starts: old.eval_starts,
            sensor: old.sensor.unwrap_or(SensorModel::Ideal),
            scene: SceneStyle::Flat,
        }
    }

    /// Each flag whose value differs from `kept`'s, as `--flag now (the folder's: kept)`; a
    /// setting left out of the file (the flat scene) reads as its default.
    fn differences(&self, kept: &Self) -> anyhow::Result<Vec<String>> {
        let full = |s: &Self| -> anyhow::Result<serde_json::Value> {
            let mut v = serde_json::to_value(s)?;
            v["scene"] = serde_json::to_value(s.scene)?;
            Ok(v)
        };
        let now = full(self)?;
        let kept = full(kept)?;
        Ok(now
            .as_object()
            .into_iter()
            .flatten()
            .filter(|(k, v)| k.as_str() != "version" && kept.get(k.as_str()) != Some(v))
            .map(|(k, v)| {
                let was = kept
                    .get(k.as_str())
                    .map_or("none".into(), |w| w.to_string());
                format!("--{k} {v} (the folder's: {was})")
            })
            .collect())
    }
}

/// Keeps the settings in `--out` on the first call and refuses a later one with others:
/// `--resume` skips complete stages whatever the flags say, so resuming with another `--seed`
/// would report one seed's demonstration beside another seed's trials under one heading.
/// A folder from before the settings were kept takes the current ones.
fn check_settings(a: &QuickstartArgs) -> anyhow::Result<()> {
    let path = a.out.join(SETTINGS);
    let now = Settings::of(a);
    if !path.exists() {
        // Through a JSON map, whose keys are written sorted as the untyped settings were: a
        // new folder's file differs from an older build's by the version line alone.
        io::write_json(&path, &serde_json::to_value(&now)?)?;
        return Ok(());
    }
    let differ = now.differences(&Settings::read(&path)?)?;
    if !differ.is_empty() {
        bail!(
            "{} was made with other settings: {}; resume it with the folder's settings, or \
             choose another --out",
            a.out.display(),
            differ.join(", ")
        );
    }
    Ok(())
}

/// The correct trial is a second demonstration from another start and the wrong one the
/// simulator's "beside" mistake from the same start; two views each, so the detector is also
/// evaluated on a view it never saw dreamed backgrounds of. Both in the demonstration's room.
fn stage_trials(p: &Paths, plan: &TaskPlan) -> anyhow::Result<TrialsFigures> {
    let cfg = EnvConfig::default();
    let seed = plan.seed;
    let rec = plan.in_room(RecordConfig {
        views: 2,
        overwrite: true,
        sensor: plan.sensor.model,
        ..RecordConfig::default()
    });
    // The reward check compares the two, so each must have done what it was recorded for.
    let ok = record::record_demo(TASK, &cfg, seed + 1, &rec, &p.trial_ok, &|_, _| {})?
        .expect_success(true)
        .context("the correct trial")?;
    let wrong = record_wrong_trial(&cfg, seed + 1, &rec, &p.trial_wrong)?
        .expect_success(false)
        .context("the wrong trial")?;
    let trial = |s: &record::Summary| TrialFigures {
        frames: s.frames,
        success: s.success,
    };
    Ok(TrialsFigures {
        trial_correct: trial(&ok),
        trial_wrong: trial(&wrong),
    })
}

/// A wrong execution for the reward check: the simulator's scripted "beside" mistake (the
/// demonstrator's grasp, carry and release, set down on the table beside the anchor cube),
/// recorded by the simulator's policy recorder like any other episode.
fn record_wrong_trial(
    cfg: &EnvConfig,
    seed: u64,
    rec: &RecordConfig,
    out: &Path,
) -> anyhow::Result<record::Summary> {
    let mut mistake = MistakePolicy::new(Mistake::Beside, TASK)?;
    let mut act = |env: &Env| mistake.action(env);
    let mut policy = Policy::new("mistake-beside", &mut act);
    Ok(record::record_policy(
        TASK,
        cfg,
        seed,
        rec,
        out,
        &mut policy,
        &|_, _| {},
    )?)
}

// The detector's evaluation on held-out simulated frames.

fn stage_eval(p: &Paths, dir: &Path) -> anyhow::Result<EvalFigures> {
    let detector = Detector::load(&p.detector)?;
    let dirs = [p.trial_ok.clone(), p.trial_wrong.clone()];
    let paths: Vec<&Path> = dirs.iter().map(PathBuf::as_path).collect();
    let set = eval::from_episodes(&detector, &paths)?;
    let report = set.evaluate()?;
    io::write_json(&dir.join("ap.json"), &report)?;
    set.write_results(&dir.join("detections.json"))?;
    let table = eval::format_table(&report);
    io::write_atomic(&dir.join("ap.txt"), table.as_bytes())?;
    print!("{table}");
    // Overlays of the demonstration's default view: what the later stages see.
    let demo = Recording::open(&p.demo)?;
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
        files.push(format!("{EVAL}/overlays/{name}"));
    }
    Ok(EvalFigures {
        images: report.images,
        table,
        overall_box_ap: report.overall.box_ap,
        overall_box_ap50: report.overall.box_ap50,
        overall_mask_ap: report.overall.mask_ap,
        overlays: files,
    })
}

// States and rewards.

fn stage_reward(p: &Paths, dir: &Path) -> anyhow::Result<RewardFigures> {
    let detector = Detector::load(&p.detector)?;
    let embedding = Embedding::load(&p.embedding)?;
    let demo = Recording::open(&p.demo)?;
    let trials = [
        ("correct", Recording::open(&p.trial_ok)?),
        ("wrong", Recording::open(&p.trial_wrong)?),
    ];
    let labels = embedding.config.labels.clone();
    let state_cfg = StateConfig::default();
    let reward_cfg = RewardConfig::default();
    // The method's perception only: the demonstration is camera-only.
    let perception = dreamitate_report::quickstart::PERCEPTION;
    let per = {
        let p = Detected(std::sync::Arc::new(detector.clone()));
        let states = |ep: &Recording| -> anyhow::Result<Vec<FrameState>> {
            Ok(states_of_episode(
                Some(&embedding),
                ep,
                0,
                &labels,
                &state_cfg,
                &p,
            )?)
        };
        let demo_states = states(&demo)?;
        io::write_json(
            &dir.join(format!("demo-states-{perception}.json")),
            &demo_states,
        )?;
        let mut curves = Vec::new();
        for (name, ep) in &trials {
            let steps = step_rewards(&reward_cfg, &labels, &demo_states, &states(ep)?)?;
            let values: Vec<f64> = steps.iter().map(|s| s.reward).collect();
            io::write_json(
                &dir.join(dreamitate_report::quickstart::reward_file(name)),
                &steps,
            )?;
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
        // The embedding crate's one definition: gap / √((σ_correct² + σ_wrong²)/2).
        let d = discrimination(&curves[0].1, &curves[1].1)?;
        let curve = |c: &dreamitate_embed::discriminate::CurveStats| RewardCurve {
            mean: c.mean,
            std: c.std,
            last: c.last,
        };
        tracing::info!(
            "  {perception}: mean reward correct {:.5}, wrong {:.5}, gap {:.5}, \
             discrimination {:.2}",
            d.correct.mean,
            d.wrong.mean,
            d.gap,
            d.score
        );
        PerceptionReward {
            correct: curve(&d.correct),
            wrong: curve(&d.wrong),
            gap: d.gap,
            discrimination: d.score,
            plot: format!("{REWARD}/reward-{perception}.png"),
            state_dims: demo_states.first().map_or(0, |s| s.state.vector().len()),
        }
    };
    Ok(RewardFigures { detector: per })
}

// Imitation with PILQR, perception in the loop.

/// Learns with the detector in the loop, the method's only perception, in the recordings' room.
fn stage_learn(
    p: &Paths,
    a: &QuickstartArgs,
    plan: &TaskPlan,
    dir: &Path,
) -> anyhow::Result<LearnFigures> {
    learn_with(
        p,
        a,
        plan,
        dir,
        dreamitate_imitate::run::PerceptionKind::Detector,
    )
}

fn learn_with(
    p: &Paths,
    a: &QuickstartArgs,
    plan: &TaskPlan,
    dir: &Path,
    perception: dreamitate_imitate::run::PerceptionKind,
) -> anyhow::Result<LearnFigures> {
    use dreamitate_imitate::agent::{Split, evaluate_split_rendered};
    use dreamitate_imitate::learn::{IterationRecord, learn};
    use dreamitate_imitate::run::{save_run, setup};
    let spec = learn_spec(p, a, plan, perception);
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
    let run_dir = dir.join(dreamitate_report::quickstart::RUN_DIR);
    save_run(&run_dir, &spec, &controller, &records)?;
    dreamitate_imitate::run::save_demonstration_track(&run_dir, &s.demo)?;
    // The test starts, disjoint from the training rollouts' and the validation starts.
    let rendered = evaluate_split_rendered(&s.agent, &controller, a.eval_starts, Split::Test)?;
    let (rollouts, frames): (Vec<_>, Vec<_>) = rendered.into_iter().unzip();
    let control_hz = Recording::open(&p.demo)?.meta().control_rate_hz;
    dreamitate_report::quickstart::write_rollouts(&run_dir, &frames, control_hz)?;
    let successes = rollouts
        .iter()
        .filter(|r| r.verdict.as_ref().is_some_and(|v| v.success))
        .count();
    io::write_json(
        &run_dir.join(dreamitate_report::quickstart::EVALUATION_FILE),
        &rollouts,
    )?;
    tracing::info!("  test starts: {successes}/{} succeeded", a.eval_starts);
    Ok(LearnFigures {
        iterations: a.iterations,
        samples: a.samples,
        starts: a.eval_starts,
        successes,
        success_rate: successes as f64 / a.eval_starts as f64,
        per_iteration: per_iteration.join("; "),
        perception,
    })
}

/// The learning run of the quickstart: the detector (or `perception`) in the loop, in the
/// recordings' room.
fn learn_spec(
    p: &Paths,
    a: &QuickstartArgs,
    plan: &TaskPlan,
    perception: dreamitate_imitate::run::PerceptionKind,
) -> dreamitate_imitate::run::RunSpec {
    use dreamitate_embed::track::Tracking;
    use dreamitate_imitate::agent::Starts;
    use dreamitate_imitate::learn::LearnConfig;
    use dreamitate_imitate::run::{RunSpec, tracker_for};
    RunSpec {
        task: TASK,
        demo: p.demo.clone(),
        view: 0,
        fused_views: Vec::new(),
        perception,
        detector: Some(p.detector.clone()),
        // φ is the detector's centroids alone (`experiment`'s ours-spatial), which measured
        // better than ours with the appearance entries on Block-on-Block, the quickstart's
        // task (the pipeline's artefacts, 10 seeds, 3 updates, both with carried tracking: 86 ± 21
        // against 68 ± 34 %): the appearance entries are the part of φ fifteen rollouts
        // predict worst. The embedding still gives the reward curves above.
        embedding: None,
        state: StateConfig {
            appearance: false,
            tracking: Tracking::Kalman(tracker_for(perception)),
            centroid: dreamitate_experiment::jobs::textured_centroid(
                plan.room().is_some(),
                perception,
            ),
            ..StateConfig::default()
        },
        start_radius: 0.10,
        starts: Starts::Random,
        learn: LearnConfig {
            iterations: a.iterations,
            samples: a.samples,
            seed: a.seed,
            ..LearnConfig::default()
        },
        options: Some(EnvConfig::default().options),
        appearance_components: None,
        scene: plan.room(),
        start_xy: p.start_xy.clone(),
        blob_colours: None,
    }
}

// ---------------------------------------------------------------------------------------------
// Report.

/// A figure as the report prints it: a fraction to four decimals, a whole number plainly,
/// a missing value (JSON's null: `None`, or a float that is not finite) as a dash, text as
/// itself, anything else as its JSON. Through the figure's JSON, which is how the report
/// printed figures when they were untyped, so report.md reads as it did.
fn fig<T: serde::Serialize>(v: &T) -> String {
    match serde_json::to_value(v).unwrap_or(serde_json::Value::Null) {
        serde_json::Value::Number(n) => match n.as_f64() {
            Some(f) if f.fract() != 0.0 => format!("{f:.4}"),
            _ => n.to_string(),
        },
        serde_json::Value::Null => "–".into(),
        serde_json::Value::String(s) => s,
        other => other.to_string(),
    }
}

/// The figures of stage `name` among `records` as its type, if it ran or was kept.
fn figures<F: serde::de::DeserializeOwned>(
    records: &[StageRecord],
    name: &str,
) -> anyhow::Result<Option<F>> {
    Ok(records
        .iter()
        .find(|s| s.name == name)
        .map(StageRecord::figures_as)
        .transpose()?)
}

fn render_report(
    a: &QuickstartArgs,
    records: &[StageRecord],
    total_s: f64,
) -> anyhow::Result<String> {
    use dreamitate_pipeline::figures::{
        BackgroundFigures, BankFigures, ClutterFigures, DemoFigures, DetectorFigures,
        EmbeddingFigures, RedreamFigures,
    };
    use std::fmt::Write;
    let mut r = String::new();
    let _ = writeln!(
        r,
        "# dreamitate quickstart: Block-on-Block (seed {}{})\n",
        a.seed,
        match a.scene {
            SceneStyle::Flat => "",
            SceneStyle::Textured => ", textured room",
        }
    );
    let (table, sum) = time_table(records, "from an earlier run (--resume)");
    let _ = writeln!(
        r,
        "## Time per stage\n\n{table}| **all stages** | **{sum:.1}** | this invocation's wall \
         time: {total_s:.1} s |\n"
    );
    // A detector resumed from a checkpoint spent more than this call's stage time: its
    // training over every session is what the target is about.
    let mut extra = Vec::new();
    for s in records
        .iter()
        .filter(|s| s.name == stage::DETECTOR || s.name == stage::FIRST_DETECTOR)
    {
        extra.push(s.figures_as::<DetectorFigures>()?.train_seconds - s.seconds);
    }
    let resumed_training = extra
        .into_iter()
        .reduce(|a, b| a + b.max(0.0))
        .filter(|extra| *extra > 1.0);
    let work = sum + resumed_training.unwrap_or(0.0);
    let _ = writeln!(
        r,
        "Target: the whole quickstart within 15 minutes; the stages took {:.1} min{} ({}).\n",
        work / 60.0,
        if resumed_training.is_some() {
            ", counting the detector's training over every session of its run"
        } else {
            ""
        },
        if work <= 900.0 { "met" } else { "NOT met" }
    );
    if let (Some(d), Some(b)) = (
        figures::<DemoFigures>(records, stage::DEMO)?,
        figures::<BackgroundFigures>(records, stage::BACKGROUND)?,
    ) {
        let _ = writeln!(
            r,
            "## 1. Episodes\n\nDemonstration: {} frames × {} views, success {}: `{}/`; \
             background: {} frames: `{}/`.\n",
            fig(&d.frames),
            fig(&d.views),
            fig(&d.success),
            stage::DEMO,
            fig(&b.frames),
            stage::BACKGROUND,
        );
    }
    if let Some(f) = figures::<BankFigures>(records, stage::BANK)? {
        let _ = writeln!(
            r,
            "## 2. Object bank (background subtraction)\n\n{} crops of {}, each object named \
             by a click on it: [which object got which name]({}/bank/naming.png).\n",
            fig(&f.crops),
            fig(&f.labels),
            stage::BANK,
        );
    }
    if let Some(f) = figures::<BankEvalFigures>(records, BANK_EVAL)? {
        let _ = writeln!(
            r,
            "Evaluation against the ground truth of the same background recorded separately: \
             mask IoU mean {}, min {} (per mask: `{BANK_EVAL}/iou.json`).\n",
            fig(&f.iou_mean),
            fig(&f.iou_min),
        );
    }
    if let Some(f) = figures::<ClutterFigures>(records, stage::CLUTTER)? {
        let _ = writeln!(
            r,
            "## 3. Clutter for dreaming, from the demonstration\n\nThe foreground the \
             first-round detector (`{}/`) does not explain as a task object, in {} frames ({} \
             skipped: a task object not found confidently): {} distractor crops ({} touching an \
             object, used as holders) and {} painted-out scene backgrounds; {} extra \
             demonstrations: `{}/`.\n",
            stage::FIRST_DETECTOR,
            fig(&f.frames),
            fig(&f.skipped_frames),
            fig(&f.distractors),
            fig(&f.holders),
            fig(&f.scenes),
            fig(&f.extra_demos),
            stage::CLUTTER,
        );
    }
    if let Some(f) = figures::<DetectorFigures>(records, stage::DETECTOR)? {
        let seconds = f.train_seconds;
        // The pace tells how this machine compares with the one the step budget was sized on.
        let pace = seconds / f.reached_steps as f64;
        let _ = writeln!(
            r,
            "## 4. Detector (images dreamed on the fly)\n\n{} steps on the bank alone, then {} \
             of {} steps with the clutter in {seconds:.1} s ({pace:.2} s a step), loss {} → {}: \
             `{}/model/`.\n",
            fig(&f.first_round_steps),
            fig(&f.steps),
            fig(&f.planned_steps),
            fig(&f.first_loss),
            fig(&f.last_loss),
            stage::DETECTOR,
        );
        if f.cut_short {
            let _ = writeln!(
                r,
                "**Cut short** by the {}-minute cap (`--detector-max-minutes`): the machine \
                 was slower than the step budget was sized for, so the model is the checkpoint \
                 at step {} and the figures below are not those of the full budget.\n",
                f.max_minutes.unwrap_or(f64::NAN),
                fig(&f.steps),
            );
        }
    }
    if let Some(f) = figures::<RedreamFigures>(records, stage::REDREAM)? {
        let _ = writeln!(
            r,
            "Re-dreaming on the demonstration: {} round(s), {} crops added; confident frames \
             of {} per label before {} and after {}: `{}/`.\n",
            fig(&f.rounds),
            fig(&f.crops),
            fig(&f.frames),
            fig(&f.confident_frames_before),
            fig(&f.confident_frames_after),
            stage::REDREAM,
        );
    }
    if let Some(f) = figures::<TrialsFigures>(records, TRIALS)? {
        let _ = writeln!(
            r,
            "## 5. Trials\n\nCorrect trial (seed {}): success {}; wrong trial (the cube set \
             down beside the other): success {}: `{TRIALS}/`.\n",
            a.seed + 1,
            fig(&f.trial_correct.success),
            fig(&f.trial_wrong.success),
        );
    }
    if let Some(f) = figures::<EvalFigures>(records, EVAL)? {
        let _ = writeln!(
            r,
            "## 6. Detector on held-out simulated frames\n\n{} frames of the two trials \
             (seed {}, 2 views each), never dreamed from.\n\n```\n{}```\n",
            fig(&f.images),
            a.seed + 1,
            f.table,
        );
        let links: Vec<String> = f
            .overlays
            .iter()
            .map(|p| format!("[{}]({p})", p.rsplit('/').next().unwrap_or(p)))
            .collect();
        let _ = writeln!(r, "Overlays on the demonstration: {}\n", links.join(", "));
    }
    if let Some(f) = figures::<EmbeddingFigures>(records, stage::EMBEDDING)? {
        let _ = writeln!(
            r,
            "## 7. Embedding (time-contrastive network on object tubes)\n\n{} steps, loss {} → \
             {}; time-order accuracy {} (training views), {} (held-out view {}): \
             `embedding/model/`.\n",
            fig(&f.steps),
            fig(&f.first_loss),
            fig(&f.final_loss),
            fig(&f.train_order_accuracy),
            fig(&f.heldout_order_accuracy),
            fig(&f.heldout_view),
        );
    }
    if let Some(f) = figures::<RewardFigures>(records, REWARD)? {
        let p = &f.detector;
        let _ = writeln!(
            r,
            "## 8. State and reward (Eq. 1)\n\nφ has {} values per frame. Mean reward per step \
             against the demonstration (and at the last step, where the placement shows):\n\n\
             | perception | correct | wrong | gap | discrimination | last step: correct | wrong \
             | plot |\n|---|---:|---:|---:|---:|---:|---:|---|",
            fig(&p.state_dims),
        );
        let _ = writeln!(
            r,
            "| {} | {} | {} | {} | {} | {} | {} | [png]({}) |",
            dreamitate_report::quickstart::PERCEPTION,
            fig(&p.correct.mean),
            fig(&p.wrong.mean),
            fig(&p.gap),
            fig(&p.discrimination),
            fig(&p.correct.last),
            fig(&p.wrong.last),
            p.plot,
        );
        let _ = writeln!(
            r,
            "\nWith the detector, the reward {} the correct execution from the wrong one.\n",
            if p.gap > 0.0 {
                "separates"
            } else {
                "does NOT separate"
            }
        );
    }
    if let Some(f) = figures::<LearnFigures>(records, LEARN)? {
        let _ = writeln!(
            r,
            "## 9. Imitation (PILQR, {} perception, 3D centroids: ours-spatial)\n\n{} iterations × {} \
             rollouts, a new start within 10 cm of the demonstration's for each; test starts: \
             **{} / {} succeeded** ({}). Per iteration (mean cost, successes): {}. Run: \
             `learn/run/`.\n",
            fig(&f.perception),
            fig(&f.iterations),
            fig(&f.samples),
            fig(&f.successes),
            fig(&f.starts),
            fig(&f.success_rate),
            f.per_iteration,
        );
    }
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::*;
    use dreamitate_pipeline::figures::{BankFigures, DetectorFigures};

    fn args() -> QuickstartArgs {
        QuickstartArgs {
            out: PathBuf::from("unused"),
            resume: true,
            seed: 3,
            detector_steps: 10,
            detector_max_minutes: 1.0,
            extra_demos: 0,
            redream_rounds: 0,
            embed_steps: 1,
            iterations: 1,
            samples: 1,
            eval_starts: 1,
            sensor: SensorModel::Ideal,
            scene: SceneStyle::Flat,
        }
    }

    /// The record of a stage that ran (or was kept: `skipped`) with `figures`.
    fn record(
        name: &str,
        seconds: f64,
        figures: impl serde::Serialize,
        skipped: bool,
    ) -> StageRecord {
        StageRecord {
            name: name.into(),
            seconds,
            figures: serde_json::to_value(figures).unwrap(),
            skipped,
        }
    }

    /// A second-round detector's figures.
    fn detector(steps: u64, reached: u64, cut_short: bool, train_seconds: f64) -> DetectorFigures {
        DetectorFigures {
            steps,
            planned_steps: 2400,
            reached_steps: reached,
            cut_short,
            max_minutes: Some(12.0),
            train_seconds,
            first_loss: 2.5,
            last_loss: 1.25,
            backgrounds: 1,
            first_round_steps: Some(800),
            first_round_seconds: Some(100.0),
            held_probability: Some(0.4),
            held_labels: Some(vec!["red_cube".into()]),
            holder_crops: Some(3),
        }
    }

    fn reward(gap: f64) -> RewardFigures {
        let curve = |mean| RewardCurve {
            mean,
            std: 1.0,
            last: mean,
        };
        RewardFigures {
            detector: PerceptionReward {
                correct: curve(-1.0),
                wrong: curve(-1.0 - gap),
                gap,
                discrimination: gap,
                plot: "reward/reward-detector.png".into(),
                state_dims: 67,
            },
        }
    }

    #[test]
    fn figures_print_whole_numbers_plain_and_missing_ones_as_a_dash() {
        assert_eq!(fig(&0.123456), "0.1235");
        assert_eq!(fig(&7u64), "7");
        // A whole float prints as JSON writes it, as report.md always did.
        assert_eq!(fig(&3.0f64), "3.0");
        assert_eq!(fig(&"x"), "x");
        assert_eq!(fig(&None::<f64>), "–");
        assert_eq!(fig(&f64::NAN), "–");
        assert_eq!(fig(&Some(true)), "true");
        assert_eq!(fig(&["a", "b"]), r#"["a","b"]"#);
    }

    #[test]
    fn report_names_resumed_stages_and_the_time_target() {
        let records = vec![
            record(
                stage::BANK,
                1.5,
                BankFigures {
                    crops: 8,
                    labels: vec!["a".into()],
                    overlay: "bank/bank/naming.png".into(),
                },
                true,
            ),
            record(
                BANK_EVAL,
                0.1,
                BankEvalFigures {
                    iou_mean: 0.97,
                    iou_min: 0.9,
                },
                true,
            ),
            record(
                stage::DETECTOR,
                721.0,
                detector(1650, 1690, true, 720.04),
                false,
            ),
            record(REWARD, 1000.0, reward(-1.0), false),
        ];
        let r = render_report(&args(), &records, 1001.5).unwrap();
        assert!(
            r.contains("| bank | 1.5 | from an earlier run (--resume) |"),
            "{r}"
        );
        assert!(r.contains(r#"8 crops of ["a"]"#), "{r}");
        assert!(r.contains("mean 0.97"));
        assert!(r.contains("NOT met"));
        assert!(r.contains("does NOT separate"));
        assert!(r.contains("| detector | -1.0 | 0.0 | -1.0 | -1.0 |"), "{r}");
        assert!(r.contains("seed 3"));
        assert!(
            r.contains(
                "800 steps on the bank alone, then 1650 of 2400 steps with the clutter in 720.0 \
                 s (0.43 s a step), loss 2.5000 → 1.2500"
            ),
            "{r}"
        );
        assert!(
            r.contains("**Cut short** by the 12-minute cap") && r.contains("at step 1650"),
            "{r}"
        );
    }

    #[test]
    fn a_detector_run_within_its_budget_is_not_called_cut_short() {
        let records = vec![record(
            stage::DETECTOR,
            500.0,
            detector(2400, 2400, false, 499.5),
            false,
        )];
        let r = render_report(&args(), &records, 500.0).unwrap();
        assert!(
            r.contains("then 2400 of 2400 steps with the clutter in 499.5 s (0.21 s a step)"),
            "{r}"
        );
        assert!(!r.contains("Cut short"), "{r}");
    }

    #[test]
    fn a_resumed_detector_counts_its_earlier_sessions_against_the_target() {
        let records = vec![record(
            stage::DETECTOR,
            329.0,
            detector(2400, 2400, false, 1049.0),
            false,
        )];
        let r = render_report(&args(), &records, 329.0).unwrap();
        assert!(
            r.contains("took 17.5 min, counting the detector's training over every session")
                && r.contains("(NOT met)"),
            "{r}"
        );
    }

    #[test]
    fn figures_of_another_shape_are_an_error_that_names_the_stage() {
        let records = vec![StageRecord {
            name: REWARD.into(),
            seconds: 1.0,
            figures: serde_json::json!({"detector": {"gap": 1.0}}),
            skipped: true,
        }];
        let e = render_report(&args(), &records, 1.0)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("stage reward: its figures do not read") && e.contains("missing field"),
            "{e}"
        );
    }

    /// A fresh folder for a settings test.
    fn settings_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("qs-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_resume_with_other_settings_is_refused_by_name() {
        let dir = settings_dir("settings");
        let a = QuickstartArgs {
            out: dir.clone(),
            ..args()
        };
        check_settings(&a).unwrap();
        // The file of the build before the version field, keys in the same order, and the
        // version.
        let text = std::fs::read_to_string(dir.join(SETTINGS)).unwrap();
        let mut old = v1(Some("ideal"));
        old["version"] = Settings::VERSION.into();
        assert_eq!(text, serde_json::to_string_pretty(&old).unwrap());
        // The same settings, and another time cap, resume.
        check_settings(&QuickstartArgs {
            detector_max_minutes: 30.0,
            ..QuickstartArgs {
                out: dir.clone(),
                ..args()
            }
        })
        .unwrap();
        let other = QuickstartArgs {
            seed: 4,
            detector_steps: 20,
            ..QuickstartArgs {
                out: dir.clone(),
                ..args()
            }
        };
        let e = check_settings(&other).unwrap_err().to_string();
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(e.contains("--seed 4 (the folder's: 3)"), "{e}");
        assert!(e.contains("--detector-steps 20 (the folder's: 10)"), "{e}");
        assert!(!e.contains("--iterations"), "{e}");
        assert!(!e.contains("version"), "{e}");
    }

    /// Version 1 as the builds before the version field wrote it, with or without `sensor`.
    fn v1(sensor: Option<&str>) -> serde_json::Value {
        let mut v = serde_json::json!({
            "detector-steps": 10, "embed-steps": 1, "eval-starts": 1, "extra-demos": 0,
            "iterations": 1, "redream-rounds": 0, "samples": 1, "seed": 3,
        });
        if let Some(s) = sensor {
            v["sensor"] = s.into();
        }
        v
    }

    #[test]
    fn a_folder_from_before_the_sensor_setting_resumes_as_ideal_only() {
        let dir = settings_dir("sensor");
        let a = QuickstartArgs {
            out: dir.clone(),
            ..args()
        };
        io::write_json(&dir.join(SETTINGS), &v1(None)).unwrap();
        check_settings(&a).unwrap();
        let e = check_settings(&QuickstartArgs {
            sensor: SensorModel::RealSense,
            ..QuickstartArgs {
                out: dir.clone(),
                ..args()
            }
        })
        .unwrap_err()
        .to_string();
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(
            e.contains(r#"--sensor "realsense" (the folder's: "ideal")"#),
            "{e}"
        );
    }

    #[test]
    fn settings_of_every_version_migrate_and_an_unknown_one_is_refused() {
        let dir = settings_dir("versions");
        let path = dir.join(SETTINGS);
        let now = Settings::of(&QuickstartArgs {
            sensor: SensorModel::Kinect,
            ..args()
        });
        // The build before the version field, with the sensor.
        io::write_json(&path, &v1(Some("kinect"))).unwrap();
        assert_eq!(Settings::read(&path).unwrap(), now);
        io::write_json(&path, &now).unwrap();
        assert_eq!(Settings::read(&path).unwrap(), now);
        let mut newer = serde_json::to_value(&now).unwrap();
        newer["version"] = 3.into();
        io::write_json(&path, &newer).unwrap();
        let e = Settings::read(&path).unwrap_err().to_string();
        assert!(
            e.contains("settings version 3") && e.contains("1 to 2"),
            "{e}"
        );
        let mut unknown = v1(None);
        unknown["camera"] = "x".into();
        io::write_json(&path, &unknown).unwrap();
        let e = Settings::read(&path).unwrap_err().to_string();
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(e.contains("unknown field `camera`"), "{e}");
    }

    /// A textured quickstart keeps its scene in its settings (a flat one writes the file of
    /// the builds before the setting), records its trials in the demonstration's room (the
    /// table photograph and light of the demonstration's seed, not the trials' own) and
    /// learns in that room; a flat one's learning run names no room, as before.
    #[test]
    fn a_textured_quickstart_records_its_trials_and_learns_in_the_demonstrations_room() {
        use dreamitate_imitate::run::{PerceptionKind, Room, scene_of};
        use dreamitate_sim::world::TABLE_ID;
        let dir = settings_dir("room");
        let textured = QuickstartArgs {
            out: dir.clone(),
            scene: SceneStyle::Textured,
            ..args()
        };
        check_settings(&textured).unwrap();
        let kept: serde_json::Value = io::read_json(&dir.join(SETTINGS)).unwrap();
        assert_eq!(kept["scene"], "textured");
        let e = check_settings(&QuickstartArgs {
            out: dir.clone(),
            ..args()
        })
        .unwrap_err()
        .to_string();
        assert!(
            e.contains(r#"--scene "flat" (the folder's: "textured")"#),
            "{e}"
        );
        let mut plan = TaskPlan::for_task(TASK, textured.seed).unwrap();
        plan.scene = textured.scene;
        let paths = Paths {
            demo: dir.join("demo"),
            start_xy: None,
            detector: dir.join("detector"),
            embedding: dir.join("embedding"),
            trial_ok: dir.join("correct"),
            trial_wrong: dir.join("wrong"),
        };
        stage_trials(&paths, &plan).unwrap();
        // The demonstration's room: a recording of its seed in the textured scene.
        let rec = RecordConfig {
            scene: SceneStyle::Textured,
            ..RecordConfig::default()
        };
        let env = EnvConfig::default();
        record::record_demo(TASK, &env, plan.seed, &rec, &paths.demo, &|_, _| {}).unwrap();
        let demo = Episode::open(&paths.demo).unwrap();
        let (demo_rgb, demo_mask) = (demo.frame(0, 0).unwrap(), demo.instance(0, 0).unwrap());
        let demo_mask = demo_mask.unwrap();
        for trial in [&paths.trial_ok, &paths.trial_wrong] {
            let ep = Episode::open(trial).unwrap();
            assert_eq!(ep.meta().seed, Some(plan.seed + 1));
            assert_eq!(scene_of(&ep), (SceneStyle::Textured, plan.seed));
            let (rgb, mask) = (ep.frame(0, 0).unwrap(), ep.instance(0, 0).unwrap().unwrap());
            let (mut both, mut same) = (0usize, 0usize);
            for y in 0..rgb.height() {
                for x in 0..rgb.width() {
                    if mask.get(x, y) == TABLE_ID && demo_mask.get(x, y) == TABLE_ID {
                        both += 1;
                        same += usize::from(
                            rgb.rgb().get_pixel(x, y) == demo_rgb.rgb().get_pixel(x, y),
                        );
                    }
                }
            }
            assert!(
                both > 1000 && same as f64 > 0.99 * both as f64,
                "{same} of {both}"
            );
        }
        let spec = learn_spec(&paths, &textured, &plan, PerceptionKind::Detector);
        let room = Room {
            style: SceneStyle::Textured,
            seed: plan.seed,
        };
        assert_eq!(spec.scene, Some(room));
        // The detector's boxes are brought in to the mask in the textured room only.
        assert!(spec.state.centroid.open_side_margin_m.is_some());
        plan.scene = SceneStyle::Flat;
        let flat = learn_spec(&paths, &args(), &plan, PerceptionKind::Detector);
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(flat.scene, None);
        assert_eq!(flat.state.centroid.open_side_margin_m, None);
    }

    #[test]
    fn a_nonempty_output_folder_needs_resume() {
        let dir = std::env::temp_dir().join(format!("qs-test-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("demo")).unwrap();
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

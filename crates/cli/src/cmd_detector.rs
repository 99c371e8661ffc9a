//! `dreamitate detector`: train on dreamed data, evaluate against ground truth, run on an
//! episode, refine by re-dreaming.

use anyhow::{Context, bail};
use clap::Subcommand;
use dreamitate_core::{Episode, io};
use dreamitate_detect::eval::{self, EvalSet};
use dreamitate_detect::refine::{RefineConfig, refine};
use dreamitate_detect::{
    Budget, DatasetSource, Detector, DreamSource, MaskLoss, ModelConfig, Start, TrainConfig,
    Trainer, overlay, store, train,
};
use dreamitate_dream::{Dataset, DreamConfig, Dreamer, ObjectBank, load_backgrounds};
use dreamitate_sim::tasks::TaskKind;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

#[derive(Debug, Subcommand)]
pub enum DetectorCommand {
    /// Train a detector on dreamed images (dreamed on the fly by default, or a dataset); with
    /// --demo, in the pipeline's two rounds with the demonstration's clutter.
    ///
    /// Without --demo the dreamed images show the bank's objects over the empty scene alone,
    /// so the detector never sees an arm, a hand or clutter and takes them for objects in a
    /// demonstration; --demo teaches it, from the demonstration's own pixels, what is not an
    /// object.
    ///
    /// Example: dreamitate detector train --bank runs/bank --backgrounds runs/bg
    /// --demo runs/demo --steps 2400 --out runs/det (the detector: runs/det/detector/model)
    Train(TrainArgs),
    /// Box and mask AP per label against the episodes' ground truth (prints a table).
    ///
    /// Example: dreamitate detector eval --model runs/det --episodes runs/demo1 runs/demo2
    Eval(EvalArgs),
    /// Detect the task's objects in every frame of an episode (COCO results JSON).
    ///
    /// Example: dreamitate detector run --model runs/det --episode runs/demo --out dets.json
    /// --overlay runs/overlay
    Run(RunArgs),
    /// Re-dreaming: where an object is lost, crop it from its last confident frame, add the
    /// crop to the bank, dream, fine-tune, and repeat.
    ///
    /// Example: dreamitate detector refine --model runs/det --episode runs/demo --bank runs/bank
    /// --backgrounds runs/bg --out runs/det2
    Refine(RefineArgs),
    /// Re-dreaming measured out of sample: the pipeline's re-dreaming loop on a demonstration
    /// and a control fine-tuned the same steps from the same weights, with the same seeds and
    /// dreaming but without the new crops; the base, re-dreamed and control detectors are
    /// evaluated on held-out episodes with ground truth (recall at the loop's threshold, box and
    /// mask AP50, amodal IoU by hidden fraction). Writes both models, a JSON report and a table.
    ///
    /// Example: dreamitate detector redream-check --task block-in-bowl --model runs/det
    /// --demo runs/demo --bank runs/clutter/bank --backgrounds runs/bg runs/clutter/scenes
    /// --held-out runs/eval1 runs/eval2 --out runs/check
    RedreamCheck(RedreamCheckArgs),
}

/// Where dreamed images come from and how they look.
#[derive(Debug, clap::Args)]
pub struct DreamArgs {
    /// Object bank directory (its labels, in order, are the detector's labels).
    #[arg(long)]
    bank: PathBuf,
    /// Backgrounds to dream on: episode directories, PNG folders or PNG files (one or more,
    /// or the option repeated).
    #[arg(long, num_args = 1..)]
    backgrounds: Vec<PathBuf>,
    /// Frames taken from background episodes (default: frame 0, the empty scene).
    #[arg(long, value_delimiter = ',', default_value = "0")]
    background_frames: Vec<usize>,
    /// Camera view taken from background episodes.
    #[arg(long, default_value_t = 0)]
    background_view: usize,
    /// TOML file overriding the dreaming ranges (see `dreamitate dream`).
    #[arg(long)]
    dream_config: Option<PathBuf>,
}

impl DreamArgs {
    fn load(&self) -> anyhow::Result<(ObjectBank, Vec<dreamitate_core::Frame>, DreamConfig)> {
        let bank = ObjectBank::load(&self.bank)?;
        if self.backgrounds.is_empty() {
            bail!("--backgrounds is needed to dream images");
        }
        let backgrounds = load_backgrounds(
            &self.backgrounds,
            &self.background_frames,
            self.background_view,
            true,
        )?;
        let config = match &self.dream_config {
            Some(p) => DreamConfig::load(p)?,
            None => DreamConfig::default(),
        };
        Ok((bank, backgrounds, config))
    }
}

/// Optimisation settings shared by `train` and `refine`.
#[derive(Debug, clap::Args)]
pub struct OptimArgs {
    /// Images per step.
    #[arg(long, default_value_t = 12)]
    batch: usize,
    /// Peak learning rate (AdamW, warm-up then cosine decay).
    #[arg(long, default_value_t = 4e-3)]
    lr: f64,
    /// Write a checkpoint every N steps.
    #[arg(long, default_value_t = 250)]
    checkpoint_every: u64,
    /// Seed of weights, dreaming and augmentation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// How the mask head is taught (default: the library's, per-object).
    #[arg(long, value_enum)]
    mask_loss: Option<MaskLossArg>,
    /// Most black-out patches per training image (default: the library's augmentation).
    #[arg(long)]
    black_outs: Option<u32>,
    /// What runs the training steps: `engine`, the CPU training engine (fastest on CPU
    /// cores), or `burn`, burn's autodiff on the burn network, on the GPU in a build with
    /// `--features cuda` and on the CPU backend otherwise. Both write the same model files;
    /// a resumed run keeps the trainer it started with.
    #[arg(long, value_enum, default_value_t = TrainerArg::Engine)]
    trainer: TrainerArg,
}

/// [`Trainer`] on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum TrainerArg {
    /// The CPU training engine.
    Engine,
    /// Burn's autodiff, on the GPU with `--features cuda`.
    Burn,
}

/// [`MaskLoss`] on the command line.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum MaskLossArg {
    /// Cross-entropy and Dice over the whole image, absent labels included.
    WholeImage,
    /// Cross-entropy and Dice inside each object's box region, averaged over objects.
    PerObject,
}

impl OptimArgs {
    fn config(&self, budget: Budget) -> TrainConfig {
        let defaults = TrainConfig::default();
        let mut augment = defaults.augment.clone();
        if let Some(n) = self.black_outs {
            augment.black_outs = n;
        }
        TrainConfig {
            budget,
            batch_size: self.batch,
            learning_rate: self.lr,
            checkpoint_every: self.checkpoint_every,
            seed: self.seed,
            augment,
            mask_loss: match self.mask_loss {
                Some(MaskLossArg::WholeImage) => MaskLoss::WholeImage,
                Some(MaskLossArg::PerObject) => MaskLoss::PerObject,
                None => defaults.mask_loss,
            },
            trainer: match self.trainer {
                TrainerArg::Engine => Trainer::Engine,
                TrainerArg::Burn => Trainer::Burn,
            },
            ..defaults
        }
    }
}

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    #[command(flatten)]
    dream: DreamArgs,
    /// Train on this dreamed COCO dataset instead of dreaming on the fly.
    #[arg(long)]
    data: Option<PathBuf>,
    /// Model directory to write (config.json, model.safetensors, training state); an
    /// existing one is refused unless --resume or --overwrite, and a second training to it
    /// fails while the first runs.
    #[arg(long)]
    out: PathBuf,
    /// Start a new training over an existing model at --out (it is replaced at the first
    /// checkpoint).
    #[arg(long, visible_alias = "force", conflicts_with = "resume")]
    overwrite: bool,
    /// Budget in wall-clock minutes.
    #[arg(long, conflicts_with = "steps")]
    minutes: Option<f64>,
    /// Budget in optimizer steps (default 2000; with --demo, both rounds together, default
    /// 2400 as the pipeline's, a third of them in the first round).
    #[arg(long)]
    steps: Option<u64>,
    /// Train as the pipeline's detector stages do, from this demonstration (read without
    /// ground truth: a camera-only recording is enough; its view 0 must be the background
    /// episode's camera): a first round on the bank alone over the empty scene; then, in each
    /// demonstration frame where that detector finds every task object, the foreground it does
    /// not explain (the arm or hand, other objects) is cut into the bank as unlabelled
    /// distractors and the frame with the objects painted out becomes a background; a second
    /// round, fine-tuned from the first, dreams with them and the recipe's held objects.
    /// --backgrounds is then the one background episode (`sim background`: the empty scene,
    /// then the objects apart in its last 4 frames) and --out a folder:
    /// OUT/detector/model is the detector, OUT/detector-bank/model the first round's,
    /// OUT/clutter/bank the bank with the distractors and OUT/clutter/scenes the backgrounds
    /// (what `detector redream-check` takes).
    #[arg(long, conflicts_with_all = [
        "data", "minutes", "resume", "width", "height", "depth", "head_stride", "mask_stride",
        "dream_config", "background_frames", "background_view", "batch", "lr",
        "checkpoint_every", "mask_loss", "black_outs", "trainer",
    ])]
    demo: Option<PathBuf>,
    /// With --demo: the task whose recipe gives the second round's dreaming (the carried
    /// objects and what holds them). Default: the demonstration's task.
    #[arg(long, requires = "demo")]
    task: Option<TaskKind>,
    /// Continue the interrupted run in --out exactly where its last checkpoint left it.
    #[arg(long)]
    resume: bool,
    /// Network input width, a multiple of 8 up to 2048 (default: the backgrounds' width,
    /// rounded down to a multiple of 8).
    #[arg(long)]
    width: Option<u32>,
    /// Network input height, a multiple of 8 up to 2048 (default: the backgrounds' height,
    /// rounded down to a multiple of 8).
    #[arg(long)]
    height: Option<u32>,
    /// Feed depth to the network as a fourth channel (`--depth` or `--depth true|false`;
    /// default: the library's).
    #[arg(long, num_args = 0..=1, default_missing_value = "true")]
    depth: Option<bool>,
    /// Stride of the centre and box heads: 4 or 2 (finer boxes for small objects, read from
    /// the mask's stride-2 features). Default: the library's.
    #[arg(long)]
    head_stride: Option<usize>,
    /// Stride of the mask: 1 (full resolution, sub-pixel convolution) or 2. Default: the
    /// library's.
    #[arg(long)]
    mask_stride: Option<usize>,
    #[command(flatten)]
    optim: OptimArgs,
}

fn train_cmd(a: TrainArgs) -> anyhow::Result<()> {
    if a.out.exists() && !a.resume && !a.overwrite {
        bail!(
            "{} already exists (pass --resume to continue its training, or --overwrite to \
             replace it)",
            a.out.display()
        );
    }
    if a.resume
        && let store::Completion::Trained { steps } = store::completion(&a.out)?
    {
        println!(
            "model {}: its training is finished ({steps} steps); nothing to resume",
            a.out.display()
        );
        return Ok(());
    }
    for (flag, v) in [("--width", a.width), ("--height", a.height)] {
        if let Some(v) = v.filter(|v| !v.is_multiple_of(8)) {
            bail!(
                "{flag} {v} is not a multiple of 8 (the network's stride); try {}",
                v / 8 * 8
            );
        }
    }
    let mut inputs = vec![a.dream.bank.as_path()];
    inputs.extend(a.dream.backgrounds.iter().map(PathBuf::as_path));
    inputs.extend(a.data.as_deref());
    inputs.extend(a.demo.as_deref());
    io::check_output_apart(&a.out, &inputs)?;
    if let Some(demo) = &a.demo {
        return train_rounds(&a, demo);
    }
    let budget = match (a.minutes, a.steps) {
        (Some(m), _) => Budget::Minutes(m),
        (None, Some(s)) => Budget::Steps(s),
        (None, None) => Budget::Steps(2000),
    };
    let cfg = a.optim.config(budget);
    let bar = crate::progress::TrainingBar::new("training");
    let mut on_step = |p: &dreamitate_detect::Progress| {
        bar.step(p.step, p.total_steps, f64::from(p.loss));
        ControlFlow::Continue(())
    };
    let start = if a.resume {
        Start::Resume
    } else {
        Start::Fresh
    };
    let report = if let Some(data) = &a.data {
        let dataset = Dataset::open(data)?;
        let first = dataset.get(0)?;
        let (w, h) = (first.frame.width(), first.frame.height());
        let source = DatasetSource::new(dataset, a.optim.seed)?;
        let model = model_config(&a, source_labels(&source), w, h);
        train(&source, model, cfg, &a.out, start, &mut on_step)?
    } else {
        let (bank, backgrounds, dream) = a.dream.load()?;
        let (w, h) = (backgrounds[0].width(), backgrounds[0].height());
        let dreamer = Dreamer::new(bank, backgrounds, dream, a.optim.seed)?;
        if dreamer.config().held_probability > 0.0 && dreamer.holder_count() == 0 {
            tracing::warn!(
                "the bank has no distractor named {}: no held objects are dreamed",
                dreamer.config().holders.join(" or ")
            );
        }
        let source = DreamSource::new(dreamer);
        let model = model_config(&a, source_labels(&source), w, h);
        train(&source, model, cfg, &a.out, start, &mut on_step)?
    };
    bar.finish();
    println!(
        "model {}: {} steps in {:.1} min, loss {:.3} -> {:.3}",
        a.out.display(),
        report.steps,
        report.elapsed_s / 60.0,
        report.first_loss,
        report.last_loss
    );
    Ok(())
}

/// `detector train --demo`: the pipeline's detector rounds
/// ([`dreamitate_pipeline::artefacts::detector_rounds`], the one implementation the pipeline's
/// stages and the Python module call) on a user's recordings, into a folder that appears when
/// complete. No re-dreaming, no extra demonstrations and no time cap: the pipeline's defaults,
/// so that the same inputs, steps and seed give the pipeline's detector.
fn train_rounds(a: &TrainArgs, demo_dir: &Path) -> anyhow::Result<()> {
    use dreamitate_pipeline::artefacts::{self, DetectorInputs};
    use dreamitate_pipeline::plan::DETECTOR_STEPS;
    use dreamitate_pipeline::{Stages, TaskPlan};
    let [background_dir] = a.dream.backgrounds.as_slice() else {
        bail!(
            "with --demo, --backgrounds takes one background episode (the empty scene, then \
             the objects apart), not {}",
            a.dream.backgrounds.len()
        );
    };
    let demo = dreamitate_core::Recording::open(demo_dir)
        .with_context(|| format!("opening the demonstration {}", demo_dir.display()))?;
    let background = dreamitate_core::Recording::open(background_dir).with_context(|| {
        format!(
            "opening the background episode {}",
            background_dir.display()
        )
    })?;
    // Checked before any training: the bank is read again by the rounds.
    let bank = ObjectBank::load(&a.dream.bank)?;
    let what = format!("bank {}", a.dream.bank.display());
    crate::cmd_bank::has_demo_labels(&demo, &what, bank.labels())?;
    let mut plan = TaskPlan::for_task(crate::cmd_bank::task_of(&demo, a.task)?, 0)?;
    plan.detector_seed = a.optim.seed;
    plan.set_detector_steps(a.steps.unwrap_or(DETECTOR_STEPS))?;
    plan.detector_max_minutes = None;
    let staged = io::StagedDir::create(&a.out, io::Existing::replace_if(a.overwrite))?;
    let bars = crate::progress::Bars::default();
    let mut stages = Stages::with_progress(staged.path(), &bars);
    let rounds = artefacts::detector_rounds(
        &mut stages,
        &plan,
        &DetectorInputs {
            demo: &demo,
            background: &background,
            bank: &a.dream.bank,
            stop: None,
        },
    )?;
    // The detector's folder once the staging folder is --out.
    let model = rounds
        .model()
        .strip_prefix(staged.path())
        .map(|rel| a.out.join(rel))
        .with_context(|| format!("{} is outside --out", rounds.model().display()))?;
    staged.commit()?;
    let (first, cut, second) = (
        &rounds.first_figures,
        &rounds.clutter_figures,
        &rounds.second_figures,
    );
    println!(
        "first round (bank alone): {} steps in {:.1} min",
        first.steps,
        first.train_seconds / 60.0
    );
    println!(
        "clutter: {} distractor crops ({} holding an object), {} scenes from {} frames; {} \
         frames skipped (a task object not found)",
        cut.distractors,
        cut.holders,
        cut.scenes,
        cut.frames + cut.skipped_frames,
        cut.skipped_frames
    );
    if cut.scenes == 0 {
        tracing::warn!(
            "the first round found the task objects in no demonstration frame: the second \
             round had no clutter to learn from (give more --steps)"
        );
    }
    println!(
        "model {}: second round {} steps in {:.1} min, loss {:.3} -> {:.3}",
        model.display(),
        second.steps,
        second.train_seconds / 60.0,
        second.first_loss,
        second.last_loss
    );
    Ok(())
}

fn source_labels(s: &dyn dreamitate_detect::SampleSource) -> Vec<String> {
    s.labels().to_vec()
}

/// The network for the run: the input size rounded down to a multiple of 8 (the network's
/// total stride), frames are resized to it.
fn model_config(a: &TrainArgs, labels: Vec<String>, w: u32, h: u32) -> ModelConfig {
    let (w, h) = ModelConfig::stride_size(a.width.unwrap_or(w), a.height.unwrap_or(h));
    let mut m = ModelConfig::new(labels, w, h);
    if let Some(depth) = a.depth {
        m.use_depth = depth;
    }
    if let Some(stride) = a.head_stride {
        m = m.with_head_stride(stride);
    }
    if let Some(stride) = a.mask_stride {
        m = m.with_mask_stride(stride);
    }
    m
}

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Model directory.
    #[arg(long)]
    model: PathBuf,
    /// Episodes with ground truth (instance images).
    #[arg(long, num_args = 1.., required = true)]
    episodes: Vec<PathBuf>,
    /// Write the report as JSON here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write the detections as COCO results JSON here.
    #[arg(long)]
    results: Option<PathBuf>,
    /// Write a page of the evaluation into this folder (report.html: AP per class, precision-
    /// recall curves, the frames with misses and false positives marked, worst first; and
    /// report.md); `dreamitate view DIR` finds it.
    #[arg(long, value_name = "DIR")]
    report: Option<PathBuf>,
    /// Replace existing --out and --results files (and an earlier --report page).
    #[arg(long, visible_alias = "force")]
    overwrite: bool,
    /// Accept a model whose training stopped before its last step.
    #[arg(long)]
    allow_incomplete: bool,
}

/// Loads `--model`: a model whose training stopped early only with --allow-incomplete.
fn load_model(dir: &Path, allow_incomplete: bool) -> anyhow::Result<Detector> {
    Ok(if allow_incomplete {
        Detector::load(dir)?
    } else {
        Detector::load_finished(dir)?
    })
}

/// Claims a JSON output file of `detector run`/`eval` before the work starts: refused if it
/// lies on one of the command's `inputs`, exists (without --overwrite), or is being written.
fn claim_output(path: &Path, inputs: &[&Path], overwrite: bool) -> anyhow::Result<io::OutputLock> {
    io::check_output_apart(path, inputs)?;
    Ok(io::OutputLock::acquire(
        path,
        io::Existing::replace_if(overwrite),
    )?)
}

fn write_json_output(lock: &io::OutputLock, value: &impl serde::Serialize) -> anyhow::Result<()> {
    lock.write_file(&serde_json::to_vec_pretty(value)?)?;
    Ok(())
}

fn eval_cmd(a: EvalArgs) -> anyhow::Result<()> {
    let mut inputs: Vec<&Path> = a.episodes.iter().map(PathBuf::as_path).collect();
    inputs.push(&a.model);
    let out = a
        .out
        .as_deref()
        .map(|p| claim_output(p, &inputs, a.overwrite))
        .transpose()?;
    let results = a
        .results
        .as_deref()
        .map(|p| claim_output(p, &inputs, a.overwrite))
        .transpose()?;
    if let Some(dir) = &a.report {
        io::check_output_apart(dir, &inputs)?;
        if dir.join(dreamitate_report::PAGE).exists() && !a.overwrite {
            anyhow::bail!(
                "{} already holds a report page: give --overwrite to replace it",
                dir.display()
            );
        }
    }
    let detector = load_model(&a.model, a.allow_incomplete)?;
    let dirs: Vec<&Path> = a.episodes.iter().map(PathBuf::as_path).collect();
    let set = eval::from_episodes(&detector, &dirs)?;
    let report = set.evaluate()?;
    println!("{} frames", report.images);
    print!("{}", eval::format_table(&report));
    if let Some(lock) = &out {
        write_json_output(lock, &report)?;
    }
    if let Some(lock) = &results {
        write_json_output(lock, &set.coco_results_json()?)?;
    }
    if let Some(dir) = &a.report {
        let page = dreamitate_report::detector::write(dir, &a.model, &dirs, &set, &report)?;
        println!("{}", page.display());
    }
    Ok(())
}

#[derive(Debug, clap::Args)]
pub struct RunArgs {
    #[arg(long)]
    model: PathBuf,
    #[arg(long)]
    episode: PathBuf,
    /// COCO results JSON (image id = frame index + 1 of the view); never inside --episode
    /// or --model.
    #[arg(long)]
    out: PathBuf,
    /// Camera view.
    #[arg(long, default_value_t = 0)]
    view: usize,
    /// Folder for overlay PNGs (boxes, masks, labels, scores); it appears when complete.
    #[arg(long)]
    overlay: Option<PathBuf>,
    /// Replace an existing --out file and --overlay folder.
    #[arg(long, visible_alias = "force")]
    overwrite: bool,
    /// Accept a model whose training stopped before its last step.
    #[arg(long)]
    allow_incomplete: bool,
    /// Up to this many detections per label and frame: the strongest peak and then the next
    /// local maxima of the label's heat map outside the boxes already taken (where else the
    /// detector sees that label). 1 is what every pipeline stage reads.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=16))]
    candidates: u32,
}

fn run_cmd(a: RunArgs) -> anyhow::Result<()> {
    let inputs = [a.model.as_path(), a.episode.as_path()];
    let out = claim_output(&a.out, &inputs, a.overwrite)?;
    let overlay = match &a.overlay {
        Some(dir) => {
            io::check_output_apart(dir, &inputs)?;
            Some(io::StagedDir::create(
                dir,
                io::Existing::replace_if(a.overwrite),
            )?)
        }
        None => None,
    };
    let detector = load_model(&a.model, a.allow_incomplete)?;
    let ep = Episode::open(&a.episode)?;
    let labels = detector.labels().to_vec();
    let task_labels: Vec<String> = if ep.meta().labels.is_empty() {
        labels.clone()
    } else {
        ep.meta().labels.clone()
    };
    let mut set = EvalSet {
        labels: labels.clone(),
        ..Default::default()
    };
    let bar = crate::progress::bar(ep.num_frames() as u64, "detecting");
    for i in 0..ep.num_frames() {
        let frame = ep.frame(a.view, i)?;
        let mut dets = if a.candidates > 1 {
            detector.candidates(&frame, a.candidates as usize).concat()
        } else {
            detector.detect(&frame)
        };
        // A detector over several tasks' objects reports only this episode's task labels.
        dets.retain(|d| task_labels.contains(&d.label));
        if let Some(dir) = &overlay {
            let img = overlay::draw(frame.rgb(), &dets, &labels);
            io::write_rgb_png(&dir.path().join(format!("{i:06}.png")), &img)?;
        }
        set.images.push((frame.width(), frame.height()));
        set.detections.push(dets);
        bar.inc(1);
    }
    bar.finish_and_clear();
    write_json_output(&out, &set.coco_results_json()?)?;
    if let Some(dir) = overlay {
        dir.commit()?;
    }
    for label in labels.iter().filter(|l| task_labels.contains(l)) {
        let confident = set
            .detections
            .iter()
            .filter(|d| d.iter().any(|x| &x.label == label && x.score >= 0.5))
            .count();
        println!(
            "{label}: score >= 0.5 in {confident} of {} frames",
            set.images.len()
        );
    }
    Ok(())
}

#[derive(Debug, clap::Args)]
pub struct RefineArgs {
    #[arg(long)]
    model: PathBuf,
    /// The demonstration to cover.
    #[arg(long)]
    episode: PathBuf,
    #[command(flatten)]
    dream: DreamArgs,
    /// Refined model directory (the grown bank goes to OUT/bank).
    #[arg(long)]
    out: PathBuf,
    /// Score below which an object counts as lost.
    #[arg(long, default_value_t = 0.5)]
    threshold: f32,
    /// Most rounds.
    #[arg(long, default_value_t = 3)]
    rounds: usize,
    /// Fine-tuning steps per round.
    #[arg(long, default_value_t = 300)]
    steps: u64,
    /// Camera view of the episode.
    #[arg(long, default_value_t = 0)]
    view: usize,
    /// Write the report (coverage per round) as JSON here.
    #[arg(long)]
    report: Option<PathBuf>,
    #[command(flatten)]
    optim: OptimArgs,
}

fn refine_cmd(a: RefineArgs) -> anyhow::Result<()> {
    let (bank, backgrounds, dream) = a.dream.load()?;
    let mut train = a.optim.config(Budget::Steps(a.steps));
    train.warmup_steps = 20;
    train.learning_rate = a.optim.lr / 4.0;
    let config = RefineConfig {
        threshold: a.threshold,
        rounds: a.rounds,
        crops_per_label: 2,
        view: a.view,
        train,
        dream,
        seed: a.optim.seed,
    };
    let bar = crate::progress::bar(a.steps, "refining");
    // The loop reads the recording alone; an episode's ground truth, where it has one, only
    // adds recall to the report.
    let episode = dreamitate_core::Episode::open(&a.episode)?;
    let report = refine(
        &a.model,
        &episode.recording(),
        Some(&episode),
        bank,
        backgrounds,
        &config,
        &a.out,
        &mut |round, p| {
            bar.set_position(p.step);
            bar.set_message(format!("r{} loss {:.3}", round + 1, p.loss));
        },
    )
    .context("re-dreaming failed")?;
    bar.finish_and_clear();
    let show = |c: &dreamitate_detect::refine::Coverage| {
        format!(
            "{}: confident {}/{}{}",
            c.label,
            c.confident_frames,
            c.frames,
            c.recall
                .map(|r| format!(", recall {r:.3}"))
                .unwrap_or_default()
        )
    };
    for (i, r) in report.rounds.iter().enumerate() {
        println!("round {}: {} crops added", i + 1, r.crops.len());
        for c in &r.coverage {
            println!("  before: {}", show(c));
        }
    }
    for c in &report.final_coverage {
        println!("after: {}", show(c));
    }
    if let Some(p) = &a.report {
        io::write_json(p, &report)?;
    }
    Ok(())
}

#[derive(Debug, clap::Args)]
pub struct RedreamCheckArgs {
    /// Task whose recipe gives the dreaming settings (its held objects and holders).
    #[arg(long)]
    task: TaskKind,
    /// The trained detector (read only).
    #[arg(long)]
    model: PathBuf,
    /// The demonstration the loop cuts its crops from, read without ground truth (camera-only
    /// is enough).
    #[arg(long)]
    demo: PathBuf,
    /// The bank the detector was trained on (the pipeline's: the clutter stage's bank, with the
    /// demonstration's distractors).
    #[arg(long)]
    bank: PathBuf,
    /// Backgrounds to dream on, frame 0 of view 0 of each episode or PNG folder (the
    /// pipeline's: the background episode and the clutter stage's painted-out scenes).
    #[arg(long, num_args = 1.., required = true)]
    backgrounds: Vec<PathBuf>,
    /// Episodes recorded apart from the demonstration, with ground truth; every view of each
    /// is evaluated.
    #[arg(long, num_args = 1.., required = true)]
    held_out: Vec<PathBuf>,
    /// Output folder (must not exist or be empty): redreamed/, control/, redream-check.json,
    /// redream-check.txt.
    #[arg(long)]
    out: PathBuf,
    /// Seed of the loop's and the control's dreaming and training (the pipeline uses the
    /// detector's seed).
    #[arg(long, default_value_t = 0)]
    detector_seed: u64,
    /// Most re-dreaming rounds.
    #[arg(long, default_value_t = 1)]
    rounds: usize,
    /// Fine-tuning steps per round (default: the pipeline's).
    #[arg(long)]
    steps: Option<u64>,
}

fn redream_check_cmd(a: RedreamCheckArgs) -> anyhow::Result<()> {
    use dreamitate_detect::redream_check::{self, CheckInputs, Phase};
    if a.rounds == 0 {
        bail!("--rounds 0 re-dreams nothing: give at least 1");
    }
    if a.steps == Some(0) {
        bail!("--steps 0 fine-tunes nothing: give at least 1");
    }
    let mut inputs: Vec<&Path> = vec![&a.model, &a.demo, &a.bank];
    inputs.extend(a.backgrounds.iter().map(PathBuf::as_path));
    inputs.extend(a.held_out.iter().map(PathBuf::as_path));
    io::check_output_apart(&a.out, &inputs)?;
    if a.out.exists()
        && std::fs::read_dir(&a.out)
            .with_context(|| format!("reading {}", a.out.display()))?
            .next()
            .is_some()
    {
        bail!(
            "{} is not empty: give a new folder for the check",
            a.out.display()
        );
    }
    let mut plan = dreamitate_pipeline::TaskPlan::for_task(a.task, 0)?;
    plan.detector_seed = a.detector_seed;
    plan.redream_rounds = a.rounds;
    if let Some(s) = a.steps {
        plan.redream_steps = s;
    }
    let config = dreamitate_pipeline::artefacts::redream_config(&plan);
    let demo = dreamitate_core::Recording::open(&a.demo)
        .with_context(|| format!("opening the demonstration {}", a.demo.display()))?;
    let bank = ObjectBank::load(&a.bank)?;
    let backgrounds = load_backgrounds(&a.backgrounds, &[0], 0, true)?;
    let made_out = !a.out.exists();
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    // One bar per fine-tuning round, and a line whenever the check moves on.
    let mut bar: Option<crate::progress::TrainingBar> = None;
    let mut last = String::new();
    let mut on_phase = |p: Phase| {
        let (what, step) = match p {
            Phase::Redream(r, s) => (format!("re-dreaming round {}", r + 1), Some(s)),
            Phase::Control(r, s) => (format!("control round {}", r + 1), Some(s)),
            Phase::Evaluating(name) => {
                (format!("evaluating {name} on the held-out episodes"), None)
            }
        };
        if what != last {
            if let Some(b) = bar.take() {
                b.finish();
            }
            eprintln!("{what} …");
            bar = step.map(|_| crate::progress::TrainingBar::new("fine-tuning"));
            last = what;
        }
        if let (Some(b), Some(s)) = (&bar, step) {
            b.step(s.step, s.total_steps, f64::from(s.loss));
        }
    };
    let report = redream_check::redream_check(
        CheckInputs {
            model: &a.model,
            demo: &demo,
            bank,
            backgrounds,
            held_out: &a.held_out,
        },
        &config,
        &a.out,
        &mut on_phase,
    );
    let report = match report {
        Ok(r) => r,
        Err(e) => {
            // A failed check leaves no half-written folder behind (it was new or empty).
            if made_out {
                let _ = std::fs::remove_dir_all(&a.out);
            } else if let Ok(entries) = std::fs::read_dir(&a.out) {
                for entry in entries.flatten() {
                    let path = entry.path();
                    let _ = if path.is_dir() {
                        std::fs::remove_dir_all(&path)
                    } else {
                        std::fs::remove_file(&path)
                    };
                }
            }
            return Err(anyhow::Error::new(e).context("the re-dreaming check failed"));
        }
    };
    print!("{}", redream_check::format_table(&report));
    println!("{}", a.out.join(redream_check::REPORT_JSON).display());
    Ok(())
}

pub fn run(command: DetectorCommand) -> anyhow::Result<()> {
    match command {
        DetectorCommand::Train(a) => train_cmd(a),
        DetectorCommand::Eval(a) => eval_cmd(a),
        DetectorCommand::Run(a) => run_cmd(a),
        DetectorCommand::Refine(a) => refine_cmd(a),
        DetectorCommand::RedreamCheck(a) => redream_check_cmd(a),
    }
}

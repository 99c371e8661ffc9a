//! `dreamitate bank`: build an object bank from episode frames, or add one crop to it.

use anyhow::{Context, bail};
use clap::{Args, Subcommand, ValueEnum};
use dreamitate_core::{Episode, Frame, Mask, io};
use dreamitate_dream::{
    CropSource, ForegroundRule, LabelSpec, ObjectBank, SegmentConfig, add_instance_distractors,
    background_of, iou_against_ground_truth, leading_empty_frames, paint_out, segment,
};
use dreamitate_pipeline::bank::{BankBuild, BankSpec, NAMING_OVERLAY};
use std::path::{Path, PathBuf};

#[derive(Debug, Subcommand)]
pub enum BankCommand {
    /// Cut the objects out of episode frames by background subtraction and save them as a bank.
    ///
    /// Some frames of the episode show the empty scene (by default the frames it starts with
    /// before the objects appear); in frames J, K, … the objects stand apart. The empty frames'
    /// per-pixel median is the background and their spread, with the published depth noise of
    /// the sensor the episode names, sets how far each pixel must change, so a noisy camera's
    /// far wall is not taken for an object. Each object frame must give exactly the named
    /// objects, else nothing is written and the message says how many were found and which
    /// threshold to change.
    Create(CreateArgs),
    /// Add one crop (a frame and the object's mask) to a bank, creating the bank if needed.
    ///
    /// The mask is a PNG (non-zero = object), or found by background subtraction against a
    /// background frame and picked with a pixel seed (--at X,Y).
    Add(AddArgs),
    /// Merge banks into one: labels in order of first appearance (a label two banks share is
    /// one category), every crop and distractor kept.
    ///
    /// Example: dreamitate bank merge --banks runs/bank-bob runs/bank-bib runs/bank-rot
    /// --out runs/bank-all
    Merge(MergeArgs),
    /// Add the arm or hand, distractor objects and occluder panels of episodes as distractors,
    /// cut with the episodes' instance ground truth (simulated episodes).
    ///
    /// Dreamed images are pasted on empty-scene backgrounds, so without these the detector
    /// never learns that the arm, the hand or the clutter of a demonstration is not an object.
    ///
    /// Reads the simulator's ground truth: for evaluation and tests only (a real recording has
    /// none, and no pipeline stage reads it). From a demonstration's pixels alone,
    /// `detector train --demo` cuts the same kinds of distractors as the pipeline does.
    ///
    /// Example: dreamitate bank distractors --bank runs/bank --episodes runs/demo300 runs/demo301
    /// --every 2 --out runs/bank-d
    Distractors(DistractorArgs),
    /// Scene backgrounds for dreaming: demonstration frames with the task's objects painted
    /// out with the empty scene (instance ground truth, same fixed camera), written as PNGs.
    ///
    /// Dreaming on them puts the arm or hand in its working poses, the distractors and the
    /// occluder panels behind every dreamed object, none of it labelled.
    ///
    /// Reads the simulator's ground truth: for evaluation and tests only (a real recording has
    /// none, and no pipeline stage reads it). `detector train --demo` paints the objects out
    /// where its first round detects them instead, as the pipeline does.
    ///
    /// Example: dreamitate bank scenes --episodes runs/demo300 runs/demo301 --empty runs/bg
    /// --out runs/scenes
    Scenes(ScenesArgs),
    /// The pipeline's clutter stage by hand, without ground truth: in every other frame of a
    /// demonstration (camera-only is enough) where a detector finds every task object, the
    /// foreground against the empty scene that it does not explain is cut into the bank as
    /// unlabelled distractors (`holder` where it touches an object, `clutter` elsewhere; every
    /// 4th frame), and the frame with the detected objects painted out by the empty scene is
    /// written as a background.
    ///
    /// The detector is the one trained on the bank alone (`detector train` without --demo);
    /// `detector train --demo` runs this stage itself between its two rounds. Writes
    /// OUT/clutter/bank (the bank with the distractors), OUT/clutter/scenes and
    /// OUT/clutter/stage.json (the counts); OUT appears when complete.
    ///
    /// Example: dreamitate bank clutter --episode runs/demo --background runs/bg --bank
    /// runs/bank --detector runs/det --out runs/clutter
    Clutter(ClutterArgs),
}

#[derive(Debug, Args)]
pub struct ClutterArgs {
    /// The demonstration, read without ground truth; its view 0 must be the background
    /// episode's camera.
    #[arg(long)]
    episode: PathBuf,
    /// The background episode: the empty scene, then the objects apart in its last 4 frames
    /// (as `sim background` records it).
    #[arg(long)]
    background: PathBuf,
    /// The object bank (it is not changed; the grown one goes to OUT/clutter/bank).
    #[arg(long)]
    bank: PathBuf,
    /// The detector that explains the task objects (trained on the bank alone).
    #[arg(long)]
    detector: PathBuf,
    /// The task whose recipe says which objects the effector carries (the others are looked
    /// for where they rest). Default: the demonstration's task.
    #[arg(long)]
    task: Option<dreamitate_sim::tasks::TaskKind>,
    /// Output folder (refused if it exists, unless --overwrite).
    #[arg(long)]
    out: PathBuf,
    /// Replace an existing --out (only once the new one is complete).
    #[arg(long)]
    overwrite: bool,
}

#[derive(Debug, Args)]
pub struct ScenesArgs {
    /// Episodes with instance ground truth (not the ones the detector is evaluated on).
    #[arg(long, num_args = 1.., required = true)]
    episodes: Vec<PathBuf>,
    /// Episode holding the empty scene, seen by the same camera.
    #[arg(long)]
    empty: PathBuf,
    /// Frame of --empty showing the empty scene.
    #[arg(long, default_value_t = 0)]
    empty_frame: usize,
    /// Take every N-th frame of each episode.
    #[arg(long, default_value_t = 2)]
    every: usize,
    /// Camera view.
    #[arg(long, default_value_t = 0)]
    view: usize,
    /// Output folder of PNG images (created; existing files of the same names are replaced).
    #[arg(long)]
    out: PathBuf,
}

#[derive(Debug, Args)]
pub struct MergeArgs {
    /// Banks to merge, in order.
    #[arg(long, num_args = 1.., required = true)]
    banks: Vec<PathBuf>,
    /// Output bank directory.
    #[arg(long)]
    out: PathBuf,
    /// Replace an existing bank at --out (only once the new one is complete).
    #[arg(long)]
    overwrite: bool,
}

#[derive(Debug, Args)]
pub struct DistractorArgs {
    /// The bank to extend (it is not changed; the result goes to --out).
    #[arg(long)]
    bank: PathBuf,
    /// Episodes with instance ground truth (not the ones the detector is evaluated on).
    #[arg(long, num_args = 1.., required = true)]
    episodes: Vec<PathBuf>,
    /// Instance names (or name prefixes) to cut.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "robot,hand,distractor_,occluder_"
    )]
    parts: Vec<String>,
    /// Take every N-th frame of each episode.
    #[arg(long, default_value_t = 4)]
    every: usize,
    /// Camera view.
    #[arg(long, default_value_t = 0)]
    view: usize,
    /// Parts with fewer visible pixels than this are skipped.
    #[arg(long, default_value_t = 20)]
    min_pixels: usize,
    /// Output bank directory.
    #[arg(long)]
    out: PathBuf,
    /// Replace an existing bank at --out (only once the new one is complete).
    #[arg(long)]
    overwrite: bool,
}

/// How colour and depth differences combine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Rule {
    /// Colour or depth differs (default).
    Either,
    /// Colour and depth differ (ignores shadows).
    Both,
    /// Colour only.
    Colour,
    /// Depth only.
    Depth,
}

/// Background-subtraction thresholds (defaults follow the authors' code).
#[derive(Debug, Args)]
struct SegmentArgs {
    /// Per-channel colour difference (0-255) above which a pixel is foreground.
    #[arg(long, default_value_t = SegmentConfig::default().colour_threshold)]
    colour_threshold: f32,
    /// Depth difference in metres above which a pixel is foreground: the least threshold,
    /// raised per pixel with the depth noise (--noise-sigmas).
    #[arg(long, default_value_t = SegmentConfig::default().depth_threshold)]
    depth_threshold: f32,
    /// How many standard deviations of the background's noise a pixel must change by: each
    /// pixel's depth threshold is max(--depth-threshold, K·σ), σ from the spread of the empty
    /// frames and the recorded sensor's published σ(z) (e.g. a RealSense's 4 mm at 1 m, 35 mm
    /// at 3 m), and its colour threshold likewise. Exact (ideal) depth has σ = 0; 0 turns the
    /// noise model off (fixed thresholds).
    #[arg(long, default_value_t = SegmentConfig::default().noise_sigmas)]
    noise_sigmas: f32,
    /// How the colour and depth tests combine.
    #[arg(long, value_enum, default_value = "either")]
    rule: Rule,
    /// Side of the Gaussian blur applied before comparing colours (odd; 1 = none).
    #[arg(long, default_value_t = SegmentConfig::default().blur_size)]
    blur_size: u32,
    /// Radius of the opening that removes speckle (0 = none).
    #[arg(long, default_value_t = SegmentConfig::default().open_radius)]
    open_radius: u8,
    /// Radius of the closing that bridges thin gaps (0 = none).
    #[arg(long, default_value_t = SegmentConfig::default().close_radius)]
    close_radius: u8,
    /// Components smaller than this fraction of the image are dropped.
    #[arg(long, default_value_t = SegmentConfig::default().min_area_fraction)]
    min_area_fraction: f32,
    /// Keep holes inside objects instead of filling them.
    #[arg(long)]
    no_fill_holes: bool,
}

impl SegmentArgs {
    fn config(&self) -> SegmentConfig {
        SegmentConfig {
            colour_threshold: self.colour_threshold,
            depth_threshold: self.depth_threshold,
            noise_sigmas: self.noise_sigmas,
            rule: match self.rule {
                Rule::Either => ForegroundRule::Either,
                Rule::Both => ForegroundRule::Both,
                Rule::Colour => ForegroundRule::Colour,
                Rule::Depth => ForegroundRule::Depth,
            },
            blur_size: self.blur_size,
            blur_sigma: 0.0,
            open_radius: self.open_radius,
            close_radius: self.close_radius,
            min_area_fraction: self.min_area_fraction,
            fill_holes: !self.no_fill_holes,
        }
    }
}

/// A set of frame indices from the command line.
#[derive(Debug, Clone, PartialEq)]
struct FrameSet(Vec<usize>);

/// `A-B` (inclusive, at most 100 000 frames), or `I,J,K`, or one index.
fn parse_frame_set(s: &str) -> Result<FrameSet, String> {
    let index = |v: &str| {
        v.trim()
            .parse::<usize>()
            .map_err(|_| format!("'{v}' is not a frame index (give A-B or I,J,K)"))
    };
    let frames: Vec<usize> = if let Some((a, b)) = s.split_once('-') {
        let (a, b) = (index(a)?, index(b)?);
        if a > b || b - a >= 100_000 {
            return Err(format!(
                "'{s}': a range A-B needs A <= B, at most 100000 frames"
            ));
        }
        (a..=b).collect()
    } else {
        s.split(',').map(index).collect::<Result<_, _>>()?
    };
    let mut seen = std::collections::BTreeSet::new();
    if let Some(d) = frames.iter().find(|&&f| !seen.insert(f)) {
        return Err(format!("'{s}' names frame {d} twice"));
    }
    Ok(FrameSet(frames))
}

/// `NAME@X,Y`: the object under pixel (X, Y) is NAME.
/// `NAME=X,Y` (or the older `NAME@X,Y`): a click on the object called NAME.
fn parse_seed(s: &str) -> Result<(String, u32, u32), String> {
    let (name, at) = s
        .split_once('=')
        .or_else(|| s.rsplit_once('@'))
        .ok_or_else(|| format!("'{s}' is not NAME=X,Y"))?;
    let (x, y) = parse_xy(at)?;
    if name.is_empty() {
        return Err(format!("'{s}' has an empty name"));
    }
    Ok((name.to_string(), x, y))
}

fn parse_xy(s: &str) -> Result<(u32, u32), String> {
    let (x, y) = s
        .split_once(',')
        .ok_or_else(|| format!("'{s}' is not X,Y"))?;
    let p = |v: &str| {
        v.trim()
            .parse::<u32>()
            .map_err(|_| format!("'{v}' is not a pixel coordinate"))
    };
    Ok((p(x)?, p(y)?))
}

#[derive(Debug, Args)]
pub struct CreateArgs {
    /// Episode directory (a simulated background episode or a real recording).
    #[arg(long)]
    episode: PathBuf,
    /// Camera view to use.
    #[arg(long, default_value_t = 0)]
    view: usize,
    /// Frames showing the empty scene: a range A-B (inclusive) or a list I,J,K. Default: the
    /// frames the episode starts with before the objects appear (frame 0, and each next frame
    /// in which background subtraction against the ones before it finds nothing), at most 60.
    /// Several frames of a still, empty scene let background subtraction measure each pixel's
    /// noise; one frame of a noisy sensor carries its noise into every comparison.
    #[arg(long, alias = "background-frame", value_name = "A-B|I,J,..", value_parser = parse_frame_set)]
    background_frames: Option<FrameSet>,
    /// Frames in which the objects stand apart (default: every frame but the background ones).
    #[arg(long, value_delimiter = ',')]
    frames: Vec<usize>,
    /// Object names, given to the objects found in each frame from left to right.
    #[arg(
        long,
        value_delimiter = ',',
        required_unless_present = "at",
        conflicts_with = "at"
    )]
    labels: Vec<String>,
    /// Name the object under a pixel of the first object frame, as a click on it would:
    /// NAME=X,Y (repeat for each object; objects not clicked are left out).
    #[arg(long, value_name = "NAME=X,Y", value_parser = parse_seed)]
    at: Vec<(String, u32, u32)>,
    /// Accept masks that touch the image border (their objects may be cut off).
    #[arg(long)]
    allow_border: bool,
    /// Print each mask's IoU against the episode's instance ground truth (simulated episodes).
    #[arg(long)]
    report_iou: bool,
    /// Output bank directory.
    #[arg(long)]
    out: PathBuf,
    /// Replace an existing bank at --out (only once the new one is complete).
    #[arg(long)]
    overwrite: bool,
    #[command(flatten)]
    segment: SegmentArgs,
}

#[derive(Debug, Args)]
pub struct AddArgs {
    /// Bank directory (created if it does not exist).
    #[arg(long)]
    bank: PathBuf,
    /// Object label (a new label becomes the last category).
    #[arg(long)]
    label: String,
    /// Add the crop as a distractor: pasted into dreamed images but never labelled.
    #[arg(long)]
    distractor: bool,
    /// Take the frame from this episode...
    #[arg(long, requires = "frame", conflicts_with_all = ["rgb", "depth"])]
    episode: Option<PathBuf>,
    /// ...at this frame index...
    #[arg(long)]
    frame: Option<usize>,
    /// ...of this view.
    #[arg(long, default_value_t = 0)]
    view: usize,
    /// Or take the colour from this 8-bit PNG...
    #[arg(long, requires = "depth")]
    rgb: Option<PathBuf>,
    /// ...and depth from this 16-bit PNG.
    #[arg(long, requires = "rgb")]
    depth: Option<PathBuf>,
    /// Metres per unit of the --depth PNG.
    #[arg(long, default_value_t = 0.001)]
    depth_scale: f64,
    /// The object's mask: a PNG of the frame's size, non-zero = object.
    #[arg(long, required_unless_present = "background_frame")]
    mask: Option<PathBuf>,
    /// Or find the mask by background subtraction against this episode frame...
    #[arg(long, requires_all = ["episode", "at"], conflicts_with = "mask")]
    background_frame: Option<usize>,
    /// ...taking the object under pixel X,Y.
    #[arg(long, value_parser = parse_xy)]
    at: Option<(u32, u32)>,
    /// Accept a mask that touches the image border.
    #[arg(long)]
    allow_border: bool,
    #[command(flatten)]
    segment: SegmentArgs,
}

pub fn run(command: BankCommand) -> anyhow::Result<()> {
    match command {
        BankCommand::Create(a) => create(a),
        BankCommand::Add(a) => add(a),
        BankCommand::Merge(a) => merge(a),
        BankCommand::Distractors(a) => distractors(a),
        BankCommand::Scenes(a) => scenes(a),
        BankCommand::Clutter(a) => clutter(a),
    }
}

/// The task `demo` shows: `task` where given, else the one its episode names.
pub(crate) fn task_of(
    demo: &dreamitate_core::Recording,
    task: Option<dreamitate_sim::tasks::TaskKind>,
) -> anyhow::Result<dreamitate_sim::tasks::TaskKind> {
    match task {
        Some(t) => Ok(t),
        None => demo
            .meta()
            .task
            .parse()
            .map_err(|e| anyhow::anyhow!("the demonstration's task: {e}; name it with --task")),
    }
}

/// Refuses `labels` (of the `what`: a bank, a detector) that lack a task object of `demo`,
/// before any work that needs them.
pub(crate) fn has_demo_labels(
    demo: &dreamitate_core::Recording,
    what: &str,
    labels: &[String],
) -> anyhow::Result<()> {
    match demo.labels().iter().find(|l| !labels.contains(l)) {
        Some(missing) => bail!(
            "the {what} has no '{missing}', a task object of the demonstration (its labels: {})",
            labels.join(", ")
        ),
        None => Ok(()),
    }
}

/// `bank clutter`: [`dreamitate_pipeline::artefacts::clutter_round`], the pipeline's own
/// stage, on a user's recordings and detector.
fn clutter(a: ClutterArgs) -> anyhow::Result<()> {
    use dreamitate_pipeline::artefacts::{self, DetectorInputs};
    use dreamitate_pipeline::{Stages, TaskPlan};
    let inputs = [
        a.episode.as_path(),
        a.background.as_path(),
        a.bank.as_path(),
        a.detector.as_path(),
    ];
    io::check_output_apart(&a.out, &inputs)?;
    let demo = dreamitate_core::Recording::open(&a.episode)
        .with_context(|| format!("opening the demonstration {}", a.episode.display()))?;
    let background = dreamitate_core::Recording::open(&a.background)
        .with_context(|| format!("opening the background episode {}", a.background.display()))?;
    let bank = ObjectBank::load(&a.bank)?;
    let detector = dreamitate_detect::store::read_config(&a.detector)
        .with_context(|| format!("reading the detector {}", a.detector.display()))?
        .0;
    has_demo_labels(&demo, "bank", bank.labels())?;
    has_demo_labels(&demo, "detector", &detector.labels)?;
    let plan = TaskPlan::for_task(task_of(&demo, a.task)?, 0)?;
    let staged = io::StagedDir::create(&a.out, io::Existing::replace_if(a.overwrite))?;
    let bars = crate::progress::Bars::default();
    let mut stages = Stages::with_progress(staged.path(), &bars);
    artefacts::clutter_round(
        &mut stages,
        &plan,
        &DetectorInputs {
            demo: &demo,
            background: &background,
            bank: &a.bank,
            stop: None,
        },
        &a.detector,
    )?;
    let cut: dreamitate_pipeline::figures::ClutterFigures = stages
        .figures(artefacts::stage::CLUTTER)?
        .context("the clutter stage left no figures")?;
    staged.commit()?;
    println!(
        "{} distractor crop(s) ({} holding an object), {} scene(s) from {} frame(s); {} \
         skipped (a task object not found): {}",
        cut.distractors,
        cut.holders,
        cut.scenes,
        cut.frames + cut.skipped_frames,
        cut.skipped_frames,
        a.out.join(artefacts::stage::CLUTTER).display()
    );
    Ok(())
}

fn scenes(a: ScenesArgs) -> anyhow::Result<()> {
    if a.every == 0 {
        bail!("--every must be at least 1");
    }
    let empty_ep = Episode::open(&a.empty)?;
    let empty = empty_ep.frame(a.view, a.empty_frame)?;
    let camera = &empty_ep.meta().views[a.view].camera;
    let mut written = 0;
    for dir in &a.episodes {
        let ep = Episode::open(dir)?;
        let meta = ep.meta();
        if meta.views.get(a.view).map(|v| &v.camera) != Some(camera) {
            bail!(
                "{}: view {} is not the camera of {}; painting out needs the same fixed view",
                dir.display(),
                a.view,
                a.empty.display()
            );
        }
        let ids: Vec<u16> = meta
            .labels
            .iter()
            .filter_map(|l| meta.instance_id(l))
            .collect();
        let name = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "episode".into());
        for f in (0..ep.num_frames()).step_by(a.every) {
            let inst = ep
                .instance(a.view, f)?
                .with_context(|| format!("{}: frame {f} has no instance image", dir.display()))?;
            let objects = Mask::from_fn(inst.width(), inst.height(), |x, y| {
                ids.contains(&inst.get(x, y))
            });
            let painted = paint_out(&ep.frame(a.view, f)?, &empty, &objects)?;
            io::write_rgb_png(&a.out.join(format!("{name}_{f:06}.png")), painted.rgb())?;
            written += 1;
        }
    }
    println!("{written} scene background(s) in {}", a.out.display());
    Ok(())
}

fn refuse_overwrite(out: &std::path::Path, overwrite: bool) -> anyhow::Result<()> {
    if out.exists() && !overwrite {
        bail!(
            "{} already exists (pass --overwrite to replace it)",
            out.display()
        );
    }
    Ok(())
}

fn merge(a: MergeArgs) -> anyhow::Result<()> {
    let inputs: Vec<&Path> = a.banks.iter().map(PathBuf::as_path).collect();
    io::check_output_apart(&a.out, &inputs)?;
    refuse_overwrite(&a.out, a.overwrite)?;
    let mut bank = ObjectBank::new();
    for dir in &a.banks {
        bank.merge(&ObjectBank::load(dir)?);
    }
    bank.save(&a.out)?;
    println!(
        "bank {}: {} crop(s) ({} distractor(s)) of {} label(s): {}",
        a.out.display(),
        bank.crops().len(),
        bank.distractors().count(),
        bank.labels().len(),
        bank.labels().join(", ")
    );
    Ok(())
}

fn distractors(a: DistractorArgs) -> anyhow::Result<()> {
    let mut inputs: Vec<&Path> = a.episodes.iter().map(PathBuf::as_path).collect();
    inputs.push(&a.bank);
    io::check_output_apart(&a.out, &inputs)?;
    refuse_overwrite(&a.out, a.overwrite)?;
    if a.every == 0 {
        bail!("--every must be at least 1");
    }
    let mut bank = ObjectBank::load(&a.bank)?;
    for dir in &a.episodes {
        let ep = Episode::open(dir)?;
        let frames: Vec<usize> = (0..ep.num_frames()).step_by(a.every).collect();
        let n = add_instance_distractors(&mut bank, &ep, a.view, &frames, &a.parts, a.min_pixels)
            .with_context(|| format!("cutting distractors from {}", dir.display()))?;
        println!("  {}: {n} distractor crop(s)", dir.display());
    }
    bank.save(&a.out)?;
    println!(
        "bank {}: {} crop(s), {} of them distractors",
        a.out.display(),
        bank.crops().len(),
        bank.distractors().count()
    );
    Ok(())
}

fn create(a: CreateArgs) -> anyhow::Result<()> {
    // Even with --overwrite, the bank must not replace the episode it is cut from.
    io::check_output_apart(&a.out, &[a.episode.as_path()])?;
    let mut seen = std::collections::BTreeSet::new();
    let mut names = a.labels.iter().chain(a.at.iter().map(|(name, _, _)| name));
    if let Some(dup) = names.find(|l| !seen.insert(l.as_str())) {
        bail!("'{dup}' is named twice: every object needs a name of its own");
    }
    if a.out.exists() && !a.overwrite {
        bail!(
            "{} already exists (pass --overwrite to replace it)",
            a.out.display()
        );
    }
    let episode = Episode::open(&a.episode)?;
    let segment = a.segment.config();
    let background: Vec<usize> = match &a.background_frames {
        Some(FrameSet(f)) => f.clone(),
        None => {
            let n = leading_empty_frames(&episode.recording(), a.view, &segment)?;
            (0..n).collect()
        }
    };
    let frames: Vec<usize> = if a.frames.is_empty() {
        (0..episode.num_frames())
            .filter(|f| !background.contains(f))
            .collect()
    } else {
        a.frames.clone()
    };
    println!(
        "background: {} frame(s) of the empty scene ({})",
        background.len(),
        describe_frames(&background)
    );
    let spec = BankSpec {
        view: a.view,
        background_frames: background,
        frames: frames.clone(),
        names: if a.at.is_empty() {
            LabelSpec::LeftToRight(a.labels.clone())
        } else {
            LabelSpec::Seeds(a.at.clone())
        },
        segment,
        allow_border: a.allow_border,
    };
    let BankBuild { bank, found } =
        dreamitate_pipeline::bank::build(&episode.recording(), &spec, &a.out)?;
    println!(
        "bank {}: {} crop(s) of {} label(s) from {} frame(s); which object got which name: {}",
        a.out.display(),
        bank.crops().len(),
        bank.labels().len(),
        frames.len(),
        a.out.join(NAMING_OVERLAY).display()
    );
    for e in &found {
        println!(
            "  frame {:>4}  {:<20} {:>7} px  box [{:.0}, {:.0}, {:.0}, {:.0}]",
            e.frame,
            e.label,
            e.component.area,
            e.component.bbox.x,
            e.component.bbox.y,
            e.component.bbox.w,
            e.component.bbox.h
        );
    }
    if a.report_iou {
        let report = iou_against_ground_truth(&episode, a.view, &found)?;
        println!("mask IoU against instance ground truth:");
        for o in &report.objects {
            println!(
                "  frame {:>4}  {:<20} IoU {:.4}  ({} px found, {} px true)",
                o.frame, o.label, o.iou, o.area, o.truth_area
            );
        }
        println!("  mean {:.4}  min {:.4}", report.mean, report.min);
    }
    Ok(())
}

/// `0-4` for a run of frames, `0, 2, 3` otherwise.
fn describe_frames(f: &[usize]) -> String {
    match (f.first(), f.last()) {
        (Some(&a), Some(&b)) if f.len() > 2 && f.windows(2).all(|w| w[1] == w[0] + 1) => {
            format!("frames {a}-{b}")
        }
        _ => format!(
            "frame(s) {}",
            f.iter()
                .map(|i| i.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

fn add(a: AddArgs) -> anyhow::Result<()> {
    let (frame, source, episode): (Frame, CropSource, Option<Episode>) =
        match (&a.episode, a.frame, &a.rgb, &a.depth) {
            (Some(dir), Some(f), _, _) => {
                let ep = Episode::open(dir)?;
                (
                    ep.frame(a.view, f)?,
                    CropSource::episode_frame(dir, a.view, f),
                    Some(ep),
                )
            }
            (None, _, Some(rgb), Some(depth)) => {
                let frame = Frame::new(
                    io::read_rgb_png(rgb)?,
                    io::read_depth_png(depth, a.depth_scale)?,
                )
                .with_context(|| format!("{} and {}", rgb.display(), depth.display()))?;
                (frame, CropSource::new(rgb.display().to_string()), None)
            }
            _ => bail!("give the frame as --episode DIR --frame I, or as --rgb PNG --depth PNG"),
        };
    let mask = match (&a.mask, a.background_frame, a.at, &episode) {
        (Some(path), _, _, _) => {
            let img = io::read_rgba_png(path)?;
            let m = Mask::from_raw(
                img.width(),
                img.height(),
                img.pixels()
                    .map(|p| u8::from(p.0[..3].iter().any(|&v| v > 0) && p.0[3] > 0))
                    .collect(),
            )?;
            if (m.width(), m.height()) != (frame.width(), frame.height()) {
                bail!(
                    "{}: mask is {}x{} but the frame is {}x{}",
                    path.display(),
                    m.width(),
                    m.height(),
                    frame.width(),
                    frame.height()
                );
            }
            m
        }
        (None, Some(b), Some((x, y)), Some(ep)) => {
            // With the sensor's noise model the episode names, as `bank create` has it.
            let bg = background_of(&ep.recording(), a.view, &[b])?;
            let spec = LabelSpec::Seeds(vec![(a.label.clone(), x, y)]);
            let mut found = segment::find_objects(&bg, &frame, &spec, &a.segment.config())?;
            found.remove(0).1.mask
        }
        _ => bail!("give the mask as --mask PNG, or as --background-frame B --at X,Y"),
    };
    let mut bank = if a.bank.exists() {
        ObjectBank::load(&a.bank)?
    } else {
        ObjectBank::new()
    };
    if a.distractor {
        bank.add_distractor(&a.label, &frame, &mask, source)?;
    } else if a.allow_border {
        bank.add_crop_allowing_border(&a.label, &frame, &mask, source)?;
    } else {
        bank.add_crop(&a.label, &frame, &mask, source)?;
    }
    bank.save(&a.bank)?;
    println!(
        "bank {}: added a {} px crop of '{}' ({} crop(s), labels: {})",
        a.bank.display(),
        mask.area(),
        a.label,
        bank.crops().len(),
        bank.labels().join(", ")
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        create: CreateArgs,
    }

    fn create_with(args: &[&str]) -> String {
        let mut argv = vec!["bank", "--episode", "nowhere", "--out", "bank"];
        argv.extend(args);
        create(Cli::try_parse_from(argv).unwrap().create)
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn background_frames_parse_as_ranges_or_lists() {
        assert_eq!(parse_frame_set("0-4"), Ok(FrameSet(vec![0, 1, 2, 3, 4])));
        assert_eq!(parse_frame_set("3"), Ok(FrameSet(vec![3])));
        assert_eq!(parse_frame_set("0,2,5"), Ok(FrameSet(vec![0, 2, 5])));
        for bad in ["4-2", "a", "1,1", "-3", "", "0-99999999"] {
            assert!(parse_frame_set(bad).is_err(), "'{bad}' parsed");
        }
        // The older singular flag still names the empty scene.
        let argv = [
            "bank",
            "--episode",
            "e",
            "--out",
            "b",
            "--labels",
            "a",
            "--background-frame",
            "0",
        ];
        let args = Cli::try_parse_from(argv).unwrap().create;
        assert_eq!(args.background_frames, Some(FrameSet(vec![0])));
        assert_eq!(describe_frames(&[0, 1, 2, 3]), "frames 0-3");
        assert_eq!(describe_frames(&[0, 2]), "frame(s) 0, 2");
    }

    #[test]
    fn one_name_given_to_two_objects_is_refused() {
        let e = create_with(&["--labels", "red_cube,red_cube"]);
        assert!(e.contains("'red_cube' is named twice"), "{e}");
        let e = create_with(&["--at", "ring=1,2", "--at", "ring=5,6"]);
        assert!(e.contains("'ring' is named twice"), "{e}");
    }

    #[test]
    fn the_bank_may_not_replace_its_episode() {
        let dir = tempfile::tempdir().unwrap();
        let ep = dir.path().join("ep");
        std::fs::create_dir(&ep).unwrap();
        let ep = ep.to_str().unwrap();
        let argv = [
            "bank",
            "--episode",
            ep,
            "--out",
            ep,
            "--overwrite",
            "--labels",
            "a",
        ];
        let e = create(Cli::try_parse_from(argv).unwrap().create)
            .unwrap_err()
            .to_string();
        assert!(e.contains("would overwrite the input"), "{e}");
    }
}

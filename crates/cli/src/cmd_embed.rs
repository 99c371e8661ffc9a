//! `dreamitate embed`: train the time-contrastive network on object tubes (or whole frames),
//! compute φ for every frame of an episode, measure centroid accuracy, and run the paper's
//! reward experiments (`discriminate`).

mod discriminate;

use crate::progress;
use crate::tracking_args::TrackingArgs;
use anyhow::{Context, bail};
use clap::{Args, Subcommand, ValueEnum};
use dreamitate_core::{Episode, Recording, io};
use dreamitate_embed::blob::{BlobColour, BlobConfig, ColourBlobs, colours_from_meta};
use dreamitate_embed::centroid::{CentroidConfig, CentroidEstimator, CentroidFrame, PushBack};
use dreamitate_embed::measure::{centroid_errors, median_error};
use dreamitate_embed::model::{Embedding, EmbeddingKind};
use dreamitate_embed::net::NetConfig;
use dreamitate_embed::perception::{GroundTruth, Perception};
use dreamitate_embed::pipeline::{collect_tubes, states_of_episode};
use dreamitate_embed::state::StateConfig;
use dreamitate_embed::train::{TrainConfig, train};
use dreamitate_embed::triplet::TripletConfig;
use dreamitate_embed::tube::CropConfig;
use dreamitate_imitate::perceive::Detected;
use dreamitate_imitate::run::PerceptionKind;
use std::path::{Path, PathBuf};

#[derive(Debug, Subcommand)]
pub enum EmbedCommand {
    /// Train the time-contrastive network on the object tubes of some episodes.
    ///
    /// Each task object's amodal-box crops (RGB + depth) in each view form one tube; triplets
    /// (anchor, positive within the positive window, negative beyond the negative gap) are
    /// drawn inside one tube. `--frame-wide` trains the frame-wide baseline on whole frames.
    ///
    /// Example: dreamitate embed train --episodes runs/demo --out runs/emb
    Train(TrainArgs),
    /// Compute φ for every frame of one view of an episode and write it as JSON.
    ///
    /// Example: dreamitate embed run --embedding runs/emb --episode runs/demo --out states.json
    Run(RunArgs),
    /// Measure 3D centroids (from ground-truth masks, or a detector's with `--detector`)
    /// against a simulated episode's true object positions: median error binned by visible
    /// fraction (visible mask area over the area of
    /// the object's whole silhouette), for resting and for held objects.
    ///
    /// Example: dreamitate embed centroids --episode runs/demo
    Centroids(CentroidsArgs),
    /// The paper's reward experiments (Fig. 3 and 4) on one task: a demonstration, a correct
    /// execution and the task's scripted mistakes, scored against the demonstration with
    /// object-centric appearance only, spatial only, full φ (equal and balanced part weights),
    /// the frame-wide TCN and colour blobs; per-step reward plots (PNG) and a discrimination
    /// table (gap between the correct and the wrong execution's mean reward over the pooled
    /// spread of the per-step rewards within each).
    ///
    /// Example: dreamitate embed discriminate --task ring-on-tower --out runs/fig4
    Discriminate(discriminate::DiscriminateArgs),
}

#[derive(Debug, Clone, Args)]
pub struct PerceptionArgs {
    /// Perception source for boxes and masks: gt (the simulator's instance masks, for
    /// evaluation), blob (colour thresholding) or detector (`--detector`).
    #[arg(long, default_value = "gt")]
    pub perception: PerceptionKind,
    /// Reference colour of an object for `--perception blob`: LABEL=R,G,B in 8-bit sRGB
    /// (repeatable). Without any, the colours a simulated episode records are used.
    #[arg(long = "colour", value_name = "LABEL=R,G,B")]
    pub colours: Vec<String>,
    /// Detector model directory for `--perception detector` (from `detector train`).
    #[arg(long, value_name = "MODEL")]
    pub detector: Option<PathBuf>,
    /// Observations scoring below this count as missed.
    #[arg(long, default_value_t = 0.5)]
    pub min_score: f32,
}

impl PerceptionArgs {
    pub fn name(&self) -> &'static str {
        self.perception.name()
    }

    /// The blob colours given with `--colour`, else the ones a simulated episode records of
    /// its objects (read from its `episode.json`).
    fn blob_colours(
        &self,
        episode: &Recording,
        labels: &[String],
    ) -> anyhow::Result<Vec<BlobColour>> {
        if self.colours.is_empty() {
            return Ok(colours_from_meta(open(episode.dir())?.meta(), labels)?);
        }
        self.colours
            .iter()
            .map(|c| {
                let (label, v) = c
                    .split_once('=')
                    .with_context(|| format!("--colour '{c}': expected LABEL=R,G,B"))?;
                let parts: Vec<u8> = v
                    .split(',')
                    .map(|x| x.trim().parse::<u8>())
                    .collect::<Result<_, _>>()
                    .with_context(|| format!("--colour '{c}': R,G,B must be 0..=255"))?;
                let [r, g, b] = parts[..] else {
                    bail!("--colour '{c}': expected three numbers R,G,B");
                };
                Ok(BlobColour {
                    label: label.to_owned(),
                    rgb: [r, g, b],
                })
            })
            .collect()
    }

    /// The perception source for one episode.
    pub fn make(
        &self,
        episode: &Recording,
        labels: &[String],
    ) -> anyhow::Result<Box<dyn Perception>> {
        Ok(match self.perception {
            // Evaluation only: the simulator's ground truth of the episode on disk.
            PerceptionKind::Gt => Box::new(GroundTruth::new(open(episode.dir())?)),
            PerceptionKind::Blob => Box::new(ColourBlobs::new(
                self.blob_colours(episode, labels)?,
                BlobConfig::default(),
            )?),
            PerceptionKind::Detector => {
                let dir = self
                    .detector
                    .as_deref()
                    .context("--perception detector needs --detector MODEL")?;
                Box::new(load_detector(dir)?)
            }
        })
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Part {
    Appearance,
    Spatial,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Estimator {
    /// Per-axis median of the masked points.
    Median,
    /// Per-axis trimmed mean (the paper's point-cloud centroid, made robust).
    Trimmed,
    /// Centre of the trimmed extent of the points (world frame: the centre of a resting object).
    Box,
    /// Ray through the amodal box centre at the median visible depth (the authors' choice;
    /// set --surface-offset to about half the object size).
    Amodal,
}

/// How far behind the visible surface a centroid is put (see `PushBack`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PushBackArg {
    /// A fixed distance along the ray (`--surface-offset`).
    Fixed,
    /// A share of the object's metric width (`--width-fraction`).
    WidthFraction,
    /// The centre of an upright box as deep as the object is wide, behind its nearest visible
    /// depth (`--near-quantile`).
    UprightBox,
    /// Where the amodal ray reaches the height midway between the object's top and bottom.
    MidHeight,
    /// That height, at the table-plane centre of the object's top.
    TopCentre,
    /// Per object from what the frame shows: top centre for a narrow top on a wide object or a
    /// container seen into (a bowl), else the upright box; the front and the narrow-top test
    /// ignore visible points above the object's height (a mask bleeding onto the gripper).
    Auto,
}

#[derive(Debug, Clone, Args)]
pub struct CentroidArgs {
    /// How the masked point cloud is summarised.
    #[arg(long, value_enum, default_value = "amodal")]
    pub estimator: Estimator,
    /// Fraction of the points trimmed at each end (trimmed mean) or quantile of the extent
    /// (box); the depth gate already drops background hits.
    #[arg(long, default_value_t = 0.0)]
    pub trim: f64,
    /// How far behind the visible surface the centroid is put.
    #[arg(long, value_enum, default_value = "auto")]
    pub push_back: PushBackArg,
    /// With `--push-back fixed`: push the surface centroid this far along the viewing ray.
    #[arg(long, default_value_t = 0.02, value_name = "METRES")]
    pub surface_offset: f64,
    /// With `--push-back width-fraction`: push back by this fraction of the object's metric
    /// width (its amodal box's width at the measured depth).
    #[arg(long, default_value_t = 0.3, value_name = "FRACTION")]
    pub width_fraction: f64,
    /// With `--push-back upright-box` or `auto`: the quantile of the visible depths taken as
    /// the object's front.
    #[arg(long, default_value_t = auto_default().0, value_name = "QUANTILE")]
    pub near_quantile: f64,
    /// With `--push-back auto`: a top narrower than this share of the object's width takes the
    /// top's centre.
    #[arg(long, default_value_t = auto_default().1, value_name = "FRACTION")]
    pub narrow_top: f64,
    /// Express centroids in the camera frame instead of the world frame.
    #[arg(long)]
    pub camera_frame: bool,
    /// Bring each side of the amodal box in to the visible mask's edge where the depth behind
    /// that edge falls away by more than this (metres): nothing hides the object there
    /// (`CentroidConfig::open_side_margin_m`). Default: the box as the detector gives it.
    #[arg(long, value_name = "METRES")]
    pub open_side_margin: Option<f64>,
}

/// `PushBack::AUTO`'s near quantile and narrow-top fraction, the flags' defaults.
fn auto_default() -> (f64, f64) {
    let PushBack::Auto {
        near_quantile,
        narrow_top,
    } = PushBack::AUTO
    else {
        unreachable!("PushBack::AUTO is the Auto variant")
    };
    (near_quantile, narrow_top)
}

impl CentroidArgs {
    pub fn config(&self) -> CentroidConfig {
        CentroidConfig {
            frame: if self.camera_frame {
                CentroidFrame::Camera
            } else {
                CentroidFrame::World
            },
            estimator: match self.estimator {
                Estimator::Median => CentroidEstimator::Median,
                Estimator::Trimmed => CentroidEstimator::TrimmedMean { trim: self.trim },
                Estimator::Box => CentroidEstimator::BoxCentre { trim: self.trim },
                Estimator::Amodal => CentroidEstimator::AmodalRay,
            },
            surface_offset_m: self.surface_offset,
            push_back: match self.push_back {
                PushBackArg::Fixed => PushBack::Fixed,
                PushBackArg::WidthFraction => PushBack::WidthFraction {
                    fraction: self.width_fraction,
                },
                PushBackArg::UprightBox => PushBack::UprightBox {
                    near_quantile: self.near_quantile,
                },
                PushBackArg::MidHeight => PushBack::MidHeight,
                PushBackArg::TopCentre => PushBack::TopCentre,
                PushBackArg::Auto => PushBack::Auto {
                    near_quantile: self.near_quantile,
                    narrow_top: self.narrow_top,
                },
            },
            open_side_margin_m: self.open_side_margin,
            ..CentroidConfig::default()
        }
    }
}

#[derive(Debug, Clone, Args)]
pub struct StateArgs {
    /// Which parts φ has (comma-separated).
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "appearance,spatial"
    )]
    pub parts: Vec<Part>,
    /// Camera view whose frames give the state.
    #[arg(long, default_value_t = 0)]
    pub view: usize,
    #[command(flatten)]
    pub centroid: CentroidArgs,
    #[command(flatten)]
    pub tracking: TrackingArgs,
}

impl StateArgs {
    /// φ's settings for observations from `perception`, counted from `min_score`.
    pub fn config(
        &self,
        perception: PerceptionKind,
        min_score: f32,
    ) -> anyhow::Result<StateConfig> {
        Ok(StateConfig {
            appearance: self.parts.contains(&Part::Appearance),
            spatial: self.parts.contains(&Part::Spatial),
            centroid: self.centroid.config(),
            min_score,
            tracking: self.tracking.tracking(perception, min_score)?,
        })
    }
}

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Episodes to train on (the demonstration and any extra videos), every view of each.
    #[arg(long, num_args = 1.., required = true, value_name = "DIR")]
    episodes: Vec<PathBuf>,
    /// Model directory to write (embedding.json + model.safetensors); refused if it exists,
    /// or if another run is writing it.
    #[arg(long, value_name = "EMB")]
    out: PathBuf,
    /// Replace an existing model at --out (only once the new one is complete).
    #[arg(long, visible_alias = "force")]
    overwrite: bool,
    #[command(flatten)]
    perception: PerceptionArgs,
    /// Train the frame-wide baseline on whole frames instead of object tubes.
    #[arg(long)]
    frame_wide: bool,
    /// Views left out of training and used to measure time ordering (comma-separated).
    #[arg(long, value_delimiter = ',')]
    holdout_views: Vec<usize>,
    /// Optimizer steps.
    #[arg(long, default_value_t = 600)]
    steps: usize,
    /// Triplets per step.
    #[arg(long, default_value_t = 16)]
    batch: usize,
    /// Learning rate.
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    /// Seed of the weights and the triplets drawn.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Positives lie within this many frames of the anchor.
    #[arg(long, default_value_t = 4)]
    positive_window: usize,
    /// Negatives lie at least this many frames from the anchor.
    #[arg(long, default_value_t = 8)]
    negative_gap: usize,
    /// Triplet margin on squared L2 distances.
    #[arg(long, default_value_t = 2.0)]
    margin: f32,
    /// Side of the square network input.
    #[arg(long, default_value_t = 48)]
    crop_size: usize,
    /// Crop padding around the amodal box, as a fraction of its size.
    #[arg(long, default_value_t = 0.15)]
    padding: f32,
}

#[derive(Debug, Args)]
pub struct RunArgs {
    /// Model directory from `embed train`; leave out for spatial features only.
    #[arg(long, value_name = "EMB")]
    embedding: Option<PathBuf>,
    #[arg(long, value_name = "DIR")]
    episode: PathBuf,
    /// Where to write the per-frame states (JSON).
    #[arg(long, value_name = "STATES.json")]
    out: PathBuf,
    #[command(flatten)]
    perception: PerceptionArgs,
    #[command(flatten)]
    state: StateArgs,
}

#[derive(Debug, Args)]
pub struct CentroidsArgs {
    #[arg(long, num_args = 1.., required = true, value_name = "DIR")]
    episode: Vec<PathBuf>,
    #[command(flatten)]
    centroid: CentroidArgs,
    /// Estimate from this detector's masks and boxes (its best detection of each label scoring
    /// at least `--min-score`) instead of the ground-truth masks; visibility and the reference
    /// still come from the ground truth.
    #[arg(long, value_name = "MODEL")]
    detector: Option<PathBuf>,
    /// With `--detector`: detections scoring below this count as missed.
    #[arg(long, default_value_t = 0.5)]
    min_score: f32,
    /// Print a JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// Also write every sample (object, view, frame, visibility, errors) to this JSON file.
    #[arg(long, value_name = "FILE")]
    samples: Option<PathBuf>,
}

pub fn run(command: EmbedCommand) -> anyhow::Result<()> {
    match command {
        EmbedCommand::Train(a) => cmd_train(a),
        EmbedCommand::Run(a) => cmd_run(a),
        EmbedCommand::Centroids(a) => cmd_centroids(a),
        EmbedCommand::Discriminate(a) => discriminate::run(a),
    }
}

/// The trained detector in `dir` as a perception source.
pub fn load_detector(dir: &Path) -> anyhow::Result<Detected> {
    Detected::load(dir).with_context(|| format!("loading the detector {}", dir.display()))
}

fn open(dir: &Path) -> anyhow::Result<Episode> {
    Episode::open(dir).with_context(|| format!("opening episode {}", dir.display()))
}

fn cmd_train(a: TrainArgs) -> anyhow::Result<()> {
    let inputs: Vec<&Path> = a.episodes.iter().map(PathBuf::as_path).collect();
    io::check_output_apart(&a.out, &inputs)?;
    // Claimed before training, so an existing or busy --out fails now rather than after it.
    let staged = io::StagedDir::create(&a.out, io::Existing::replace_if(a.overwrite))?;
    let episodes: Vec<Recording> = a
        .episodes
        .iter()
        .map(|d| open(d).map(|e| e.recording()))
        .collect::<Result<_, _>>()?;
    let views = episodes.iter().map(Recording::num_views).max().unwrap_or(0);
    if let Some(v) = a.holdout_views.iter().find(|&&v| v >= views) {
        bail!(
            "--holdout-views {v}: the episodes have views 0 to {}",
            views.saturating_sub(1)
        );
    }
    let kind = if a.frame_wide {
        EmbeddingKind::FrameWide
    } else {
        EmbeddingKind::ObjectTubes
    };
    let labels = episodes[0].meta().labels.clone();
    let crop = CropConfig {
        size: a.crop_size,
        padding: a.padding,
        ..CropConfig::default()
    };
    let perception = a.perception.clone();
    let tubes = collect_tubes(
        &episodes,
        kind,
        if a.frame_wide { &[] } else { &labels },
        &crop,
        a.perception.min_score,
        &mut |ep| {
            perception
                .make(ep, &labels)
                .map_err(|e| dreamitate_embed::EmbedError::Config(format!("{e:#}")))
        },
    )?;
    let (heldout, train_tubes): (Vec<_>, Vec<_>) = tubes
        .into_iter()
        .partition(|t| a.holdout_views.contains(&t.view));
    if train_tubes.is_empty() {
        bail!("no training tubes left (every view is held out, or no object was observed)");
    }
    tracing::info!(
        "{} training tubes ({} crops), {} held-out tubes",
        train_tubes.len(),
        train_tubes.iter().map(|t| t.crops.len()).sum::<usize>(),
        heldout.len()
    );
    let config = TrainConfig {
        steps: a.steps,
        batch: a.batch,
        learning_rate: a.lr,
        seed: a.seed,
        triplet: TripletConfig {
            positive_window: a.positive_window,
            negative_min_gap: a.negative_gap,
            margin: a.margin,
        },
        ..TrainConfig::default()
    };
    let bar = progress::TrainingBar::new("training");
    let trained = train(
        &train_tubes,
        &heldout,
        kind,
        if a.frame_wide { Vec::new() } else { labels },
        NetConfig::default(),
        crop,
        &config,
        a.perception.name(),
        &mut |step, loss| {
            bar.step(step as u64 + 1, Some(a.steps as u64), f64::from(loss));
            std::ops::ControlFlow::Continue(())
        },
    )?;
    bar.finish();
    trained.embedding.write_files(staged.path())?;
    staged.commit()?;
    let s = &trained.embedding.config.training;
    println!(
        "trained {} steps in {:.1} s: loss {:.3} → {:.3}; time-order accuracy {:.3} (train){}",
        s.steps,
        s.seconds,
        s.first_loss,
        s.final_loss,
        s.train_order_accuracy,
        s.heldout_order_accuracy
            .map(|h| format!(", {h:.3} (held-out views)"))
            .unwrap_or_default()
    );
    println!("model written to {}", a.out.display());
    Ok(())
}

fn cmd_run(a: RunArgs) -> anyhow::Result<()> {
    // The states file records the episode's path as text: refuse one that is not, up front.
    let episode_path = a.episode.to_str().with_context(|| {
        format!(
            "{}: the path is not valid UTF-8, so the states file cannot record it; rename it",
            a.episode.display()
        )
    })?;
    let episode = open(&a.episode)?.recording();
    let embedding = a.embedding.as_deref().map(Embedding::load).transpose()?;
    let labels = match &embedding {
        Some(e) if !e.config.labels.is_empty() => e.config.labels.clone(),
        _ => episode.meta().labels.clone(),
    };
    let mut perception = a.perception.make(&episode, &labels)?;
    let states = states_of_episode(
        embedding.as_ref(),
        &episode,
        a.state.view,
        &labels,
        &a.state
            .config(a.perception.perception, a.perception.min_score)?,
        perception.as_mut(),
    )?;
    let missed: usize = states
        .iter()
        .map(|s| s.state.missing.iter().filter(|m| **m).count())
        .sum();
    let out = serde_json::json!({
        "episode": episode_path,
        "view": a.state.view,
        "labels": labels,
        "perception": a.perception.name(),
        "frames": states,
    });
    io::write_json(&a.out, &out)?;
    println!(
        "{} frames, φ of {} values, {} carried-over object estimates; written to {}",
        states.len(),
        states.first().map_or(0, |s| s.state.vector().len()),
        missed,
        a.out.display()
    );
    Ok(())
}

fn cmd_centroids(a: CentroidsArgs) -> anyhow::Result<()> {
    let config = a.centroid.config();
    let detector = a.detector.as_deref().map(load_detector).transpose()?;
    let mut samples = Vec::new();
    for dir in &a.episode {
        let perception = detector.as_ref().map(|d| d as &dyn Perception);
        samples.extend(centroid_errors(
            &open(dir)?,
            &config,
            perception,
            a.min_score,
        )?);
    }
    if let Some(path) = &a.samples {
        io::write_json(path, &samples)?;
    }
    let failed = samples.iter().filter(|s| s.error_m.is_none()).count();
    let from_masks = samples.iter().filter(|s| s.fraction_from_masks).count();
    let against_centre = samples
        .iter()
        .filter(|s| s.reference_is_volume_centre)
        .count();
    // Bins of the visible fraction (visible mask area / whole silhouette area).
    let rows = [
        (
            "resting, unoccluded (visible ≥ 0.9)",
            0.9..1.01,
            Some(false),
        ),
        ("resting, visible 0.6–0.9", 0.6..0.9, Some(false)),
        (
            "resting, about half occluded (visible 0.4–0.6)",
            0.4..0.6,
            Some(false),
        ),
        (
            "resting, mostly occluded (visible < 0.4)",
            0.0..0.4,
            Some(false),
        ),
        ("held, visible ≥ 0.9", 0.9..1.01, Some(true)),
        ("held, visible 0.4–0.6", 0.4..0.6, Some(true)),
        ("held, any visibility", 0.0..1.01, Some(true)),
        ("all", 0.0..1.01, None),
    ];
    let mut labels: Vec<&str> = samples.iter().map(|s| s.label.as_str()).collect();
    labels.sort_unstable();
    labels.dedup();
    // The same bins over every object, then per object (held or not): a bowl or a tower has
    // its model origin at its base, so its 3D error mixes in a constant offset.
    let mut table: Vec<(String, f64, f64, usize)> = Vec::new();
    let mut add = |name: String, of: &[_], r: std::ops::Range<f64>, held| {
        let (m, n) = median_error(of, r.clone(), held, false);
        let (mxy, _) = median_error(of, r, held, true);
        table.push((name, m * 1e3, mxy * 1e3, n));
    };
    for (name, r, held) in &rows {
        add(name.to_string(), &samples, r.clone(), *held);
    }
    for label in &labels {
        let of: Vec<_> = samples
            .iter()
            .filter(|s| s.label == *label)
            .cloned()
            .collect();
        add(format!("{label}, visible ≥ 0.9"), &of, 0.9..1.01, None);
        add(format!("{label}, visible 0.4–0.6"), &of, 0.4..0.6, None);
    }
    if a.json {
        let rows: Vec<_> = table
            .iter()
            .map(|(n, m, mxy, c)| {
                serde_json::json!({"objects": n, "median_mm": m, "median_xy_mm": mxy, "samples": c})
            })
            .collect();
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "rows": rows,
                "failed": failed,
                "samples": samples.len(),
                "visible_fraction_from_masks": from_masks,
                "reference_volume_centre": against_centre,
            }))?
        );
    } else {
        println!(
            "{:<48} {:>10} {:>12} {:>8}",
            "objects", "median mm", "median xy mm", "samples"
        );
        for (n, m, mxy, c) in &table {
            println!("{n:<48} {m:>10.2} {mxy:>12.2} {c:>8}");
        }
        println!(
            "{failed} estimates failed (no depth under the mask{})",
            if a.detector.is_some() {
                ", or no detection"
            } else {
                ""
            }
        );
        println!(
            "visible fraction from whole-silhouette masks for {from_masks} of {} samples \
             (the rest: box-area proxy, episodes recorded before masks were stored)",
            samples.len()
        );
        println!(
            "reference: the object's volume centre for {against_centre} of {} samples \
             (the rest: its pose origin, episodes recorded before volume centres were stored)",
            samples.len()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct StateFlags {
        #[command(flatten)]
        state: StateArgs,
    }

    #[derive(Debug, Parser)]
    struct TrainFlags {
        #[command(flatten)]
        train: TrainArgs,
    }

    #[test]
    fn a_held_out_view_the_episodes_lack_is_refused() {
        use dreamitate_sim::record::{RecordConfig, record_demo};
        let tmp = std::env::temp_dir().join(format!("embed-holdout-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        let ep = tmp.join("demo");
        let rec = RecordConfig {
            views: 2,
            width: 64,
            height: 48,
            ..RecordConfig::default()
        };
        let task = dreamitate_sim::tasks::TaskKind::BlockOnBlock;
        let cfg = dreamitate_sim::env::EnvConfig::default();
        record_demo(task, &cfg, 0, &rec, &ep, &|_, _| {}).unwrap();
        let flags = |views: &str| {
            TrainFlags::try_parse_from([
                "train",
                "--episodes",
                ep.to_str().unwrap(),
                "--out",
                tmp.join("emb").to_str().unwrap(),
                "--holdout-views",
                views,
            ])
            .unwrap()
            .train
        };
        let e = cmd_train(flags("1,2")).unwrap_err().to_string();
        std::fs::remove_dir_all(&tmp).unwrap();
        assert_eq!(e, "--holdout-views 2: the episodes have views 0 to 1");
    }

    #[test]
    fn state_flags_default_to_the_library_defaults() {
        let flags = StateFlags::try_parse_from(["state"]).unwrap();
        let gt = PerceptionKind::Gt;
        assert_eq!(flags.state.config(gt, 0.5).unwrap(), StateConfig::default());
        let spatial =
            StateFlags::try_parse_from(["state", "--parts", "spatial", "--tracking", "hold"])
                .unwrap()
                .state
                .config(gt, 0.3)
                .unwrap();
        assert!(
            !spatial.appearance
                && spatial.spatial
                && spatial.tracking == dreamitate_embed::track::Tracking::HoldLast
        );
        assert_eq!(spatial.min_score, 0.3);
    }
}

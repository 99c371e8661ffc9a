//! `dreamitate sim`: record demonstrations and background episodes in the simulated world,
//! and measure the scripted demonstrator.

use crate::progress;
use anyhow::{Context, bail};
use clap::{Args, Subcommand, ValueEnum};
use dreamitate_sim::demo::{Mistake, MistakePolicy};
use dreamitate_sim::env::{Env, EnvConfig};
use dreamitate_sim::record::{self, Policy, RecordConfig};
use dreamitate_sim::robot::{Robot, ToolOffset, ToolSpec};
use dreamitate_sim::sensor::SensorModel;
use dreamitate_sim::surfaces::SceneStyle;
use dreamitate_sim::tasks::{BlackOutSetting, Occlusion, TaskKind, TaskOptions};
use dreamitate_sim::world::{EffectorKind, PhysicsConfig};
use std::path::PathBuf;
use std::sync::Arc;

#[derive(Debug, Subcommand)]
pub enum SimCommand {
    /// Record a scripted demonstration of a task as an episode.
    ///
    /// The grasp primitive picks up the task's object first; the episode then shows the
    /// demonstrator carrying it to the goal along a smooth path and releasing it in the last
    /// 3 of 20 control steps, and records whether the physical success test passed. Every view
    /// gets RGB, depth (millimetre PNG) and instance ids; `episode.json` holds the robot state
    /// and action per step and ground-truth poses and amodal boxes per frame.
    ///
    /// With `--mistake` the same recording shows a scripted wrong execution instead (for the
    /// reward experiments).
    ///
    /// Example: dreamitate sim demo --task block-in-bowl --seed 3 --views 4 --out runs/demo
    Demo(DemoArgs),
    /// Record a background episode for background subtraction.
    ///
    /// Frames 0..E are the empty scene (table and arm, no objects; E = --empty-frames, 1 by
    /// default); the next N frames show the task's objects placed apart and unoccluded at
    /// seeded positions. With a noisy --sensor, record several empty frames: background
    /// subtraction then models each pixel's noise from them (`bank create` finds them).
    ///
    /// Example: dreamitate sim background --task ring-on-tower --sensor realsense
    /// --empty-frames 5 --out runs/bg
    Background(BackgroundArgs),
    /// Record a calibration episode: the arm holds a checkerboard at seeded poses in front of
    /// the default camera, one frame per pose, for `dreamitate calibrate`.
    ///
    /// Example: dreamitate sim calibration --poses 12 --sensor realsense --out runs/calib
    Calibration(crate::cmd_calibrate::SimCalibrationArgs),
    /// Run the scripted demonstrator on many seeds (no rendering) and report its success rate.
    ///
    /// Example: dreamitate sim eval --task all --seeds 50
    Eval(EvalArgs),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Demonstrator {
    /// The URDF arm with its parallel gripper.
    Robot,
    /// A floating hand (no arm), standing in for a human demonstrator.
    Hand,
}

impl From<Demonstrator> for EffectorKind {
    fn from(d: Demonstrator) -> Self {
        match d {
            Demonstrator::Robot => EffectorKind::Robot,
            Demonstrator::Hand => EffectorKind::Hand,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Switch {
    /// The task's default (occluders are on for block-in-bowl only).
    Default,
    On,
    Off,
}

/// Options shared by every `sim` command.
#[derive(Debug, Args)]
pub struct WorldArgs {
    /// Physics steps per simulated second.
    #[arg(long, default_value_t = 240.0)]
    physics_hz: f64,
    /// Control steps (actions) per simulated second.
    #[arg(long, default_value_t = 2.0)]
    control_hz: f64,
    /// Number of distractor objects on the table.
    #[arg(long, default_value_t = 2)]
    distractors: usize,
    /// Occluder panels between the default camera and the objects.
    #[arg(long, value_enum, default_value = "default")]
    occluders: Switch,
    /// Black out random RGB patches in every frame: COUNT or COUNT,MAX_SIZE (pixels, 16 when
    /// left out), or `none`.
    #[arg(long, value_name = "COUNT[,MAX_SIZE]|none")]
    blackout: Option<BlackOutSetting>,
    /// `partial` (the paper's occluders), `full`: a moving screen also hides the carried
    /// object completely from the default camera for 7 observations in the middle of the carry
    /// (4–10), in every episode, or `full-late`: the same screen hides the placement
    /// (observations 14–20: descent, release and the settled end).
    #[arg(long, default_value = "partial")]
    occlusion: Occlusion,
    /// Change an object's colour: LABEL=R,G,B with linear RGB in 0..1 (repeatable), e.g.
    /// `--colour ring=0.1,0.7,0.1`.
    #[arg(long = "colour", value_name = "LABEL=R,G,B")]
    colours: Vec<String>,
    /// Scale an object's size: LABEL=FACTOR within 0.5..1.5 (repeatable), e.g. `--scale ring=1.2`.
    #[arg(long = "scale", value_name = "LABEL=FACTOR")]
    scales: Vec<String>,
    /// Use this 7-DOF serial-chain URDF instead of the shipped iiwa 14.
    #[arg(long, value_name = "FILE")]
    urdf: Option<PathBuf>,
    /// Tip link of the URDF's chain (default: the deepest leaf): the tool centre point, or the
    /// flange that `--tool-offset` mounts the gripper on.
    #[arg(
        long,
        visible_alias = "tcp-link",
        value_name = "LINK",
        requires = "urdf"
    )]
    tip: Option<String>,
    /// For a URDF that ends at the flange: mount the built-in gripper there with its tool
    /// centre point at X,Y,Z metres in the flange (tip link) frame, e.g. `0,0,0.115`.
    #[arg(
        long,
        value_name = "X,Y,Z",
        requires = "urdf",
        allow_hyphen_values = true
    )]
    tool_offset: Option<ToolOffset>,
}

/// Camera and output options.
#[derive(Debug, Args)]
pub struct OutputArgs {
    /// Number of camera views: the default view plus random views around it.
    #[arg(long, default_value_t = 1)]
    views: usize,
    /// Record through the fixed rig of N cameras instead (1-3: the default view, then side
    /// views from the table's left and right), whose states `learn --cameras N` fuses.
    #[arg(long, value_name = "N", conflicts_with = "views")]
    cameras: Option<usize>,
    /// Image width in pixels.
    #[arg(long, default_value_t = 160)]
    width: u32,
    /// Image height in pixels.
    #[arg(long, default_value_t = 120)]
    height: u32,
    /// Episode directory to create.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Replace DIR if it exists (the old episode stays until the new one is complete).
    #[arg(long)]
    force: bool,
    /// Write only what a real RGB-D camera and robot give: colour, depth, camera intrinsics
    /// and pose, the robot's state and actions. No instance images, no object poses or boxes,
    /// no success flag: the inputs of the pipeline, which never reads ground truth.
    #[arg(long)]
    camera_only: bool,
    /// The camera the images imitate: `ideal` gives the renderer's exact depth and noise-free
    /// colour; `realsense` (an Intel RealSense D435) and `kinect` (a first Kinect) add their
    /// published depth noise growing with distance squared, disparity steps, holes at depth
    /// edges, on dark and grazing surfaces and out of range, flying pixels, and colour noise,
    /// exposure, white balance, vignetting and blur. Seeded by --seed.
    #[arg(long, default_value = "ideal", value_name = "ideal|realsense|kinect")]
    sensor: SensorModel,
    /// Compress the colour images as JPEG of quality Q (1-100) and decode them again, as a
    /// recorder of compressed ROS images does. Left out, the colour stays lossless.
    #[arg(long, value_name = "Q", value_parser = clap::value_parser!(u8).range(1..=100))]
    jpeg_quality: Option<u8>,
    /// What surrounds the objects: `flat` (the default, on which the imitation figures are
    /// measured) gives the plain speckled table and an empty background; `textured` puts a
    /// bundled photograph (wood, gravel, grass) on the table and another (brick, gravel, wood)
    /// on a wall behind it, and draws the light's direction and intensity, all from --seed:
    /// record the background episode with the demonstration's seed.
    #[arg(long, default_value = "flat", value_name = "flat|textured")]
    scene: SceneStyle,
}

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Task: block-on-block, block-in-bowl or ring-on-tower.
    #[arg(long)]
    task: TaskKind,
    /// Seed of the start positions, distractors and random views.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Who carries the object.
    #[arg(long, value_enum, default_value = "robot")]
    demonstrator: Demonstrator,
    /// Frames per simulated second (default: one per control step).
    #[arg(long, value_name = "F")]
    fps: Option<f64>,
    /// Record a scripted wrong execution instead of the demonstration: `beside` (the object
    /// set down on the table beside the anchor; every task) or `dropped-off` (ring-on-tower:
    /// the ring released above the tower's top, off its axis). The success test fails.
    #[arg(long, value_name = "KIND")]
    mistake: Option<Mistake>,
    #[command(flatten)]
    output: OutputArgs,
    #[command(flatten)]
    world: WorldArgs,
}

#[derive(Debug, Args)]
pub struct BackgroundArgs {
    /// Task whose objects are shown.
    #[arg(long)]
    task: TaskKind,
    /// Seed of the object placements and random views.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Frames with the objects placed (after the empty frames), at most 1000.
    #[arg(long, default_value_t = 4)]
    placements: usize,
    /// Frames of the empty scene before the objects are placed, each with its own sensor
    /// noise (1 to 1000): their per-pixel median and spread are the background that `bank
    /// create` subtracts, so a noisy sensor (realsense, kinect) wants 5 or more.
    #[arg(long, default_value_t = 1)]
    empty_frames: usize,
    #[command(flatten)]
    output: OutputArgs,
    #[command(flatten)]
    world: WorldArgs,
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Task, or `all`.
    #[arg(long, default_value = "all")]
    task: String,
    /// Number of seeds per task.
    #[arg(long, default_value_t = 50)]
    seeds: usize,
    /// First seed.
    #[arg(long, default_value_t = 0)]
    first_seed: u64,
    /// Who carries the object.
    #[arg(long, value_enum, default_value = "robot")]
    demonstrator: Demonstrator,
    /// Print the reports as JSON.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    world: WorldArgs,
}

fn parse_pair(s: &str, what: &str) -> anyhow::Result<(String, String)> {
    match s.split_once('=') {
        Some((l, v)) if !l.is_empty() && !v.is_empty() => Ok((l.to_owned(), v.to_owned())),
        _ => bail!("--{what} '{s}': expected LABEL=VALUE"),
    }
}

impl WorldArgs {
    fn env_config(&self, effector: EffectorKind) -> anyhow::Result<EnvConfig> {
        let mut options = TaskOptions {
            distractors: self.distractors,
            occluders: match self.occluders {
                Switch::Default => None,
                Switch::On => Some(true),
                Switch::Off => Some(false),
            },
            occlusion: self.occlusion,
            ..TaskOptions::default()
        };
        if let Some(b) = self.blackout {
            options.blackout = b.0;
        }
        for c in &self.colours {
            let (label, v) = parse_pair(c, "colour")?;
            let parts: Vec<f32> = v
                .split(',')
                .map(|x| x.trim().parse::<f32>())
                .collect::<Result<_, _>>()
                .with_context(|| format!("--colour '{c}': R,G,B must be numbers"))?;
            let [r, g, b] = parts[..] else {
                bail!("--colour '{c}': expected three numbers R,G,B");
            };
            options.overrides.entry(label).or_default().colour = Some([r, g, b]);
        }
        for s in &self.scales {
            let (label, v) = parse_pair(s, "scale")?;
            let f: f64 = v
                .parse()
                .with_context(|| format!("--scale '{s}': FACTOR must be a number"))?;
            options.overrides.entry(label).or_default().scale = Some(f);
        }
        let robot = match &self.urdf {
            Some(path) => Some(Arc::new(Robot::from_urdf_file_with_tool(
                path,
                &ToolSpec {
                    tcp_link: self.tip.clone(),
                    offset: self.tool_offset,
                },
            )?)),
            None => None,
        };
        Ok(EnvConfig {
            physics: PhysicsConfig {
                physics_hz: self.physics_hz,
                control_hz: self.control_hz,
                ..PhysicsConfig::default()
            },
            effector,
            options,
            robot,
        })
    }
}

impl OutputArgs {
    fn record_config(&self, fps: Option<f64>) -> anyhow::Result<RecordConfig> {
        if self.out.exists() && !self.force {
            bail!(
                "{} already exists; choose another --out or pass --force to replace it",
                self.out.display()
            );
        }
        Ok(RecordConfig {
            views: self.cameras.unwrap_or(self.views),
            layout: match self.cameras {
                Some(_) => dreamitate_sim::views::ViewLayout::Fixed,
                None => dreamitate_sim::views::ViewLayout::Random,
            },
            width: self.width,
            height: self.height,
            fps,
            overwrite: self.force,
            camera_only: self.camera_only,
            sensor: self.sensor,
            jpeg_quality: self.jpeg_quality,
            scene: self.scene,
            ..RecordConfig::default()
        })
    }
}

pub fn run(command: SimCommand) -> anyhow::Result<()> {
    match command {
        SimCommand::Demo(a) => {
            let cfg = a.world.env_config(a.demonstrator.into())?;
            let rec = a.output.record_config(a.fps)?;
            let bar = progress::bar(1, "demo");
            let progress = |d, t| {
                bar.set_length(t);
                bar.set_position(d);
            };
            let summary = match a.mistake {
                None => record::record_demo(a.task, &cfg, a.seed, &rec, &a.output.out, &progress)?,
                Some(m) => {
                    let mut mistake = MistakePolicy::new(m, a.task)?;
                    let name = mistake.name();
                    let mut act = |env: &Env| mistake.action(env);
                    let mut policy = Policy::new(name, &mut act);
                    record::record_policy(
                        a.task,
                        &cfg,
                        a.seed,
                        &rec,
                        &a.output.out,
                        &mut policy,
                        &progress,
                    )?
                }
            };
            bar.finish_and_clear();
            let ok = summary.success == Some(true);
            tracing::info!(
                "{}: {} frames x {} views, success: {} ({})",
                a.output.out.display(),
                summary.frames,
                summary.views,
                ok,
                summary.detail.unwrap_or_default()
            );
            println!("{}", a.output.out.display());
        }
        SimCommand::Background(a) => {
            // Each placement is a frame of every view: bounded before anything is recorded.
            const MAX_PLACEMENTS: usize = 1000;
            if a.placements > MAX_PLACEMENTS {
                bail!(
                    "--placements {} exceeds the limit of {MAX_PLACEMENTS}",
                    a.placements
                );
            }
            let cfg = a.world.env_config(EffectorKind::Robot)?;
            let rec = RecordConfig {
                empty_frames: a.empty_frames,
                ..a.output.record_config(None)?
            };
            let bar = progress::bar(1, "background");
            let summary = record::record_background(
                a.task,
                &cfg,
                a.seed,
                a.placements,
                &rec,
                &a.output.out,
                &|d, t| {
                    bar.set_length(t);
                    bar.set_position(d);
                },
            )?;
            bar.finish_and_clear();
            tracing::info!(
                "{}: {} frames x {} views (frames 0..{} empty)",
                a.output.out.display(),
                summary.frames,
                summary.views,
                a.empty_frames
            );
            println!("{}", a.output.out.display());
        }
        SimCommand::Calibration(a) => crate::cmd_calibrate::record(a)?,
        SimCommand::Eval(a) => {
            let tasks: Vec<TaskKind> = if a.task == "all" {
                TaskKind::ALL.to_vec()
            } else {
                vec![a.task.parse().map_err(anyhow::Error::msg)?]
            };
            if a.seeds == 0 {
                bail!("--seeds must be at least 1");
            }
            let cfg = a.world.env_config(a.demonstrator.into())?;
            let mut reports = Vec::new();
            for t in tasks {
                let bar = progress::bar(a.seeds as u64, t.name());
                let start = std::time::Instant::now();
                let r =
                    dreamitate_sim::demo::evaluate(t, &cfg, a.first_seed, a.seeds, &|| bar.inc(1))?;
                bar.finish_and_clear();
                if !a.json {
                    println!(
                        "{:<16} {:>6}: {:>3}/{:<3} = {:5.1} % success  ({:.1} s)",
                        r.task,
                        r.effector,
                        r.successes,
                        r.seeds,
                        100.0 * r.rate(),
                        start.elapsed().as_secs_f64()
                    );
                    for (seed, why) in &r.failures {
                        println!("    seed {seed}: {why}");
                    }
                }
                reports.push(r);
            }
            if a.json {
                println!("{}", serde_json::to_string_pretty(&reports)?);
            }
        }
    }
    Ok(())
}

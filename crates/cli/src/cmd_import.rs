//! `dreamitate import`: a real RGB-D recording (ROS 1 bag, MCAP, TUM RGB-D or plain folder) as
//! a camera-only episode.

use anyhow::Context;
use dreamitate_import::{Format, GivenIntrinsics, ImportOptions, Progress, Topics};
use std::path::{Path, PathBuf};

/// Arguments of `dreamitate import` (its one-line help is the subcommand's doc in `main.rs`;
/// the inputs and examples are in `after_help`, which `--help` shows).
#[derive(Debug, clap::Args)]
#[command(
    after_help = "The episode is camera-only: colour, depth registered to colour (same size and frame), \
    intrinsics, the camera pose where /tf or groundtruth.txt gives it, the joint positions where \
    the recording has a JointState topic; no ground truth.\n\n\
    Inputs:\n  \
    ROS 1 bag       sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8, 16UC1, 32FC1),\n                  \
    CompressedImage (PNG, JPEG, compressedDepth), CameraInfo, /tf, JointState\n  \
    MCAP (ROS 2)    the same messages in CDR; a ROS 2 bag folder holding one .mcap file\n  \
    TUM RGB-D       rgb.txt, depth.txt (depth in 1/5000 m), optional groundtruth.txt and intrinsics.json\n  \
    plain folder    color/NNNNNN.png|jpg, depth/NNNNNN.png (16-bit), intrinsics.json; needs --fps\n\n\
    Examples:\n  \
    dreamitate import --list recording.bag\n  \
    dreamitate import recording.bag --out runs/real0 --task block-on-block --labels red,blue --fps 10\n  \
    dreamitate import recording.mcap --topics colour=/cam/color/image_raw/compressed --out runs/real1\n  \
    dreamitate import rgbd_dataset_freiburg1_xyz --intrinsics 517.3,516.5,318.6,255.3 --out runs/tum0"
)]
pub struct ImportArgs {
    /// The recording: a .bag or .mcap file, or a folder (TUM, plain, or ROS 2 bag with MCAP).
    #[arg(value_name = "INPUT")]
    input: PathBuf,
    /// Input format: auto, tum, folder, rosbag or mcap; auto recognises the input by its
    /// extension, first bytes or folder contents.
    #[arg(long, default_value_t = Format::Auto)]
    format: Format,
    /// Topics to read as ROLE=TOPIC pairs separated by commas, roles colour, depth,
    /// camera_info, tf, joints; a role left out is chosen from the recording's topics (a
    /// colour-named raw image, a depth topic registered to colour, the CameraInfo beside the
    /// colour topic, /tf and /tf_static, /joint_states).
    #[arg(long, value_name = "ROLE=TOPIC,...")]
    topics: Option<Topics>,
    /// Print the recording's topics (or a folder's image streams) with their message types,
    /// counts and rates, and import nothing.
    #[arg(long)]
    list: bool,
    /// Frame rate of the episode: a timed recording is resampled to it (each recorded frame
    /// kept at most once, so above the recording's rate every frame is kept); a plain folder, which has no timestamps, is taken as recorded at
    /// it. Left out: every frame, at the recording's mean rate.
    #[arg(long, value_name = "HZ")]
    fps: Option<f64>,
    /// Metres per unit of a folder's 16-bit depth PNGs (plain layout: 0.001; TUM: 0.0002).
    #[arg(long, value_name = "M")]
    depth_scale: Option<f64>,
    /// Camera intrinsics as FX,FY,CX,CY in pixels, or a JSON file with fx, fy, cx, cy (and
    /// optionally width, height); replaces the recording's CameraInfo or intrinsics.json.
    #[arg(long, value_name = "FX,FY,CX,CY|FILE")]
    intrinsics: Option<String>,
    /// Largest time in seconds between a colour image and the depth image paired with it.
    #[arg(long, value_name = "S", default_value_t = 0.02)]
    tolerance: f64,
    /// Task name written into the episode.
    #[arg(long, default_value = "recording")]
    task: String,
    /// Labels of the task's objects, anchor first, separated by commas.
    #[arg(long, value_delimiter = ',')]
    labels: Vec<String>,
    /// The episode folder to write; an existing one is refused.
    #[arg(long, value_name = "DIR", required_unless_present = "list")]
    out: Option<PathBuf>,
}

fn intrinsics(arg: &str) -> anyhow::Result<GivenIntrinsics> {
    let path = Path::new(arg);
    if path.is_file() {
        let bytes = std::fs::read(path).with_context(|| format!("reading {arg}"))?;
        return serde_json::from_slice(&bytes)
            .with_context(|| format!("{arg}: expected {{\"fx\", \"fy\", \"cx\", \"cy\"}}"));
    }
    Ok(arg.parse()?)
}

fn list(a: &ImportArgs) -> anyhow::Result<()> {
    let bar = crate::progress::bar(0, "scanning");
    let listing = dreamitate_import::list(&a.input, a.format, &mut |p| {
        if let Progress::Scanned { messages } = p {
            bar.set_position(messages);
        }
    })?;
    bar.finish_and_clear();
    println!("{} ({})", a.input.display(), listing.format);
    let width = listing
        .streams
        .iter()
        .map(|s| s.name.len())
        .max()
        .unwrap_or(5)
        .max(5);
    println!(
        "{:width$}  {:<32} {:>8} {:>9}",
        "topic", "type", "count", "rate"
    );
    for s in &listing.streams {
        let rate = s
            .rate_hz()
            .map_or_else(|| "-".to_string(), |r| format!("{r:.2} Hz"));
        println!(
            "{:width$}  {:<32} {:>8} {:>9}",
            s.name, s.message_type, s.count, rate
        );
    }
    Ok(())
}

pub fn run(a: ImportArgs) -> anyhow::Result<()> {
    if a.list {
        return list(&a);
    }
    let Some(out) = &a.out else {
        anyhow::bail!("--out is required to import");
    };
    let options = ImportOptions {
        format: a.format,
        topics: a.topics.clone().unwrap_or_default(),
        fps: a.fps,
        depth_scale: a.depth_scale,
        intrinsics: a.intrinsics.as_deref().map(intrinsics).transpose()?,
        tolerance_s: a.tolerance,
        task: a.task.clone(),
        labels: a.labels.clone(),
    };
    let bar = crate::progress::bar(0, "scanning");
    let report = dreamitate_import::import(&a.input, out, &options, &mut |p| match p {
        Progress::Scanned { messages } => bar.set_position(messages),
        Progress::Wrote { done, total } => {
            if done == 1 {
                bar.set_message("writing");
                bar.set_length(total as u64);
            }
            bar.set_position(done as u64);
        }
    })
    .with_context(|| format!("importing {}", a.input.display()))?;
    bar.finish_and_clear();
    for w in &report.warnings {
        tracing::warn!("{w}");
    }
    let sources: Vec<String> = report
        .sources
        .iter()
        .map(|(role, s)| format!("{role} {s}"))
        .collect();
    println!(
        "{}: {} frames at {:.2} Hz ({} colour images, {} with depth) from {} [{}]",
        out.display(),
        report.frames,
        report.frame_rate_hz,
        report.colour_images,
        report.associated,
        report.format,
        sources.join(", ")
    );
    match &report.camera_pose {
        Some(from) => println!("camera pose from {from}"),
        None => println!("camera pose unknown: the identity was written"),
    }
    if !report.joints.is_empty() {
        println!(
            "robot state: {} joints ({})",
            report.joints.len(),
            report.joints.join(", ")
        );
    }
    Ok(())
}

//! `dreamitate calibrate`: the camera's pose in the robot's base frame from a recording of a
//! checkerboard held by the gripper (hand-eye calibration, camera fixed), written as JSON and
//! into episodes; and `dreamitate sim calibration`, which records such a recording in the
//! simulator.

use crate::progress;
use anyhow::{Context, bail};
use dreamitate_calibrate::{Checkerboard, calibrate_recording};
use dreamitate_core::io::{self, Existing, OutputLock};
use dreamitate_core::{Episode, Intrinsics, Pose, Recording};
use dreamitate_sim::calibration::{
    CalibrationConfig, PrintedBoard, default_mount, record_calibration,
};
use dreamitate_sim::sensor::SensorModel;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Example: dreamitate calibrate runs/calib --board 6x5 --square 0.025 --out camera.json
///          --write-into runs/demo runs/bg
#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// Episode directory whose frames show the checkerboard held by the gripper at several arm
    /// poses, the robot standing still for each frame, and whose robot log gives the tool
    /// pose (`ee_pose`) of each frame's control step. `dreamitate sim calibration` records one.
    #[arg(value_name = "RECORDING")]
    recording: PathBuf,
    /// The board's inner corners (where four squares meet) across and down, e.g. `6x5` for a
    /// board of 7 by 6 squares. One count must be even and the other odd, so the board's
    /// orientation is unambiguous in every view.
    #[arg(long, value_name = "COLSxROWS", value_parser = parse_board)]
    board: (u32, u32),
    /// Side of one square of the board, metres (measure the print: the camera's position
    /// scales with it).
    #[arg(long, value_name = "M")]
    square: f64,
    /// The recording's camera view to calibrate.
    #[arg(long, value_name = "V", default_value_t = 0)]
    view: usize,
    /// Write the result as JSON: the camera pose (`base_from_camera`, also what the episode
    /// format calls the camera's pose), the board's pose on the tool, the residuals per view
    /// and the frames left out.
    #[arg(long, value_name = "FILE.json")]
    out: Option<PathBuf>,
    /// Replace the --out file if it exists.
    #[arg(long)]
    force: bool,
    /// Set the camera pose of view --into-view of these episodes (recorded with the same
    /// camera standing where it stood for the calibration) to the calibrated pose; each
    /// `episode.json` is rewritten atomically and nothing else in it changes.
    #[arg(long, value_name = "EPISODE", num_args = 1..)]
    write_into: Vec<PathBuf>,
    /// The view of the --write-into episodes that the camera is (default: --view).
    #[arg(long, value_name = "V", requires = "write_into")]
    into_view: Option<usize>,
    /// Print the JSON result on stdout instead of the summary.
    #[arg(long)]
    json: bool,
}

/// `COLSxROWS` of `--board`.
fn parse_board(s: &str) -> Result<(u32, u32), String> {
    let (c, r) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("'{s}': expected COLSxROWS, e.g. 6x5"))?;
    let parse = |v: &str| {
        v.trim()
            .parse::<u32>()
            .map_err(|_| format!("'{s}': '{v}' is not a whole number of inner corners"))
    };
    Ok((parse(c)?, parse(r)?))
}

/// One view's share of the result.
#[derive(Debug, Serialize)]
struct ViewReport {
    /// Frame index in the recording.
    frame: usize,
    /// Root-mean-square reprojection error of the view's corners, pixels.
    rms_px: f64,
    /// How far the camera pose this view alone gives lies from the joint solution.
    position_m: f64,
    rotation_deg: f64,
}

#[derive(Debug, Serialize)]
struct Skipped {
    frame: usize,
    reason: String,
}

/// What `--out` holds.
#[derive(Debug, Serialize)]
struct CalibrationReport {
    board: Checkerboard,
    view: usize,
    intrinsics: Intrinsics,
    /// The camera's pose in the robot's base frame (the frame of the tool poses).
    base_from_camera: Pose,
    /// Where the board sat on the tool.
    tool_from_board: Pose,
    /// The closed-form (Park–Martin) pose the refinement started from.
    closed_form_base_from_camera: Pose,
    /// Reprojection error over every corner of every view used, pixels.
    rms_px: f64,
    /// One standard deviation of the camera's position (metres) and orientation (degrees).
    sigma_position_m: f64,
    sigma_rotation_deg: f64,
    views: Vec<ViewReport>,
    skipped: Vec<Skipped>,
}

/// Angle (degrees) and distance (metres) between two poses.
fn difference(a: &Pose, b: &Pose) -> (f64, f64) {
    let d = a.isometry().inverse() * b.isometry();
    (d.translation.vector.norm(), d.rotation.angle().to_degrees())
}

pub fn run(a: CalibrateArgs) -> anyhow::Result<()> {
    if !a.recording.exists() {
        bail!("the recording {} does not exist", a.recording.display());
    }
    let board = Checkerboard::new(a.board.0, a.board.1, a.square)?;
    let recording = Recording::open(&a.recording)
        .with_context(|| format!("reading the recording {}", a.recording.display()))?;
    if let Some(out) = &a.out {
        io::check_output_apart(out, &[a.recording.as_path()])?;
        if out.exists() && !a.force {
            bail!(
                "{} already exists; choose another --out or pass --force to replace it",
                out.display()
            );
        }
    }
    let into_view = a.into_view.unwrap_or(a.view);
    // Every target is checked before anything is computed or written.
    let targets: Vec<Episode> = a
        .write_into
        .iter()
        .map(|dir| {
            let ep = Episode::open(dir)
                .with_context(|| format!("reading the episode {}", dir.display()))?;
            ep.camera(into_view).with_context(|| {
                format!("--into-view {into_view} of the episode {}", dir.display())
            })?;
            Ok(ep)
        })
        .collect::<anyhow::Result<_>>()?;
    let cal = calibrate_recording(&recording, a.view, &board).with_context(|| {
        format!(
            "calibrating view {} of {} with a {}x{} board of {} m squares",
            a.view,
            a.recording.display(),
            board.cols,
            board.rows,
            board.square
        )
    })?;
    let he = &cal.hand_eye;
    let camera = Pose::from_isometry(&he.base_from_camera);
    let report = CalibrationReport {
        board,
        view: a.view,
        intrinsics: cal.intrinsics,
        base_from_camera: camera,
        tool_from_board: Pose::from_isometry(&he.tool_from_board),
        closed_form_base_from_camera: Pose::from_isometry(&he.closed_form),
        rms_px: he.rms_px,
        sigma_position_m: he.sigma_position_m,
        sigma_rotation_deg: he.sigma_rotation_deg,
        views: cal
            .used
            .iter()
            .enumerate()
            .map(|(k, &frame)| ViewReport {
                frame,
                rms_px: he.view_rms_px[k],
                position_m: he.view_position_m[k],
                rotation_deg: he.view_rotation_deg[k],
            })
            .collect(),
        skipped: cal
            .skipped
            .iter()
            .map(|(frame, reason)| Skipped {
                frame: *frame,
                reason: reason.clone(),
            })
            .collect(),
    };
    let json = serde_json::to_string_pretty(&report)?;
    if let Some(out) = &a.out {
        io::write_output(out, json.as_bytes(), Existing::replace_if(a.force))?;
    }
    if a.json {
        println!("{json}");
    } else {
        print_summary(&report, recording.camera(a.view)?.pose);
    }
    for (ep, dir) in targets.iter().zip(&a.write_into) {
        write_camera_pose(ep, dir, into_view, &camera, &cal.intrinsics)?;
        println!(
            "camera pose written into view {into_view} of {}",
            dir.display()
        );
    }
    Ok(())
}

fn print_summary(r: &CalibrationReport, recorded: Pose) {
    let t = r.base_from_camera.translation;
    let q = r.base_from_camera.rotation;
    println!(
        "camera in the robot base frame (view {}): position [{:.4}, {:.4}, {:.4}] m, \
         rotation [x {:.5}, y {:.5}, z {:.5}, w {:.5}]",
        r.view, t[0], t[1], t[2], q[0], q[1], q[2], q[3]
    );
    println!(
        "  ±{:.2} mm, ±{:.3}° (1σ); reprojection {:.3} px RMS over {} views ({} frames left out)",
        1e3 * r.sigma_position_m,
        r.sigma_rotation_deg,
        r.rms_px,
        r.views.len(),
        r.skipped.len()
    );
    let (dp, dr) = difference(&r.closed_form_base_from_camera, &r.base_from_camera);
    println!(
        "  closed form (Park–Martin) {:.2} mm, {:.3}° from the refined pose",
        1e3 * dp,
        dr
    );
    println!(
        "  per view: reprojection, and the camera pose that view alone gives vs the joint one"
    );
    println!(
        "  {:>5}  {:>7}  {:>8}  {:>7}",
        "frame", "rms px", "off mm", "off deg"
    );
    for v in &r.views {
        println!(
            "  {:>5}  {:>7.3}  {:>8.2}  {:>7.3}",
            v.frame,
            v.rms_px,
            1e3 * v.position_m,
            v.rotation_deg
        );
    }
    for s in &r.skipped {
        println!("  frame {} left out: {}", s.frame, s.reason);
    }
    let (dp, dr) = difference(&recorded, &r.base_from_camera);
    println!(
        "  the recording's own camera pose differs by {:.2} mm, {:.3}°",
        1e3 * dp,
        dr
    );
}

/// Sets the camera pose of view `view` of the episode in `dir` to `pose`, rewriting its
/// `episode.json` atomically under the episode's output lock (so no recording to that episode
/// runs meanwhile) and leaving every other field as it was.
fn write_camera_pose(
    ep: &Episode,
    dir: &Path,
    view: usize,
    pose: &Pose,
    intrinsics: &Intrinsics,
) -> anyhow::Result<()> {
    let theirs = ep.camera(view)?.intrinsics;
    let scaled = intrinsics.scaled(theirs.width, theirs.height);
    let off = [
        (scaled.fx - theirs.fx) / theirs.fx,
        (scaled.fy - theirs.fy) / theirs.fy,
        (scaled.cx - theirs.cx) / theirs.width as f64,
        (scaled.cy - theirs.cy) / theirs.height as f64,
    ];
    if off.iter().any(|v| v.abs() > 0.02) {
        tracing::warn!(
            "{}: view {view}'s intrinsics differ from the calibrated camera's by more than 2 %: \
             is it the same camera?",
            dir.display()
        );
    }
    let _lock = OutputLock::acquire(dir, Existing::Replace)?;
    let path = dir.join("episode.json");
    let mut meta: serde_json::Value = io::read_json(&path)?;
    let slot = meta
        .get_mut("views")
        .and_then(|v| v.get_mut(view))
        .and_then(|v| v.get_mut("camera"))
        .and_then(|c| c.get_mut("pose"))
        .with_context(|| format!("{}: view {view} has no camera pose", path.display()))?;
    *slot = serde_json::to_value(pose)?;
    io::write_json(&path, &meta)?;
    // Read back with every check an episode gets.
    let back = Episode::open(dir)?;
    let (dp, dr) = difference(&back.camera(view)?.pose, pose);
    if dp > 1e-9 || dr > 1e-6 {
        bail!(
            "{}: the camera pose did not read back as written",
            path.display()
        );
    }
    Ok(())
}

/// Example: dreamitate sim calibration --poses 12 --sensor realsense --out runs/calib
#[derive(Debug, clap::Args)]
pub struct SimCalibrationArgs {
    /// Arm poses, one frame each (3 to 200).
    #[arg(long, default_value_t = 12)]
    poses: usize,
    /// Image width in pixels. At 640×480 the default board is found in every view; at 160×120
    /// its squares are about 6 pixels wide and it was lost in 2 to 7 of 12 views (seeds 1-5).
    #[arg(long, default_value_t = 640)]
    width: u32,
    /// Image height in pixels.
    #[arg(long, default_value_t = 480)]
    height: u32,
    /// The printed board's inner corners across and down.
    #[arg(long, value_name = "COLSxROWS", value_parser = parse_board, default_value = "6x5")]
    board: (u32, u32),
    /// Side of one square, metres.
    #[arg(long, value_name = "M", default_value_t = 0.025)]
    square: f64,
    /// White margin around the outer squares, metres.
    #[arg(long, value_name = "M", default_value_t = 0.015)]
    margin: f64,
    /// Largest turn of the board away from facing the camera, degrees (0 to 80).
    #[arg(long, value_name = "DEG", default_value_t = 30.0)]
    tilt: f64,
    /// Largest shift of the board along each axis from its middle position, metres.
    #[arg(long, value_name = "M", default_value_t = 0.04)]
    shift: f64,
    /// The camera the images imitate (ideal, realsense or kinect; see `sim demo --help`).
    #[arg(long, default_value = "ideal", value_name = "ideal|realsense|kinect")]
    sensor: SensorModel,
    /// Store the colour as JPEG of quality Q (1-100) decoded again.
    #[arg(long, value_name = "Q", value_parser = clap::value_parser!(u8).range(1..=100))]
    jpeg_quality: Option<u8>,
    /// Seed of the arm poses and of the sensor's noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write only what a real camera and robot give (no instance images, no ground truth).
    #[arg(long)]
    camera_only: bool,
    /// Episode directory to create.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Replace DIR if it exists (the old episode stays until the new one is complete).
    #[arg(long)]
    force: bool,
}

pub fn record(a: SimCalibrationArgs) -> anyhow::Result<()> {
    if a.out.exists() && !a.force {
        bail!(
            "{} already exists; choose another --out or pass --force to replace it",
            a.out.display()
        );
    }
    let board = PrintedBoard {
        cols: a.board.0,
        rows: a.board.1,
        square: a.square,
        margin: a.margin,
    };
    let cfg = CalibrationConfig {
        poses: a.poses,
        width: a.width,
        height: a.height,
        board,
        tool_from_board: default_mount(&board),
        max_tilt_deg: a.tilt,
        max_shift: a.shift,
        sensor: a.sensor,
        jpeg_quality: a.jpeg_quality,
        camera_only: a.camera_only,
        overwrite: a.force,
        ..CalibrationConfig::default()
    };
    let bar = progress::bar(a.poses as u64, "calibration");
    let summary = record_calibration(&cfg, a.seed, &a.out, &|d, t| {
        bar.set_length(t);
        bar.set_position(d);
    })?;
    bar.finish_and_clear();
    tracing::info!(
        "{}: {} frames of a {}x{} board",
        a.out.display(),
        summary.frames,
        board.cols,
        board.rows
    );
    println!("{}", a.out.display());
    Ok(())
}

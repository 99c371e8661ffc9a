//! Calibration from a recording: an episode whose frames show the board held by the gripper
//! and whose robot log gives the tool pose of each frame.
//!
//! Every frame of one view is searched for the board; a frame where it is not found whole (out
//! of view, occluded by the arm, blurred) is skipped with its reason rather than failing the
//! calibration, since a hand-held recording always has some. The tool pose of a frame is the
//! `ee_pose` of the control step the frame belongs to, so the robot must stand still while
//! each frame is taken (a frame taken in motion pairs an image with a pose it was not taken
//! at, which the per-view consistency figures show).

use crate::board::{Checkerboard, detect_corners};
use crate::error::{CalibError, Result};
use crate::handeye::{CalibrationView, HandEye, MIN_VIEWS, calibrate};
use crate::pnp::board_pose;
use dreamitate_core::{Intrinsics, Recording};

/// Reasons for left-out frames that a too-few-views error repeats.
const SHOWN_REASONS: usize = 3;

/// A calibration from a recording and what became of each frame.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingCalibration {
    pub hand_eye: HandEye,
    /// The intrinsics of the view calibrated.
    pub intrinsics: Intrinsics,
    /// Frames whose board was used, in the order of `hand_eye`'s per-view figures.
    pub used: Vec<usize>,
    /// Frames left out, each with the reason.
    pub skipped: Vec<(usize, String)>,
}

/// The camera of view `view` of `recording` in the frame its robot log's tool poses are given
/// in (the robot's base frame for a real robot, the world frame in the simulator).
pub fn calibrate_recording(
    recording: &Recording,
    view: usize,
    board: &Checkerboard,
) -> Result<RecordingCalibration> {
    board.validate()?;
    let meta = recording.meta();
    let intrinsics = recording.camera(view)?.intrinsics;
    if meta.steps.is_empty() {
        return Err(CalibError::NoRobotLog);
    }
    let mut views = Vec::new();
    let mut used = Vec::new();
    let mut skipped = Vec::new();
    for (index, time) in meta.frames.iter().enumerate() {
        let Some(step) = meta.steps.get(time.step) else {
            skipped.push((index, format!("no robot step {}", time.step)));
            continue;
        };
        let pose = step.ee_pose;
        if !(pose.is_finite() && pose.has_unit_rotation()) {
            skipped.push((index, "the tool pose is not a valid pose".into()));
            continue;
        }
        let frame = recording.frame(view, index)?;
        let corners = match detect_corners(board, frame.rgb()) {
            Ok(c) => c,
            Err(e @ (CalibError::BoardNotFound { .. } | CalibError::Orientation)) => {
                skipped.push((index, e.to_string()));
                continue;
            }
            Err(e) => return Err(e),
        };
        if let Err(e) = board_pose(board, &corners, &intrinsics) {
            skipped.push((index, e.to_string()));
            continue;
        }
        views.push(CalibrationView {
            base_from_tool: pose.isometry(),
            corners,
        });
        used.push(index);
    }
    if views.len() < MIN_VIEWS {
        let why: Vec<String> = skipped
            .iter()
            .take(SHOWN_REASONS)
            .map(|(f, r)| format!("frame {f}: {r}"))
            .collect();
        return Err(CalibError::TooFewBoards {
            found: views.len(),
            frames: meta.frames.len(),
            need: MIN_VIEWS,
            why: why.join("; "),
        });
    }
    let hand_eye = calibrate(board, &intrinsics, &views)?;
    Ok(RecordingCalibration {
        hand_eye,
        intrinsics,
        used,
        skipped,
    })
}

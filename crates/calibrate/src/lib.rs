//! Hand-eye calibration of a fixed camera: where the camera stands in the robot's base frame,
//! from views of a checkerboard that the gripper holds at several arm poses.
//!
//! Three steps, each its own module:
//!
//! - [`board`]: the checkerboard's geometry and its inner corners found in an RGB frame (ChESS
//!   X-junctions with saddle-point sub-pixel refinement, labelled into the board's own
//!   `(i, j)` grid so that every view numbers the corners the same way).
//! - [`pnp`]: the board's pose in the camera frame from those corners and the intrinsics
//!   (homography decomposition, then Levenberg–Marquardt on the reprojection error).
//! - [`handeye`]: `AX = XB` for the camera's pose `X` (Park–Martin), then one joint
//!   Levenberg–Marquardt refinement of the camera's pose and the board's pose on the tool
//!   against every corner of every view.
//! - [`recording`]: all of it on a recording (an episode of board views and the robot's log),
//!   skipping the frames where the board is not found.
//!
//! Poses use nalgebra's `Isometry3` inside; what is written to disk is
//! [`dreamitate_core::Pose`], the episode format's one pose type.

pub mod board;
pub mod error;
pub mod handeye;
mod lm;
pub mod pnp;
pub mod recording;

pub use board::{Checkerboard, detect_corners};
pub use error::{CalibError, Result};
pub use handeye::{CalibrationView, HandEye, MIN_VIEWS, calibrate};
pub use pnp::{BoardPose, board_pose};
pub use recording::{RecordingCalibration, calibrate_recording};

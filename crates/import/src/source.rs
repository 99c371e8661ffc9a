//! What every input format provides to the importer: a first pass that learns the timestamps,
//! sizes, intrinsics, poses and joints, and a second that decodes the chosen frames.

use crate::Progress;
use crate::error::Result;
use crate::plan::Pairing;
use crate::track::{JointTrack, PoseTrack, TfTree};
use dreamitate_core::{Frame, Intrinsics};
use nalgebra::Isometry3;
use std::collections::BTreeMap;

/// What the first pass over a recording learned, before anything is written.
#[derive(Debug)]
pub(crate) struct Scan {
    /// Timestamps (ns) of the colour images, in stream order.
    pub colour_times: Vec<i64>,
    /// Timestamps (ns) of the depth images, in stream order.
    pub depth_times: Vec<i64>,
    /// Size of the first colour and the first depth image.
    pub colour_size: (u32, u32),
    pub depth_size: (u32, u32),
    /// Intrinsics the recording itself states (CameraInfo, `intrinsics.json`).
    pub intrinsics: Option<Intrinsics>,
    /// Metres per unit of the episode's depth PNGs: a 16-bit source's own unit, so its values
    /// are written back exactly, else millimetres.
    pub depth_scale: f64,
    pub camera_pose: PoseSource,
    pub joints: JointTrack,
    /// Role (`colour`, `depth`, `camera_info`, …) → the topic or file it was read from.
    pub sources: BTreeMap<String, String>,
    /// Things the user should know that do not stop the import.
    pub warnings: Vec<String>,
}

/// Where the camera's pose comes from, if anywhere.
#[derive(Debug)]
pub(crate) enum PoseSource {
    Unknown,
    /// One `world_from_camera` track (TUM's `groundtruth.txt`), named for the record.
    Track {
        name: String,
        track: PoseTrack,
    },
    /// The tf tree and the camera's frame in it (its optical frame, from the images' headers).
    Tf {
        tree: TfTree,
        frame: String,
    },
}

impl PoseSource {
    /// `world_from_camera` at a time and a description of where it came from.
    pub fn at(&self, time_ns: i64) -> Option<(String, Isometry3<f64>)> {
        match self {
            PoseSource::Unknown => None,
            PoseSource::Track { name, track } => track.at(time_ns).map(|p| (name.clone(), p)),
            PoseSource::Tf { tree, frame } => tree
                .root_from(frame, time_ns)
                .map(|(root, p)| (format!("tf {root} -> {frame}"), p)),
        }
    }
}

/// One input format, opened.
pub(crate) trait Recording {
    /// The first pass: timestamps, sizes and everything but the pixels.
    fn scan(&mut self, progress: &mut dyn FnMut(Progress)) -> Result<Scan>;

    /// The second pass: decodes the colour and depth images of `frames` and hands each
    /// finished frame to `emit` with its index in `frames` (in any order).
    fn load(
        &mut self,
        frames: &[Pairing],
        emit: &mut dyn FnMut(usize, Frame) -> Result<()>,
    ) -> Result<()>;
}

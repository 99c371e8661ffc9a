//! Types and file formats shared by every dreamitate stage.
//!
//! Everything that crosses a stage boundary lives here: RGB-D frames, the pinhole camera model,
//! masks and boxes, and the on-disk **episode** format (see `DESIGN.md`). Keeping these in one
//! small crate means a real recording and a simulated one are read by the same code, so every
//! command that accepts a simulated episode accepts a real one.

pub mod bbox;
pub mod bench;
pub mod camera;
pub mod episode;
pub mod error;
pub mod frame;
pub mod io;
pub mod mask;
pub mod observation;
pub mod pose;
pub mod recording;
pub mod stats;

pub use bbox::BBox;
pub use camera::{AxialNoise, Camera, DepthNoise, Intrinsics, SensorInfo, SensorModel};
pub use episode::{
    Episode, EpisodeMeta, EpisodeWriter, FORMAT_VERSION, FrameRecord, ObjectRecord, StepRecord,
    ViewMeta,
};
pub use error::{CoreError, Result};
pub use frame::{DepthImage, Frame, InstanceImage};
pub use mask::Mask;
pub use observation::{FrameRef, ObjectObservation, Perception};
pub use pose::Pose;
pub use recording::{FrameTime, Recording, RecordingMeta, RobotStep};

/// Re-exported so downstream crates use the same image types without pinning `image` twice.
pub use image::{Rgb, RgbImage, Rgba, RgbaImage};

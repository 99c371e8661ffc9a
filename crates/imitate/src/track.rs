//! The per-object centroid tracker lives in [`dreamitate_embed::track`]: the state builder
//! gates detections with it too, so reward curves and rollouts see one tracking. Re-exported
//! under this path for imitate's modules and the command line.

pub use dreamitate_embed::track::{CentroidTrack, TrackStatus, TrackerConfig};

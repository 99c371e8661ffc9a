//! Object-centric state φ(x) and the perceptual reward of the paper's Eq. 1.
//!
//! Per object: appearance features from a time-contrastive network on its tube of amodal-box
//! crops (RGB + depth), and its 3D centroid from the visible mask and the depth image; the
//! state concatenates the appearance of each task object and the centroid offsets of the other
//! objects from the anchor object. Baselines (a frame-wide TCN, a colour-blob detector) plug
//! into the same state and reward.
//!
//! - [`perception`]: the [`perception::Perception`] trait every box-and-mask source implements
//!   (ground truth, [`blob::ColourBlobs`]; the detector gets an adapter that maps its
//!   detections to [`perception::ObjectObservation`]s).
//! - [`centroid`]: robust 3D centroids and φ_spatial; [`measure`]: their error against a
//!   simulated episode's true positions.
//! - [`tube`], [`net`], [`triplet`], [`train`], [`model`]: crops, the two-stream network with its
//!   spatial soft-argmax, triplet sampling and training, the saved model.
//! - [`frame`]: the frame-wide baseline's input size and its random views of the
//!   demonstration.
//! - [`state`]: φ(x) with per-object "carried over" flags; [`reward`]: Eq. 1;
//!   [`pipeline`]: the same over whole episodes; [`plot`]: reward curves (PNG or SVG, drawn by
//!   the workspace's plotting crate).
//! - [`fuse`]: one object's centroid fused from several fixed cameras, weighted by how much of
//!   the object each one sees.
//! - [`track`]: a constant-velocity Kalman track per object's centroid with a gate against
//!   false detections, used by the state builder and by the imitation crate's rollouts.
//! - [`discriminate`]: the paper's reward experiments: how clearly a reward separates a
//!   correct execution from a wrong one, and part weights balanced on the demonstration.

pub mod bench;
pub mod blob;
pub mod centroid;
pub mod discriminate;
pub mod error;
pub mod frame;
pub mod fuse;
pub mod measure;
pub mod model;
pub mod net;
pub mod perception;
pub mod pipeline;
pub mod plot;
pub mod reward;
pub mod state;
pub mod track;
pub mod train;
pub mod triplet;
pub mod tube;

pub use error::{EmbedError, Result};

/// Whether a configuration value is a finite number above zero (NaN is not).
pub(crate) fn positive(v: f64) -> bool {
    v.is_finite() && v > 0.0
}

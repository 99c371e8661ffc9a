//! Object-centric state φ(x) and the perceptual reward of the paper's Eq. 1.
//!
//! Per object: appearance features from a time-contrastive network on its tube of amodal-box
//! crops (RGB + depth), and its 3D centroid from the visible mask and the depth image; the
//! state concatenates the appearance of each task object and the centroid offsets of the other
//! objects from the anchor object. Baselines (a frame-wide TCN, a colour-blob detector) plug
//! into the same state and reward.

pub mod bench;
pub mod blob;
pub mod centroid;
pub mod error;
pub mod measure;
pub mod model;
pub mod net;
pub mod perception;
pub mod pipeline;
pub mod plot;
pub mod reward;
pub mod state;
pub mod train;
pub mod triplet;
pub mod tube;

pub use error::{EmbedError, Result};

/// Whether a configuration value is a finite number above zero (NaN is not).
pub(crate) fn positive(v: f64) -> bool {
    v.is_finite() && v > 0.0
}

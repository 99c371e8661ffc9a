//! Instance detector for dreamitate: learns only from dreamed data and turns every RGB-D frame
//! into an ordered set of (label, score, amodal box, visible mask), one entry per task label.

use dreamitate_core::{BBox, Mask};

/// One relevant object in one frame, as the detector sees it.
///
/// Labels are instances (each label names exactly one object), so the detector always returns
/// one `Detection` per task label, in task order; `score` says how sure it is that the object is
/// in view, and is the confidence the re-dreaming loop compares with its threshold.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// The object's label, as in the episode's `labels` and the object bank.
    pub label: String,
    /// Confidence in `[0, 1]` that the object is visible at `bbox`.
    pub score: f32,
    /// Amodal box (the whole object, occluded parts included), clipped to the image.
    pub bbox: BBox,
    /// Visible pixels of the object, full image size.
    pub mask: Mask,
}

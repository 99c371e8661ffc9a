//! Where per-object boxes and masks come from during imitation: the sensor's own segmentation
//! (ground truth in simulation), the colour-blob baseline, or the trained detector. The blobs
//! and the detector are [`Perception`]s, the one interface the recorded demonstration is
//! perceived through too, so the demonstration's φ and the rollouts' φ are measured the same
//! way; a live view adds the simulator's segmentation, which only [`SegmentationTruth`] (an
//! evaluation baseline) reads.

use crate::error::{ImitateError, Result};
use crate::robot::{Segmentation, View};
use dreamitate_core::Episode;
use dreamitate_core::{FrameRef, ObjectObservation, Perception};
use dreamitate_detect::Detector;
use std::sync::Arc;

/// A source of object observations for one live view of the robot's camera. `Sync`, so
/// parallel rollouts share one. Every [`Perception`] is one (it sees the view's frame); the
/// simulator's segmentation is the other kind.
pub trait ObjectSource: Send + Sync {
    fn observe(&self, view: &View) -> Result<Vec<ObjectObservation>>;
}

impl<P: Perception> ObjectSource for P {
    fn observe(&self, view: &View) -> Result<Vec<ObjectObservation>> {
        Ok(Perception::observe(self, &view.frame, FrameRef::default())?)
    }
}

/// Visible masks from the view's segmentation; boxes are the masks' (visible) extents.
#[derive(Debug, Clone, Copy, Default)]
pub struct SegmentationTruth;

impl ObjectSource for SegmentationTruth {
    fn observe(&self, view: &View) -> Result<Vec<ObjectObservation>> {
        let Some(Segmentation { image, labels }) = &view.segmentation else {
            return Err(ImitateError::Config(
                "ground-truth perception needs a sensor with instance segmentation".into(),
            ));
        };
        Ok(labels
            .iter()
            .filter_map(|(&id, label)| {
                let mask = image.mask_of(id);
                let bbox = mask.bbox()?;
                Some(ObjectObservation {
                    label: label.clone(),
                    score: 1.0,
                    bbox,
                    mask,
                })
            })
            .collect())
    }
}

/// The trained detector: one detection per task label, amodal box and visible mask. A
/// detection whose box has no area (a weak peak at the image border, its box clipped to
/// nothing) counts as a miss: there is nothing to crop or measure, and the tracker bridges it.
#[derive(Debug, Clone)]
pub struct Detected(pub Arc<Detector>);

impl Detected {
    /// The detector in model folder `dir`.
    pub fn load(dir: &std::path::Path) -> Result<Self> {
        Ok(Self(Arc::new(Detector::load(dir)?)))
    }

    /// The detections of `frame` that have a box, as observations.
    pub fn observations(&self, frame: &dreamitate_core::Frame) -> Vec<ObjectObservation> {
        self.0
            .detect(frame)
            .into_iter()
            .filter(|d| d.bbox.has_area())
            .collect()
    }
}

/// The same detections for a recorded episode (object tubes, φ along a demonstration) and a
/// live rollout, so both are perceived alike.
impl Perception for Detected {
    fn observe(
        &self,
        frame: &dreamitate_core::Frame,
        _at: FrameRef,
    ) -> dreamitate_core::Result<Vec<ObjectObservation>> {
        Ok(self.observations(frame))
    }
}

/// One recorded frame of an episode as a [`View`]: the frame, its camera and, where the
/// episode has them, its instance image and instance names.
pub fn episode_view(episode: &Episode, view: usize, index: usize) -> Result<View> {
    let camera = *episode.camera(view)?;
    let frame = episode.frame(view, index)?;
    let segmentation = episode.instance(view, index)?.map(|image| Segmentation {
        image,
        labels: episode.meta().instances.clone(),
    });
    Ok(View {
        camera,
        frame,
        segmentation,
    })
}

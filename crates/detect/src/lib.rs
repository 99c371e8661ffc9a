//! Instance detector for dreamitate: learns only from dreamed data and turns every RGB-D frame
//! into an ordered set of (label, score, amodal box, visible mask), one entry per task label.
//!
//! * [`model`]: the network and why it is shaped as it is (a per-label centre/box/mask
//!   encoder–decoder instead of Mask R-CNN: labels are instances, so no anchors or NMS),
//!   declared once as a layer [`graph`] from which both the burn module and the training
//!   engine are derived;
//! * [`train`]: AdamW with warm-up and cosine decay, on-line augmentation ([`data`]), budgets in
//!   steps or minutes, checkpoints and exact `--resume` ([`store`] for the directory layout);
//!   the steps run on [`engine`], the graph's forward and backward passes over [`kernels`],
//!   with the loss of [`loss`]; or, selected by [`Trainer`], on the burn network with burn's
//!   autodiff ([`burn_train`]), the way to train on a GPU;
//! * [`sources`]: training data from the dreaming stream (default) or a dreamed COCO dataset;
//! * [`infer`]: [`Detector::load`] / [`Detector::detect`] / [`Detector::detect_batch`];
//! * [`eval`]: COCO box and mask AP per label against episodes' ground truth;
//! * [`refine`]: the paper's re-dreaming loop (crop the last confident view of an object the
//!   detector lost, add it to the bank, dream, fine-tune, repeat);
//! * [`redream_check`]: that loop measured on held-out episodes against a control fine-tuned
//!   the same steps without the new crops;
//! * [`overlay`]: pictures of detections; [`bench`]: the `detect` benchmark stage.

pub mod bench;
pub mod burn_train;
pub mod data;
pub mod engine;
pub mod error;
pub mod eval;
pub mod graph;
pub mod infer;
pub mod kernels;
pub mod loss;
pub mod model;
pub mod overlay;
pub mod redream_check;
pub mod refine;
pub mod sources;
pub mod store;
pub mod synthetic;
pub mod train;

pub use burn_train::Trainer;
pub use data::{Augment, SampleObject, SampleSource, TrainSample};
pub use error::DetectError;
pub use infer::Detector;
pub use model::ModelConfig;
pub use sources::{DatasetSource, DreamSource};
pub use train::{Budget, MaskLoss, Progress, Start, TrainConfig, TrainReport, train};

/// The device the network runs inference on: the pure-Rust flex CPU backend, or with the
/// `cuda` feature the first NVIDIA GPU. Training runs on the CPU [`engine`] by default (that
/// is what makes a detector in minutes on two cores); [`Trainer::Burn`] trains on this device
/// with burn's autodiff.
pub fn device() -> burn::tensor::Device {
    #[cfg(feature = "cuda")]
    {
        burn::tensor::Device::cuda(0)
    }
    #[cfg(not(feature = "cuda"))]
    {
        burn::tensor::Device::flex()
    }
}

/// One relevant object in one frame, as the detector sees it: the observation type every
/// perception shares (defined in core), under the name the detector's API uses.
///
/// The detector always returns one `Detection` per task label, in task order; `score` says how
/// sure it is that the object is in view.
pub use dreamitate_core::ObjectObservation as Detection;

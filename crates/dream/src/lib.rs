//! Object masks by background subtraction, the object bank, and data dreaming.
//!
//! The paper's main idea: from a background frame and a few frames in which the relevant
//! objects stand apart, cut each object out automatically ([`segment`]), keep the cut-outs in an
//! [`ObjectBank`], and "dream" as many labelled training images as a detector needs by pasting
//! transformed cut-outs onto background images ([`Dreamer`]), with amodal boxes, visible masks
//! and occlusion fractions per object, written as a COCO dataset ([`write_dataset`]) or
//! streamed from memory ([`Dreamer::sample`]).

pub mod background;
pub mod bank;
pub mod bench;
pub mod coco;
pub mod config;
pub mod dreamer;
pub mod error;
pub mod extract;
pub mod segment;

pub use background::{dilate, load_backgrounds, paint_out, resize_frame};
pub use bank::{Crop, CropSource, ObjectBank};
pub use coco::{Dataset, DatasetSummary, rle_decode, rle_encode, write_dataset};
pub use config::{DreamConfig, OcclusionPolicy};
pub use dreamer::{DreamedObject, DreamedSample, Dreamer};
pub use dreamitate_core::BBox;
pub use error::DreamError;
pub use extract::{
    Extracted, IouReport, MaskIou, add_extracted, add_instance_distractors, background_of,
    extract_from_episode, iou_against_ground_truth, leading_empty_frames,
};
pub use segment::{Background, Component, ForegroundRule, LabelSpec, SegmentConfig};

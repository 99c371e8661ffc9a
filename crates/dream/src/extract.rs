//! Object masks from a recorded episode: background subtraction over chosen frames, the crops
//! they give, and their IoU against the episode's instance ground truth where it has one.

use crate::bank::{CropSource, ObjectBank};
use crate::error::DreamError;
use crate::segment::{Component, LabelSpec, SegmentConfig, find_objects};
use dreamitate_core::{Episode, Frame};
use serde::Serialize;

/// One object found in one frame.
#[derive(Debug, Clone)]
pub struct Extracted {
    pub frame: usize,
    pub label: String,
    pub component: Component,
}

/// Finds and names the objects of each of `frames` (of view `view`) against frame
/// `background`. Fails on the first frame that does not give exactly the named objects, so a
/// caller never builds a bank from a partial result.
pub fn extract_from_episode(
    episode: &Episode,
    view: usize,
    background: usize,
    frames: &[usize],
    spec: &LabelSpec,
    cfg: &SegmentConfig,
) -> Result<Vec<Extracted>, DreamError> {
    if frames.is_empty() {
        return Err(DreamError::Invalid("no object frames given".into()));
    }
    if frames.contains(&background) {
        return Err(DreamError::Invalid(format!(
            "frame {background} is the background frame; pick other frames for the objects"
        )));
    }
    let bg = episode.frame(view, background)?;
    let mut out = Vec::new();
    for &f in frames {
        let frame = episode.frame(view, f)?;
        let found = find_objects(&bg, &frame, spec, cfg)
            .map_err(|e| DreamError::Invalid(format!("frame {f}: {e}")))?;
        out.extend(found.into_iter().map(|(label, component)| Extracted {
            frame: f,
            label,
            component,
        }));
    }
    Ok(out)
}

/// Adds every extracted object to `bank` as a crop from its episode frame.
pub fn add_extracted(
    bank: &mut ObjectBank,
    episode: &Episode,
    view: usize,
    extracted: &[Extracted],
    allow_border: bool,
) -> Result<(), DreamError> {
    let mut cache: Option<(usize, Frame)> = None;
    for e in extracted {
        if cache.as_ref().map(|(f, _)| *f) != Some(e.frame) {
            cache = Some((e.frame, episode.frame(view, e.frame)?));
        }
        let Some((_, frame)) = cache.as_ref() else {
            continue;
        };
        let source = CropSource::episode_frame(episode.dir(), view, e.frame);
        let mask = &e.component.mask;
        let added = if allow_border {
            bank.add_crop_allowing_border(&e.label, frame, mask, source)
        } else {
            bank.add_crop(&e.label, frame, mask, source)
        };
        added.map_err(|err| DreamError::Invalid(format!("frame {}: {err}", e.frame)))?;
    }
    Ok(())
}

/// IoU of one found mask against the ground-truth instance mask of its label.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MaskIou {
    pub frame: usize,
    pub label: String,
    pub iou: f64,
    pub area: usize,
    pub truth_area: usize,
}

/// Per-object IoU and their mean.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IouReport {
    pub objects: Vec<MaskIou>,
    pub mean: f64,
    pub min: f64,
}

/// Compares each extracted mask with the episode's instance ground truth (`cam<k>/instance`
/// mapped to labels by `episode.json`'s `instances`). Errors where the episode has none.
pub fn iou_against_ground_truth(
    episode: &Episode,
    view: usize,
    extracted: &[Extracted],
) -> Result<IouReport, DreamError> {
    let mut objects = Vec::new();
    for e in extracted {
        let inst = episode.instance(view, e.frame)?.ok_or_else(|| {
            DreamError::Invalid(format!(
                "frame {} has no instance ground truth to compare with",
                e.frame
            ))
        })?;
        let id = episode.meta().instance_id(&e.label).ok_or_else(|| {
            DreamError::Invalid(format!(
                "label '{}' is not among the episode's instances ({})",
                e.label,
                episode
                    .meta()
                    .instances
                    .values()
                    .cloned()
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        })?;
        let truth = inst.mask_of(id);
        objects.push(MaskIou {
            frame: e.frame,
            label: e.label.clone(),
            iou: e.component.mask.iou(&truth)?,
            area: e.component.area,
            truth_area: truth.area(),
        });
    }
    let mean = objects.iter().map(|o| o.iou).sum::<f64>() / objects.len().max(1) as f64;
    let min = objects.iter().map(|o| o.iou).fold(f64::INFINITY, f64::min);
    Ok(IouReport {
        objects,
        mean,
        min: if min.is_finite() { min } else { 0.0 },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::demo_scene;
    use dreamitate_core::{
        Camera, EpisodeMeta, EpisodeWriter, FrameRecord, InstanceImage, Intrinsics, Pose, ViewMeta,
    };

    #[test]
    fn episode_objects_match_ground_truth_and_fill_a_bank() {
        let (bg, objects, masks) = demo_scene(160, 120);
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("ep");
        let view = ViewMeta {
            name: "default".into(),
            camera: Camera {
                intrinsics: Intrinsics::from_fov_y(160, 120, 60.0),
                pose: Pose::IDENTITY,
                depth_scale: 0.001,
            },
        };
        let w = EpisodeWriter::create(&dir, vec![view], false).unwrap();
        let mut inst = InstanceImage::new(160, 120);
        for (k, (_, m)) in masks.iter().enumerate() {
            for (x, y) in m.pixels() {
                inst.set(x, y, k as u16 + 1);
            }
        }
        w.write_frame(0, 0, &bg, Some(&InstanceImage::new(160, 120)))
            .unwrap();
        w.write_frame(0, 1, &objects, Some(&inst)).unwrap();
        let labels: Vec<String> = masks.iter().map(|(l, _)| l.clone()).collect();
        let mut meta = EpisodeMeta::new("background", labels.clone(), vec![]);
        for (k, l) in labels.iter().enumerate() {
            meta.instances.insert(k as u16 + 1, l.clone());
        }
        for i in 0..2 {
            meta.frames.push(FrameRecord {
                time: i as f64,
                step: 0,
                objects: vec![],
            });
        }
        let ep = w.finish(meta).unwrap();
        let spec = LabelSpec::LeftToRight(labels.clone());
        let found =
            extract_from_episode(&ep, 0, 0, &[1], &spec, &SegmentConfig::default()).unwrap();
        let report = iou_against_ground_truth(&ep, 0, &found).unwrap();
        assert_eq!(report.objects.len(), 3);
        assert!(report.min > 0.97, "{report:?}");
        let mut bank = ObjectBank::new();
        add_extracted(&mut bank, &ep, 0, &found, false).unwrap();
        assert_eq!(bank.labels(), labels.as_slice());
        assert_eq!(
            bank.crops()[1].source,
            CropSource::episode_frame(&dir, 0, 1)
        );
        let err =
            extract_from_episode(&ep, 0, 0, &[0], &spec, &SegmentConfig::default()).unwrap_err();
        assert!(err.to_string().contains("background frame"), "{err}");
    }
}

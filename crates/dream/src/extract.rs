//! Object masks from a recorded episode: background subtraction over chosen frames, the crops
//! they give, and their IoU against the episode's instance ground truth where it has one.

use crate::bank::{CropSource, ObjectBank};
use crate::error::DreamError;
use crate::segment::{Background, Component, LabelSpec, SegmentConfig, components, find_objects};
use dreamitate_core::{DepthNoise, Episode, Frame, Recording};
use serde::Serialize;

/// One object found in one frame.
#[derive(Debug, Clone)]
pub struct Extracted {
    pub frame: usize,
    pub label: String,
    pub component: Component,
}

/// The background model of frames `frames` (of view `view`) of a recording, the empty scene:
/// their per-pixel median and spread, with the published depth noise of the sensor the view's
/// camera record names (none where it names none, or the ideal sensor).
pub fn background_of(
    episode: &Recording,
    view: usize,
    frames: &[usize],
) -> Result<Background, DreamError> {
    if frames.is_empty() {
        return Err(DreamError::Invalid(
            "no background frames given (frames of the empty scene)".into(),
        ));
    }
    let shown: Vec<Frame> = frames
        .iter()
        .map(|&f| episode.frame(view, f))
        .collect::<Result<_, _>>()?;
    Background::new(&shown, sensor_noise(episode, view))
}

/// The published depth noise of the sensor view `view`'s camera record names, if any.
fn sensor_noise(episode: &Recording, view: usize) -> Option<DepthNoise> {
    episode
        .meta()
        .views
        .get(view)
        .and_then(|v| v.sensor)
        .and_then(|s| s.model.depth_noise())
}

/// Most leading frames [`leading_empty_frames`] looks at.
pub const MAX_LEADING_EMPTY: usize = 60;

/// How many frames the recording starts with that show the empty scene (at least 1, frame 0
/// taken as empty, at most [`MAX_LEADING_EMPTY`]): frame k counts as empty while background
/// subtraction against the frames before it finds no object in it. The default background of a
/// recording that shows a still, empty table for a moment before the objects are placed, as
/// one records it with a real camera; without such frames it is frame 0 alone.
pub fn leading_empty_frames(
    episode: &Recording,
    view: usize,
    cfg: &SegmentConfig,
) -> Result<usize, DreamError> {
    let mut shown = vec![episode.frame(view, 0)?];
    let noise = sensor_noise(episode, view);
    while shown.len() < episode.num_frames().min(MAX_LEADING_EMPTY) {
        let next = episode.frame(view, shown.len())?;
        let bg = Background::new(&shown, noise)?;
        if !components(&bg, &next, cfg)?.is_empty() {
            break;
        }
        shown.push(next);
    }
    Ok(shown.len())
}

/// Finds and names the objects of each of `frames` (of view `view`) against the empty scene of
/// frames `background` (one or more: see [`background_of`]). `spec` names the objects of the
/// first object frame (left to right, or by pixel seeds); in later frames, where the objects
/// stand elsewhere, each object takes the name of the first-frame object it looks most like
/// (colour histograms, best one-to-one assignment). Fails on the first frame that does not
/// give exactly the named objects, so a caller never builds a bank from a partial result.
pub fn extract_from_episode(
    episode: &Recording,
    view: usize,
    background: &[usize],
    frames: &[usize],
    spec: &LabelSpec,
    cfg: &SegmentConfig,
) -> Result<Vec<Extracted>, DreamError> {
    let Some((&first, rest)) = frames.split_first() else {
        return Err(DreamError::Invalid("no object frames given".into()));
    };
    if let Some(f) = frames.iter().find(|f| background.contains(f)) {
        return Err(DreamError::Invalid(format!(
            "frame {f} is a background frame; pick other frames for the objects"
        )));
    }
    let bg = background_of(episode, view, background)?;
    let frame = episode.frame(view, first)?;
    let named = find_objects(&bg, &frame, spec, cfg)
        .map_err(|e| DreamError::Invalid(format!("frame {first}: {e}")))?;
    if named.len() > MAX_MATCHED {
        return Err(DreamError::Invalid(format!(
            "{} objects named; matching across frames supports at most {MAX_MATCHED}, so \
             build the bank from one frame at a time",
            named.len()
        )));
    }
    let reference: Vec<Histogram> = named
        .iter()
        .map(|(_, c)| histogram(&frame, &c.mask))
        .collect();
    let labels: Vec<String> = named.iter().map(|(l, _)| l.clone()).collect();
    let mut out: Vec<Extracted> = named
        .into_iter()
        .map(|(label, component)| Extracted {
            frame: first,
            label,
            component,
        })
        .collect();
    for &f in rest {
        let frame = episode.frame(view, f)?;
        // Same object count as the first frame, checked with the same clear error.
        let anonymous = LabelSpec::LeftToRight(labels.clone());
        let found = find_objects(&bg, &frame, &anonymous, cfg)
            .map_err(|e| DreamError::Invalid(format!("frame {f}: {e}")))?;
        let hists: Vec<Histogram> = found
            .iter()
            .map(|(_, c)| histogram(&frame, &c.mask))
            .collect();
        let assignment = best_assignment(&reference, &hists);
        for (k, (_, component)) in found.into_iter().enumerate() {
            out.push(Extracted {
                frame: f,
                label: labels[assignment[k]].clone(),
                component,
            });
        }
    }
    Ok(out)
}

/// Most objects matched across frames (the assignment tries every permutation: 8! = 40 320).
const MAX_MATCHED: usize = 8;

/// Normalised 4×4×4 RGB histogram of the masked pixels.
type Histogram = [f32; 64];

fn histogram(frame: &Frame, mask: &dreamitate_core::Mask) -> Histogram {
    let mut h = [0.0f32; 64];
    let mut n = 0.0f32;
    for (x, y) in mask.pixels() {
        let p = frame.rgb().get_pixel(x, y).0;
        h[(p[0] as usize >> 6) * 16 + (p[1] as usize >> 6) * 4 + (p[2] as usize >> 6)] += 1.0;
        n += 1.0;
    }
    h.iter_mut().for_each(|v| *v /= n.max(1.0));
    h
}

/// Bhattacharyya distance-like dissimilarity in [0, 1].
fn dissimilarity(a: &Histogram, b: &Histogram) -> f32 {
    1.0 - a.iter().zip(b).map(|(p, q)| (p * q).sqrt()).sum::<f32>()
}

/// For each of `found`, the index of its reference, minimising the total dissimilarity over
/// one-to-one assignments (both lists have the same length).
fn best_assignment(reference: &[Histogram], found: &[Histogram]) -> Vec<usize> {
    let n = found.len();
    let cost: Vec<Vec<f32>> = found
        .iter()
        .map(|f| reference.iter().map(|r| dissimilarity(f, r)).collect())
        .collect();
    let total = |p: &[usize]| p.iter().enumerate().map(|(i, &r)| cost[i][r]).sum::<f32>();
    let mut perm: Vec<usize> = (0..n).collect();
    let (mut best_cost, mut best) = (total(&perm), perm.clone());
    // Heap's algorithm over all permutations.
    let mut c = vec![0usize; n];
    let mut i = 0;
    while i < n {
        if c[i] < i {
            if i % 2 == 0 {
                perm.swap(0, i);
            } else {
                perm.swap(c[i], i);
            }
            let t = total(&perm);
            if t < best_cost {
                best_cost = t;
                best.clone_from(&perm);
            }
            c[i] += 1;
            i = 0;
        } else {
            c[i] = 0;
            i += 1;
        }
    }
    best
}

/// Adds every extracted object to `bank` as a crop from its episode frame.
pub fn add_extracted(
    bank: &mut ObjectBank,
    episode: &Recording,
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

/// Cuts scene parts other than the task's objects — the arm or hand, distractor objects,
/// occluder panels — out of an episode's frames by its instance ground truth and adds them to
/// `bank` as distractors (pasted into dreamed images, never labelled).
///
/// Why: the empty background frames that dreaming pastes onto show the arm only at rest, and
/// none of the clutter of a demonstration, so a detector trained on them has never been told
/// that a white arm beside the white bowl, or a grey panel cut across the cube, is not an
/// object. Parts are chosen by instance name: a name is taken when it equals one of `parts`
/// or starts with it (`distractor_` takes every distractor). Instances that are labels of the
/// bank, or hidden to fewer than `min_pixels` pixels, are skipped; a part may touch the image
/// border (the arm always does). Returns how many crops were added.
pub fn add_instance_distractors(
    bank: &mut ObjectBank,
    episode: &Episode,
    view: usize,
    frames: &[usize],
    parts: &[String],
    min_pixels: usize,
) -> Result<usize, DreamError> {
    let meta = episode.meta();
    let wanted: Vec<(u16, &String)> = meta
        .instances
        .iter()
        .filter(|(_, name)| {
            !bank.labels().contains(name) && parts.iter().any(|p| name.starts_with(p.as_str()))
        })
        .map(|(&id, name)| (id, name))
        .collect();
    if wanted.is_empty() {
        return Err(DreamError::Invalid(format!(
            "{}: no instance is named like {parts:?} (instances: {})",
            episode.dir().display(),
            meta.instances
                .values()
                .cloned()
                .collect::<Vec<_>>()
                .join(", ")
        )));
    }
    let mut added = 0;
    for &f in frames {
        let inst = episode.instance(view, f)?.ok_or_else(|| {
            DreamError::Invalid(format!(
                "{}: frame {f} has no instance image",
                episode.dir().display()
            ))
        })?;
        let frame = episode.frame(view, f)?;
        for &(id, name) in &wanted {
            let mask = inst.mask_of(id);
            if mask.area() < min_pixels.max(1) {
                continue;
            }
            let source = CropSource::episode_frame(episode.dir(), view, f);
            bank.add_distractor(name, &frame, &mask, source)?;
            added += 1;
        }
    }
    Ok(added)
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
            sensor: None,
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
        // Frame 2: the objects mirrored left-right, so left-to-right order is reversed and
        // only appearance can name them.
        let (mut rgb2, mut depth2) = bg.clone().into_parts();
        let mut inst2 = InstanceImage::new(160, 120);
        for (k, (_, m)) in masks.iter().enumerate() {
            for (x, y) in m.pixels() {
                rgb2.put_pixel(159 - x, y, *objects.rgb().get_pixel(x, y));
                depth2.set(159 - x, y, objects.depth().get(x, y));
                inst2.set(159 - x, y, k as u16 + 1);
            }
        }
        let mirrored = Frame::new(rgb2, depth2).unwrap();
        w.write_frame(0, 2, &mirrored, Some(&inst2)).unwrap();
        let labels: Vec<String> = masks.iter().map(|(l, _)| l.clone()).collect();
        let mut meta = EpisodeMeta::new("background", labels.clone(), vec![]);
        for (k, l) in labels.iter().enumerate() {
            meta.instances.insert(k as u16 + 1, l.clone());
        }
        for i in 0..3 {
            meta.frames.push(FrameRecord {
                time: i as f64,
                step: 0,
                objects: vec![],
            });
        }
        let ep = w.finish(meta).unwrap();
        let spec = LabelSpec::LeftToRight(labels.clone());
        let found = extract_from_episode(
            &ep.recording(),
            0,
            &[0],
            &[1, 2],
            &spec,
            &SegmentConfig::default(),
        )
        .unwrap();
        let report = iou_against_ground_truth(&ep, 0, &found).unwrap();
        assert_eq!(report.objects.len(), 6);
        assert_eq!(found[3].frame, 2);
        assert_eq!(
            found[3].label, labels[2],
            "leftmost in frame 2 is the rightmost of frame 1"
        );
        assert!(report.min > 0.97, "{report:?}");
        let mut bank = ObjectBank::new();
        add_extracted(&mut bank, &ep.recording(), 0, &found, false).unwrap();
        assert_eq!(bank.labels(), labels.as_slice());
        assert_eq!(bank.crops().len(), 6);
        assert_eq!(
            bank.crops()[1].source,
            CropSource::episode_frame(&dir, 0, 1)
        );
        let err = extract_from_episode(
            &ep.recording(),
            0,
            &[0],
            &[0],
            &spec,
            &SegmentConfig::default(),
        )
        .unwrap_err();
        assert!(err.to_string().contains("a background frame"), "{err}");
        // The recording starts with one empty frame: frame 1 shows the objects.
        let cfg = SegmentConfig::default();
        assert_eq!(leading_empty_frames(&ep.recording(), 0, &cfg).unwrap(), 1);

        // The same episode's instances cut as distractors: the bank's labels are skipped, so
        // naming every instance takes none of them; naming one takes it in both frames.
        let mut with_parts = bank.clone();
        let everything: Vec<String> = labels.clone();
        let none = add_instance_distractors(&mut with_parts, &ep, 0, &[1, 2], &everything, 1);
        assert!(none.unwrap_err().to_string().contains("no instance"));
        let mut fresh = ObjectBank::new();
        let n = add_instance_distractors(&mut fresh, &ep, 0, &[1, 2], &labels[..1], 1).unwrap();
        assert_eq!(n, 2);
        assert_eq!(fresh.distractors().count(), 2);
        assert!(fresh.labels().is_empty());
        assert_eq!(fresh.crops()[0].area(), masks[0].1.area());
    }
}

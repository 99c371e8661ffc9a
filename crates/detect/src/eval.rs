//! COCO evaluation: box and mask AP, AP50, AP75 per label (computed by `hotcoco`, whose
//! matching and interpolation follow pycocotools), plus the amodal box IoU of objects by how
//! much of them is hidden.
//!
//! Ground truth comes from episodes: the amodal box of each object per view from
//! `episode.json`, the visible mask from the instance image. An object with only a trace in
//! view (fewer than [`MIN_VISIBLE_PIXELS`](crate::data::MIN_VISIBLE_PIXELS) pixels) is an
//! "ignore" region, as COCO treats crowds: finding it is not rewarded and not punished.

use crate::Detection;
use crate::data::MIN_VISIBLE_PIXELS;
use crate::error::DetectError;
use crate::infer::Detector;
use dreamitate_core::{BBox, Episode, EpisodeMeta, Mask};
use hotcoco::params::IouType;
use hotcoco::types::{Annotation, Category, Dataset, Image, Segmentation};
use hotcoco::{COCO, COCOeval};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Reads a figure that JSON holds as `null`: serde_json writes NaN (an empty occlusion bin, a
/// label never seen) as `null`, so a report read back gets its NaN again.
fn nan_from_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// One ground-truth object in one image.
#[derive(Debug, Clone, PartialEq)]
pub struct GtObject {
    /// Index of the image in the evaluation set.
    pub image: usize,
    /// Index of the label.
    pub label: usize,
    /// Amodal box, clipped to the image.
    pub bbox: BBox,
    /// Visible pixels.
    pub mask: Mask,
    /// Estimated fraction of the object that is hidden (see [`from_episodes`]).
    pub occluded_fraction: f32,
}

/// Ground truth and detections of an evaluation set, in memory.
#[derive(Debug, Clone, Default)]
pub struct EvalSet {
    pub labels: Vec<String>,
    /// `(width, height)` per image.
    pub images: Vec<(u32, u32)>,
    pub gt: Vec<GtObject>,
    /// One detection list per image (in label order, as the detector returns them).
    pub detections: Vec<Vec<Detection>>,
}

/// AP figures of one label (or of all labels together).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ApRow {
    pub label: String,
    /// Ground-truth objects of this label (ignore regions not counted).
    pub objects: usize,
    #[serde(deserialize_with = "nan_from_null")]
    pub box_ap: f64,
    #[serde(deserialize_with = "nan_from_null")]
    pub box_ap50: f64,
    #[serde(deserialize_with = "nan_from_null")]
    pub box_ap75: f64,
    #[serde(deserialize_with = "nan_from_null")]
    pub mask_ap: f64,
    #[serde(deserialize_with = "nan_from_null")]
    pub mask_ap50: f64,
    #[serde(deserialize_with = "nan_from_null")]
    pub mask_ap75: f64,
    /// Mean IoU of the predicted box with the amodal box, over objects at most half hidden.
    #[serde(deserialize_with = "nan_from_null")]
    pub amodal_iou_half_occluded: f64,
    /// Objects that entered the amodal IoU mean.
    pub amodal_objects: usize,
}

/// How well objects hidden by a given amount are found, over all labels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OcclusionRow {
    /// Occluded fraction range `(lo, hi]` (the first bin includes 0).
    pub occluded_from: f32,
    pub occluded_to: f32,
    /// Ground-truth objects in the bin (ignore regions not counted).
    pub objects: usize,
    /// Mean IoU of the label's predicted box with the amodal box (0 where none was returned).
    #[serde(deserialize_with = "nan_from_null")]
    pub mean_amodal_iou: f64,
    /// Fraction of objects whose predicted box overlaps the amodal box with IoU ≥ 0.5.
    #[serde(deserialize_with = "nan_from_null")]
    pub found_iou50: f64,
    /// Fraction found with IoU ≥ 0.5 *and* a score ≥ 0.5 (what the re-dreaming loop trusts).
    #[serde(deserialize_with = "nan_from_null")]
    pub found_confident: f64,
}

/// Upper edges of the occlusion bins of [`EvalReport::by_occlusion`].
pub const OCCLUSION_BINS: [f32; 5] = [0.1, 0.3, 0.5, 0.7, 1.0];

/// The evaluation of a detector on a set of images.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    pub images: usize,
    pub per_label: Vec<ApRow>,
    pub overall: ApRow,
    /// Amodal IoU and recall by how much of the object is hidden.
    #[serde(default)]
    pub by_occlusion: Vec<OcclusionRow>,
}

/// The mask in COCO compressed RLE, by the dataset writer's encoder so ground truth, dreamed
/// labels and predictions share one codec.
fn rle_of(mask: &Mask) -> Segmentation {
    Segmentation::CompressedRle {
        size: [mask.height(), mask.width()],
        counts: dreamitate_dream::rle_encode(mask),
    }
}

fn bbox_f64(b: &BBox) -> [f64; 4] {
    [b.x as f64, b.y as f64, b.w as f64, b.h as f64]
}

impl EvalSet {
    fn check(&self) -> Result<(), DetectError> {
        if self.detections.len() != self.images.len() {
            return Err(DetectError::Eval(format!(
                "{} images but {} detection lists",
                self.images.len(),
                self.detections.len()
            )));
        }
        if let Some(g) = self
            .gt
            .iter()
            .find(|g| g.image >= self.images.len() || g.label >= self.labels.len())
        {
            return Err(DetectError::Eval(format!(
                "ground truth refers to image {} / label {} outside the set",
                g.image, g.label
            )));
        }
        Ok(())
    }

    /// The ground truth as a COCO dataset (category ids are label index + 1, image ids image
    /// index + 1).
    pub fn coco_ground_truth(&self) -> Result<Dataset, DetectError> {
        self.check()?;
        let mut annotations = Vec::new();
        for (i, g) in self.gt.iter().enumerate() {
            let visible = g.mask.area();
            let ignore = visible < MIN_VISIBLE_PIXELS;
            annotations.push(Annotation {
                id: i as u64 + 1,
                image_id: g.image as u64 + 1,
                category_id: g.label as u64 + 1,
                bbox: Some(bbox_f64(&g.bbox)),
                area: Some(if ignore {
                    g.bbox.area() as f64
                } else {
                    visible as f64
                }),
                segmentation: Some(rle_of(&g.mask)),
                iscrowd: ignore,
                ..Default::default()
            });
        }
        Ok(Dataset {
            images: self
                .images
                .iter()
                .enumerate()
                .map(|(i, &(width, height))| Image {
                    id: i as u64 + 1,
                    file_name: format!("{i:06}.png"),
                    width,
                    height,
                    ..Default::default()
                })
                .collect(),
            annotations,
            categories: self
                .labels
                .iter()
                .enumerate()
                .map(|(i, l)| Category {
                    id: i as u64 + 1,
                    name: l.clone(),
                    ..Default::default()
                })
                .collect(),
            ..Default::default()
        })
    }

    /// The detections as COCO results (one per label per image, with score and RLE mask).
    pub fn coco_results(&self) -> Result<Vec<Annotation>, DetectError> {
        self.check()?;
        let mut out = Vec::new();
        for (i, dets) in self.detections.iter().enumerate() {
            for d in dets {
                let Some(label) = self.labels.iter().position(|l| *l == d.label) else {
                    return Err(DetectError::Eval(format!("unknown label '{}'", d.label)));
                };
                out.push(Annotation {
                    id: out.len() as u64 + 1,
                    image_id: i as u64 + 1,
                    category_id: label as u64 + 1,
                    bbox: Some(bbox_f64(&d.bbox)),
                    area: Some(d.mask.area() as f64),
                    segmentation: Some(rle_of(&d.mask)),
                    score: Some(d.score as f64),
                    ..Default::default()
                });
            }
        }
        Ok(out)
    }

    /// Box and mask AP per label and overall, and the amodal IoU of lightly occluded objects.
    pub fn evaluate(&self) -> Result<EvalReport, DetectError> {
        let gt = COCO::from_dataset(self.coco_ground_truth()?);
        let results = self.coco_results()?;
        let dt = if results.is_empty() {
            COCO::from_dataset(Dataset {
                images: gt.dataset.images.clone(),
                categories: gt.dataset.categories.clone(),
                ..Default::default()
            })
        } else {
            gt.load_res_anns(results)
                .map_err(|e| DetectError::Eval(e.to_string()))?
        };
        let gt = std::sync::Arc::new(gt);
        let dt = std::sync::Arc::new(dt);
        let stats = |iou: IouType, cats: Vec<u64>| -> Result<[f64; 3], DetectError> {
            let mut ev = COCOeval::new(gt.clone(), dt.clone(), iou);
            ev.params.cat_ids = cats;
            ev.evaluate()
                .map_err(|e| DetectError::Eval(e.to_string()))?;
            ev.accumulate();
            ev.summarize_lines();
            let s = ev
                .stats()
                .ok_or_else(|| DetectError::Eval("no statistics computed".into()))?;
            // COCO reports -1 where a category has no ground truth; keep it as "not computed".
            Ok([s[0], s[1], s[2]])
        };
        let row = |name: &str, cats: Vec<u64>, filter: &dyn Fn(&GtObject) -> bool| {
            let b = stats(IouType::Bbox, cats.clone())?;
            let m = stats(IouType::Segm, cats)?;
            let counted: Vec<&GtObject> = self
                .gt
                .iter()
                .filter(|g| filter(g) && g.mask.area() >= MIN_VISIBLE_PIXELS)
                .collect();
            let half: Vec<f64> = counted
                .iter()
                .filter(|g| g.occluded_fraction <= 0.5)
                .map(|g| self.match_of(g).0)
                .collect();
            Ok::<_, DetectError>(ApRow {
                label: name.to_owned(),
                objects: counted.len(),
                box_ap: b[0],
                box_ap50: b[1],
                box_ap75: b[2],
                mask_ap: m[0],
                mask_ap50: m[1],
                mask_ap75: m[2],
                amodal_iou_half_occluded: if half.is_empty() {
                    f64::NAN
                } else {
                    half.iter().sum::<f64>() / half.len() as f64
                },
                amodal_objects: half.len(),
            })
        };
        let per_label = (0..self.labels.len())
            .map(|l| {
                row(&self.labels[l], vec![l as u64 + 1], &|g: &GtObject| {
                    g.label == l
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let overall = row("all", Vec::new(), &|_| true)?;
        Ok(EvalReport {
            images: self.images.len(),
            per_label,
            overall,
            by_occlusion: self.by_occlusion(),
        })
    }

    /// IoU of the detection of `g`'s label with `g`'s amodal box, and its score (0 and 0 where
    /// the detector returned nothing for the label).
    fn match_of(&self, g: &GtObject) -> (f64, f32) {
        self.detections[g.image]
            .iter()
            .find(|d| d.label == self.labels[g.label])
            .map_or((0.0, 0.0), |d| (d.bbox.iou(&g.bbox) as f64, d.score))
    }

    fn by_occlusion(&self) -> Vec<OcclusionRow> {
        let mut lo = 0.0;
        OCCLUSION_BINS
            .iter()
            .map(|&hi| {
                let in_bin: Vec<(f64, f32)> = self
                    .gt
                    .iter()
                    .filter(|g| {
                        g.mask.area() >= MIN_VISIBLE_PIXELS
                            && (g.occluded_fraction > lo || lo == 0.0)
                            && g.occluded_fraction <= hi
                    })
                    .map(|g| self.match_of(g))
                    .collect();
                // An empty bin reads NaN ("not computed"), like an empty amodal IoU mean.
                let n = if in_bin.is_empty() {
                    f64::NAN
                } else {
                    in_bin.len() as f64
                };
                let row = OcclusionRow {
                    occluded_from: lo,
                    occluded_to: hi,
                    objects: in_bin.len(),
                    mean_amodal_iou: in_bin.iter().map(|m| m.0).sum::<f64>() / n,
                    found_iou50: in_bin.iter().filter(|m| m.0 >= 0.5).count() as f64 / n,
                    found_confident: in_bin.iter().filter(|m| m.0 >= 0.5 && m.1 >= 0.5).count()
                        as f64
                        / n,
                };
                lo = hi;
                row
            })
            .collect()
    }

    /// Writes the detections as a COCO results JSON file.
    pub fn write_results(&self, path: &Path) -> Result<(), DetectError> {
        dreamitate_core::io::write_json(path, &self.coco_results_json()?)?;
        Ok(())
    }

    /// The detections as COCO results JSON (what [`EvalSet::write_results`] writes).
    pub fn coco_results_json(&self) -> Result<serde_json::Value, DetectError> {
        let results: Vec<serde_json::Value> = self
            .coco_results()?
            .into_iter()
            .map(|a| {
                serde_json::json!({
                    "image_id": a.image_id,
                    "category_id": a.category_id,
                    "bbox": a.bbox,
                    "score": a.score,
                    "segmentation": a.segmentation,
                })
            })
            .collect();
        Ok(serde_json::Value::Array(results))
    }
}

/// Runs `detector` over every frame of every view of the episodes and collects the ground
/// truth of its labels.
///
/// A detector may know more labels than an episode's task (one detector over the merged bank
/// of several tasks): in each episode only the task's labels are asked for, as a task run
/// would, so a red-cube detection in a ring-on-tower scene is neither a hit nor a false
/// positive.
///
/// The occluded fraction is one minus the visible area over the object's whole silhouette where
/// the recording stores that area (`amodal_mask_area` in `episode.json`'s extras, see
/// [`recorded_silhouette_area`]); older episodes, and real ones, fall back to the largest
/// visible area of that object in the episode and view (the camera is fixed, so an unoccluded
/// view of the object is about its largest). The fallback calls a held cube whose top the
/// gripper always hides "unoccluded" in its least hidden frame.
pub fn from_episodes(detector: &Detector, episodes: &[&Path]) -> Result<EvalSet, DetectError> {
    let labels = detector.labels().to_vec();
    let mut set = EvalSet {
        labels: labels.clone(),
        ..Default::default()
    };
    for dir in episodes {
        let ep = Episode::open(dir)?;
        let meta = ep.meta();
        for view in 0..ep.num_views() {
            let mut view_gt: Vec<GtObject> = Vec::new();
            // Per entry of `view_gt`: its whole silhouette's area where the recording has it.
            let mut silhouettes: Vec<Option<f64>> = Vec::new();
            for i in 0..ep.num_frames() {
                let Some(inst) = ep.instance(view, i)? else {
                    continue;
                };
                let frame = ep.frame(view, i)?;
                let image = set.images.len();
                set.images.push((frame.width(), frame.height()));
                let mut dets = detector.detect(&frame);
                dets.retain(|d| meta.labels.contains(&d.label));
                set.detections.push(dets);
                for (l, label) in labels.iter().enumerate() {
                    let Some(rec) = meta.frames[i].objects.iter().find(|o| o.label == *label)
                    else {
                        continue;
                    };
                    let Some(bbox) = rec.amodal_bbox.get(view).copied().flatten() else {
                        continue;
                    };
                    let id = meta.instance_id(label).unwrap_or(rec.instance_id);
                    silhouettes.push(recorded_silhouette_area(meta, i, label, view));
                    view_gt.push(GtObject {
                        image,
                        label: l,
                        bbox: bbox.clip(frame.width(), frame.height()),
                        mask: inst.mask_of(id),
                        occluded_fraction: 0.0,
                    });
                }
            }
            for l in 0..labels.len() {
                let of_label: Vec<usize> = (0..view_gt.len())
                    .filter(|&j| view_gt[j].label == l)
                    .collect();
                let visible: Vec<usize> =
                    of_label.iter().map(|&j| view_gt[j].mask.area()).collect();
                let whole: Vec<Option<f64>> = of_label.iter().map(|&j| silhouettes[j]).collect();
                for (&j, f) in of_label.iter().zip(occluded_fractions(&visible, &whole)) {
                    view_gt[j].occluded_fraction = f;
                }
            }
            set.gt.extend(view_gt);
        }
    }
    if set.images.is_empty() {
        return Err(DetectError::Eval(
            "no frames with ground-truth instance images in the episodes".into(),
        ));
    }
    Ok(set)
}

/// The area in pixels of the whole silhouette of task object `label` in frame `frame` of view
/// `view`, as if nothing stood in front of it, where the recording stores it (simulated
/// recordings do: `amodal_mask_area[frame][task index][view]` in the extras); `None` otherwise,
/// or where the entry is missing or not a number.
pub fn recorded_silhouette_area(
    meta: &EpisodeMeta,
    frame: usize,
    label: &str,
    view: usize,
) -> Option<f64> {
    let k = meta.labels.iter().position(|l| l == label)?;
    meta.extra
        .get("amodal_mask_area")?
        .get(frame)?
        .get(k)?
        .get(view)?
        .as_f64()
}

/// Hidden fraction of each of one object's ground-truth instances in one view, from their
/// visible areas and (where known) whole silhouette areas: `1 - visible / whole`, clamped to
/// [0, 1]; an instance without a known, positive silhouette area is measured against the
/// largest visible area of the object.
pub fn occluded_fractions(visible: &[usize], whole: &[Option<f64>]) -> Vec<f32> {
    let largest = visible.iter().copied().max().unwrap_or(0).max(1) as f64;
    visible
        .iter()
        .enumerate()
        .map(|(j, &v)| {
            let full = match whole.get(j).copied().flatten() {
                Some(w) if w > 0.0 => w,
                _ => largest,
            };
            (1.0 - v as f64 / full).clamp(0.0, 1.0) as f32
        })
        .collect()
}

/// A fixed-width table of the report, for the terminal.
pub fn format_table(report: &EvalReport) -> String {
    let mut s = format!(
        "{:<16} {:>5} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7} {:>9}\n",
        "label", "objs", "boxAP", "AP50", "AP75", "maskAP", "AP50", "AP75", "amodalIoU"
    );
    for r in report
        .per_label
        .iter()
        .chain(std::iter::once(&report.overall))
    {
        s.push_str(&format!(
            "{:<16} {:>5} {:>7.3} {:>7.3} {:>7.3} {:>7.3} {:>7.3} {:>7.3} {:>9.3}\n",
            r.label,
            r.objects,
            r.box_ap,
            r.box_ap50,
            r.box_ap75,
            r.mask_ap,
            r.mask_ap50,
            r.mask_ap75,
            r.amodal_iou_half_occluded
        ));
    }
    if !report.by_occlusion.is_empty() {
        s.push_str(&format!(
            "\n{:<16} {:>5} {:>9} {:>9} {:>11}\n",
            "occluded", "objs", "amodalIoU", "IoU>=0.5", "+score>=0.5"
        ));
        for r in &report.by_occlusion {
            s.push_str(&format!(
                "{:<16} {:>5} {:>9.3} {:>9.3} {:>11.3}\n",
                format!(
                    "{:.0}-{:.0} %",
                    100.0 * r.occluded_from,
                    100.0 * r.occluded_to
                ),
                r.objects,
                r.mean_amodal_iou,
                r.found_iou50,
                r.found_confident
            ));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn occluded_fraction_uses_the_recorded_silhouette_and_falls_back_to_the_largest_view() {
        // Three frames of one object: 60, 90 and 30 visible pixels of a 120-pixel silhouette.
        let visible = [60, 90, 30];
        let known = [Some(120.0), Some(120.0), Some(120.0)];
        assert_eq!(occluded_fractions(&visible, &known), vec![0.5, 0.25, 0.75]);
        // Without silhouettes the least hidden frame counts as whole.
        let none = [None, None, None];
        let close = |got: Vec<f32>, want: &[f64]| {
            got.len() == want.len()
                && got
                    .iter()
                    .zip(want)
                    .all(|(g, w)| (*g as f64 - w).abs() < 1e-6)
        };
        let f = occluded_fractions(&visible, &none);
        assert!(close(f.clone(), &[1.0 / 3.0, 0.0, 2.0 / 3.0]), "{f:?}");
        // A zero or missing entry falls back alone; more visible than whole clamps to 0.
        let mixed = [Some(0.0), Some(80.0)];
        let f = occluded_fractions(&[60, 90], &mixed);
        assert!(close(f.clone(), &[1.0 / 3.0, 0.0]), "{f:?}");
        assert!(occluded_fractions(&[], &[]).is_empty());
    }

    #[test]
    fn silhouette_area_reads_the_recording_extras_by_task_order() {
        let mut meta = EpisodeMeta::new("t", vec!["bowl".into(), "red_cube".into()], vec![]);
        assert_eq!(recorded_silhouette_area(&meta, 0, "bowl", 0), None);
        // [frame][task object][view]
        meta.extra.insert(
            "amodal_mask_area".into(),
            serde_json::json!([[[400, 410], [90, 95]], [[401, 411], "bad"]]),
        );
        assert_eq!(
            recorded_silhouette_area(&meta, 0, "red_cube", 1),
            Some(95.0)
        );
        assert_eq!(recorded_silhouette_area(&meta, 1, "bowl", 0), Some(401.0));
        assert_eq!(recorded_silhouette_area(&meta, 1, "red_cube", 0), None);
        assert_eq!(recorded_silhouette_area(&meta, 2, "bowl", 0), None);
        assert_eq!(recorded_silhouette_area(&meta, 0, "ring", 0), None);
    }
}

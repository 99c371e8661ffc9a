//! Re-dreaming measured out of sample, against a control.
//!
//! The loop of [`refine`] makes the detector confident along the demonstration it cut its new
//! crops from; that says nothing about other recordings of the task, and fine-tuning alone
//! (more steps, whatever the crops) could make it more confident too. So three detectors are
//! compared on held-out episodes recorded apart from the demonstration, with ground truth:
//! the base detector, the re-dreamed one ([`refine`] on the demonstration, which reads the
//! recording alone), and the control ([`control`]): the same rounds fine-tuned from the same
//! weights with the same steps, seeds and dreaming settings, on the bank without the new
//! crops. Ground truth is read here, in the evaluation, and nowhere else.
//!
//! Per label and detector: recall at the loop's score threshold (an object at least
//! [`MIN_VISIBLE_PIXELS`] in view whose detection scores at or above the threshold with box IoU
//! ≥ 0.5 against its amodal box, the loop's own criterion), box and mask AP50, and the amodal
//! IoU of objects at most half hidden; over all labels, the amodal IoU by hidden fraction.

use crate::data::MIN_VISIBLE_PIXELS;
use crate::error::DetectError;
use crate::eval::{self, EvalSet, OcclusionRow};
use crate::infer::Detector;
use crate::refine::{RefineConfig, RefineReport, control, refine};
use crate::train::Progress;
use dreamitate_core::{Frame, Recording, io};
use dreamitate_dream::ObjectBank;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The detector targets of the pipeline (per label, on held-out frames): box AP50, mask AP50
/// and the amodal box IoU of objects at most half hidden.
pub const BOX_AP50_TARGET: f64 = 0.95;
pub const MASK_AP50_TARGET: f64 = 0.9;
pub const AMODAL_IOU_TARGET: f64 = 0.7;

/// Folders under the check's output folder: the re-dreamed model (with its grown bank under
/// `bank/`) and the control's model.
pub const REDREAMED_DIR: &str = "redreamed";
pub const CONTROL_DIR: &str = "control";
/// The report, as JSON and as the table of [`format_table`].
pub const REPORT_JSON: &str = "redream-check.json";
pub const REPORT_TABLE: &str = "redream-check.txt";

/// What the check is doing, for a progress display.
#[derive(Debug, Clone, Copy)]
pub enum Phase<'a> {
    /// A fine-tuning step of the re-dreaming loop's round (from 0).
    Redream(usize, &'a Progress),
    /// A fine-tuning step of the control's round.
    Control(usize, &'a Progress),
    /// Evaluating one detector (`base`, `redreamed` or `control`) on the held-out episodes.
    Evaluating(&'a str),
}

/// One label's figures for one detector on the held-out frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelFigures {
    pub label: String,
    /// Ground-truth objects at least [`MIN_VISIBLE_PIXELS`] in view.
    pub objects: usize,
    /// Share of them detected at the threshold (score ≥ threshold, box IoU ≥ 0.5).
    pub recall: f64,
    pub box_ap50: f64,
    pub mask_ap50: f64,
    /// Mean amodal box IoU of the objects at most half hidden (NaN, written `null`, where none
    /// is).
    #[serde(deserialize_with = "nan_from_null")]
    pub amodal_iou_half_occluded: f64,
    /// Whether box AP50, mask AP50 and the amodal IoU all reach the targets.
    pub meets_targets: bool,
}

fn nan_from_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// One detector's figures on the held-out frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectorFigures {
    /// `base`, `redreamed` or `control`.
    pub name: String,
    /// Fine-tuning steps it had beyond the base detector.
    pub steps: u64,
    /// The task labels the held-out episodes show, in the detector's order.
    pub per_label: Vec<LabelFigures>,
    /// Mean of the per-label recalls.
    pub mean_recall: f64,
    /// Amodal IoU and recall by hidden fraction, over all labels (see [`eval::EvalReport`]).
    pub by_occlusion: Vec<OcclusionRow>,
}

/// The comparison: how the three detectors were made and what they score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckReport {
    /// Score threshold of the loop and of the recall.
    pub threshold: f32,
    /// Seeds of the loop's dreaming and training (round `r` adds `r + 1` to both).
    pub dream_seed: u64,
    pub train_seed: u64,
    /// Steps each fine-tuning round trained, in the loop and in the control (equal by
    /// construction; written so a reader can see it).
    pub redream_steps: Vec<u64>,
    pub control_steps: Vec<u64>,
    /// `(label, frame)` of every crop the loop cut from the demonstration.
    pub crops: Vec<(String, usize)>,
    /// The loop's own report on the demonstration (confident frames per round; no recall:
    /// the demonstration is read without ground truth).
    pub demo: RefineReport,
    /// The held-out episodes and their frames (every view).
    pub held_out: Vec<PathBuf>,
    pub frames: usize,
    pub base: DetectorFigures,
    pub redreamed: DetectorFigures,
    pub control: DetectorFigures,
    /// Mean recall of the re-dreamed detector minus the control's, and minus the base's.
    pub recall_gain_over_control: f64,
    pub recall_gain_over_base: f64,
}

/// Per label, the ground-truth objects at least [`MIN_VISIBLE_PIXELS`] in view and the share
/// of them detected with score ≥ `threshold` and box IoU ≥ 0.5 against the amodal box.
pub fn recall_at(set: &EvalSet, threshold: f32) -> Vec<(usize, f64)> {
    (0..set.labels.len())
        .map(|l| {
            let mut objects = 0usize;
            let mut found = 0usize;
            for g in set
                .gt
                .iter()
                .filter(|g| g.label == l && g.mask.area() >= MIN_VISIBLE_PIXELS)
            {
                objects += 1;
                let hit = set.detections.get(g.image).is_some_and(|dets| {
                    dets.iter().any(|d| {
                        d.label == set.labels[l]
                            && d.score >= threshold
                            && d.bbox.iou(&g.bbox) >= 0.5
                    })
                });
                found += usize::from(hit);
            }
            let recall = if objects == 0 {
                f64::NAN
            } else {
                found as f64 / objects as f64
            };
            (objects, recall)
        })
        .collect()
}

/// The figures of one detector on an evaluation set: the labels with ground truth only.
pub fn figures_of(
    name: &str,
    steps: u64,
    set: &EvalSet,
    threshold: f32,
) -> Result<DetectorFigures, DetectError> {
    let report = set.evaluate()?;
    let recalls = recall_at(set, threshold);
    let per_label: Vec<LabelFigures> = report
        .per_label
        .iter()
        .zip(&recalls)
        .filter(|(_, (objects, _))| *objects > 0)
        .map(|(row, &(objects, recall))| LabelFigures {
            label: row.label.clone(),
            objects,
            recall,
            box_ap50: row.box_ap50,
            mask_ap50: row.mask_ap50,
            amodal_iou_half_occluded: row.amodal_iou_half_occluded,
            meets_targets: row.box_ap50 >= BOX_AP50_TARGET
                && row.mask_ap50 >= MASK_AP50_TARGET
                && row.amodal_iou_half_occluded >= AMODAL_IOU_TARGET,
        })
        .collect();
    if per_label.is_empty() {
        return Err(DetectError::Eval(
            "the held-out episodes show none of the detector's labels".into(),
        ));
    }
    let mean_recall = per_label.iter().map(|l| l.recall).sum::<f64>() / per_label.len() as f64;
    Ok(DetectorFigures {
        name: name.to_owned(),
        steps,
        per_label,
        mean_recall,
        by_occlusion: report.by_occlusion,
    })
}

/// What the check runs on.
pub struct CheckInputs<'a> {
    /// The trained detector's folder (read only).
    pub model: &'a Path,
    /// The demonstration the loop cuts crops from, read without ground truth.
    pub demo: &'a Recording,
    /// The bank the detector was trained on, and the backgrounds it dreams over.
    pub bank: ObjectBank,
    pub backgrounds: Vec<Frame>,
    /// Episodes recorded apart from the demonstration, with ground truth.
    pub held_out: &'a [PathBuf],
}

/// Runs the re-dreaming loop and its control from `inputs.model` and evaluates the base, the
/// re-dreamed and the control detectors on the held-out episodes. Writes the two new models
/// under `out` ([`REDREAMED_DIR`], [`CONTROL_DIR`]) and the report ([`REPORT_JSON`],
/// [`REPORT_TABLE`]). Refuses a held-out episode that is the demonstration itself, and held-out
/// episodes without ground truth.
pub fn redream_check(
    inputs: CheckInputs,
    config: &RefineConfig,
    out: &Path,
    progress: &mut dyn FnMut(Phase),
) -> Result<CheckReport, DetectError> {
    if inputs.held_out.is_empty() {
        return Err(DetectError::Eval(
            "no held-out episodes: the check measures the detectors on episodes recorded apart \
             from the demonstration, with ground truth"
                .into(),
        ));
    }
    let demo_dir = resolved(inputs.demo.dir());
    if let Some(d) = inputs.held_out.iter().find(|d| resolved(d) == demo_dir) {
        return Err(DetectError::Eval(format!(
            "held-out episode {} is the demonstration itself: out of sample means another \
             recording",
            d.display()
        )));
    }
    let base = Detector::load(inputs.model)?;
    let held: Vec<&Path> = inputs.held_out.iter().map(PathBuf::as_path).collect();
    // The held-out ground truth is read first, so a bad episode fails before any training.
    progress(Phase::Evaluating("base"));
    let base_set = eval::from_episodes(&base, &held)?;
    let frames = base_set.images.len();
    let base_figures = figures_of("base", 0, &base_set, config.threshold)?;

    let redreamed_dir = out.join(REDREAMED_DIR);
    let control_dir = out.join(CONTROL_DIR);
    let original_bank = inputs.bank.clone();
    let demo = refine(
        inputs.model,
        inputs.demo,
        None,
        inputs.bank,
        inputs.backgrounds.clone(),
        config,
        &redreamed_dir,
        &mut |r, p| progress(Phase::Redream(r, p)),
    )?;
    let redream_steps: Vec<u64> = demo
        .rounds
        .iter()
        .filter(|r| !r.crops.is_empty())
        .map(|r| r.steps)
        .collect();
    let control_steps = control(
        inputs.model,
        &demo,
        &original_bank,
        &inputs.backgrounds,
        config,
        &control_dir,
        &mut |r, p| progress(Phase::Control(r, p)),
    )?;
    let evaluate = |name: &str, dir: &Path, steps: &[u64]| {
        let detector = Detector::load(dir)?;
        let set = eval::from_episodes(&detector, &held)?;
        figures_of(name, steps.iter().sum(), &set, config.threshold)
    };
    progress(Phase::Evaluating("redreamed"));
    let redreamed = evaluate("redreamed", &redreamed_dir, &redream_steps)?;
    progress(Phase::Evaluating("control"));
    let control_figures = evaluate("control", &control_dir, &control_steps)?;
    let report = CheckReport {
        threshold: config.threshold,
        dream_seed: config.seed,
        train_seed: config.train.seed,
        crops: demo.rounds.iter().flat_map(|r| r.crops.clone()).collect(),
        redream_steps,
        control_steps,
        demo,
        held_out: inputs.held_out.to_vec(),
        frames,
        recall_gain_over_control: redreamed.mean_recall - control_figures.mean_recall,
        recall_gain_over_base: redreamed.mean_recall - base_figures.mean_recall,
        base: base_figures,
        redreamed,
        control: control_figures,
    };
    io::write_json(&out.join(REPORT_JSON), &report)?;
    io::write_atomic(&out.join(REPORT_TABLE), format_table(&report).as_bytes())?;
    Ok(report)
}

fn resolved(p: &Path) -> PathBuf {
    p.canonicalize().unwrap_or_else(|_| p.to_owned())
}

/// The report as a table: per label the three detectors' recall, AP50s and amodal IoU (a `*`
/// marks a label that meets the targets), the amodal IoU by hidden fraction, and the gains.
pub fn format_table(r: &CheckReport) -> String {
    let steps = |s: &[u64]| {
        if s.is_empty() {
            "none".to_string()
        } else {
            format!("{} round(s), {} steps", s.len(), s.iter().sum::<u64>())
        }
    };
    let mut s = format!(
        "held-out: {} episode(s), {} frames; threshold {:.2}; seeds: dreaming {}, training {}\n\
         re-dreamed: {}, {} crop(s) from the demonstration; control: {}, no new crops\n\n",
        r.held_out.len(),
        r.frames,
        r.threshold,
        r.dream_seed,
        r.train_seed,
        steps(&r.redream_steps),
        r.crops.len(),
        steps(&r.control_steps),
    );
    s.push_str(&format!(
        "{:<14} {:<10} {:>5} {:>7} {:>8} {:>9} {:>10} {:>7}\n",
        "label", "detector", "objs", "recall", "boxAP50", "maskAP50", "amodalIoU", "targets"
    ));
    let arms = [&r.base, &r.redreamed, &r.control];
    for (i, row) in r.base.per_label.iter().enumerate() {
        for arm in arms {
            let Some(l) = arm.per_label.get(i) else {
                continue;
            };
            s.push_str(&format!(
                "{:<14} {:<10} {:>5} {:>7.3} {:>8.3} {:>9.3} {:>10.3} {:>7}\n",
                row.label,
                arm.name,
                l.objects,
                l.recall,
                l.box_ap50,
                l.mask_ap50,
                l.amodal_iou_half_occluded,
                if l.meets_targets { "met" } else { "missed" }
            ));
        }
    }
    s.push_str(&format!(
        "\n{:<10} {}\n",
        "hidden",
        arms.iter()
            .map(|a| format!("{:>22}", format!("{} IoU / found", a.name)))
            .collect::<String>()
    ));
    for (b, bin) in r.base.by_occlusion.iter().enumerate() {
        s.push_str(&format!(
            "{:<10} ",
            format!(
                "{:.0}-{:.0} %",
                100.0 * bin.occluded_from,
                100.0 * bin.occluded_to
            )
        ));
        for arm in arms {
            let cell = arm.by_occlusion.get(b).map_or_else(
                || "-".to_string(),
                |o| format!("{:.3} / {:.3}", o.mean_amodal_iou, o.found_confident),
            );
            s.push_str(&format!("{cell:>22}"));
        }
        s.push('\n');
    }
    s.push_str(&format!(
        "\nmean recall: base {:.3}, re-dreamed {:.3}, control {:.3}\n\
         re-dreamed - control {:+.3}, re-dreamed - base {:+.3}\n",
        r.base.mean_recall,
        r.redreamed.mean_recall,
        r.control.mean_recall,
        r.recall_gain_over_control,
        r.recall_gain_over_base
    ));
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Detection;
    use crate::eval::GtObject;
    use dreamitate_core::{BBox, Mask};

    fn square(x: u32) -> Mask {
        Mask::from_fn(32, 32, |px, py| px >= x && px < x + 8 && py < 8)
    }

    fn det(label: &str, score: f32, x: f32) -> Detection {
        Detection {
            label: label.into(),
            score,
            bbox: BBox::new(x, 0.0, 8.0, 8.0),
            mask: square(x as u32),
        }
    }

    #[test]
    fn recall_counts_confident_overlapping_detections_of_visible_objects() {
        let gt = |image, label, x| GtObject {
            image,
            label,
            bbox: BBox::new(x as f32, 0.0, 8.0, 8.0),
            mask: square(x),
            occluded_fraction: 0.0,
        };
        let set = EvalSet {
            labels: vec!["a".into(), "b".into()],
            images: vec![(32, 32); 3],
            gt: vec![
                gt(0, 0, 0),
                gt(1, 0, 0),
                gt(2, 0, 0),
                gt(0, 1, 16),
                // A trace of `b`, under the visibility floor: not counted.
                GtObject {
                    mask: Mask::from_fn(32, 32, |x, y| x == 20 && y == 0),
                    ..gt(1, 1, 16)
                },
            ],
            detections: vec![
                vec![det("a", 0.9, 0.0), det("b", 0.4, 16.0)],
                // Confident but in the wrong place (IoU 0).
                vec![det("a", 0.9, 20.0), det("b", 0.9, 16.0)],
                vec![det("a", 0.6, 1.0), det("b", 0.9, 16.0)],
            ],
        };
        let r = recall_at(&set, 0.5);
        // `a`: frames 0 and 2 (IoU 7/9 ≥ 0.5), not 1; `b`: its one counted object scores 0.4.
        assert_eq!(r[0].0, 3);
        assert!((r[0].1 - 2.0 / 3.0).abs() < 1e-12, "{r:?}");
        assert_eq!(r[1], (1, 0.0));
        // At 0.3 `b`'s detection counts.
        assert_eq!(recall_at(&set, 0.3)[1], (1, 1.0));
    }

    fn arm(name: &str, steps: u64, recall: f64, box_ap50: f64) -> DetectorFigures {
        DetectorFigures {
            name: name.into(),
            steps,
            per_label: vec![LabelFigures {
                label: "red_cube".into(),
                objects: 40,
                recall,
                box_ap50,
                mask_ap50: 0.92,
                amodal_iou_half_occluded: 0.75,
                meets_targets: box_ap50 >= BOX_AP50_TARGET,
            }],
            mean_recall: recall,
            by_occlusion: vec![OcclusionRow {
                occluded_from: 0.0,
                occluded_to: 0.1,
                objects: 30,
                mean_amodal_iou: 0.8,
                found_iou50: 0.9,
                found_confident: recall,
            }],
        }
    }

    #[test]
    fn the_table_shows_each_detector_and_the_gains() {
        let report = CheckReport {
            threshold: 0.5,
            dream_seed: 2,
            train_seed: 2,
            redream_steps: vec![200],
            control_steps: vec![200],
            crops: vec![("red_cube".into(), 17), ("red_cube".into(), 40)],
            demo: RefineReport {
                rounds: vec![],
                final_coverage: vec![],
            },
            held_out: vec!["a".into(), "b".into()],
            frames: 162,
            base: arm("base", 0, 0.6, 0.9),
            redreamed: arm("redreamed", 200, 0.85, 0.97),
            control: arm("control", 200, 0.7, 0.96),
            recall_gain_over_control: 0.15,
            recall_gain_over_base: 0.25,
        };
        let t = format_table(&report);
        assert!(t.starts_with("held-out: 2 episode(s), 162 frames; threshold 0.50"));
        assert!(t.contains(
            "re-dreamed: 1 round(s), 200 steps, 2 crop(s) from the demonstration; control: 1 \
             round(s), 200 steps, no new crops"
        ));
        assert!(
            t.contains(
                "red_cube       redreamed     40   0.850    0.970     0.920      0.750     met"
            ),
            "{t}"
        );
        assert!(
            t.contains(
                "red_cube       base          40   0.600    0.900     0.920      0.750  missed"
            ),
            "{t}"
        );
        assert!(t.contains("0.800 / 0.700"), "{t}");
        assert!(t.contains("mean recall: base 0.600, re-dreamed 0.850, control 0.700"));
        assert!(t.contains("re-dreamed - control +0.150, re-dreamed - base +0.250"));
        // The report reads back as written.
        let back: CheckReport =
            serde_json::from_str(&serde_json::to_string(&report).unwrap()).unwrap();
        assert_eq!(back, report);
    }
}

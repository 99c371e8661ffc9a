//! The paper's re-dreaming loop, which the authors' code leaves out.
//!
//! Run the detector over a video. Wherever a relevant object's score drops below the threshold,
//! the detector has lost it — usually because the object now looks different (turned, held,
//! half hidden) from every crop in the bank. The last frame before the drop in which it was
//! still found confidently shows the object closest to its new appearance, so that frame's
//! predicted mask is cut out and added to the bank, new images are dreamed with it, and the
//! detector is fine-tuned on them. This repeats until every frame is covered or a round limit
//! is reached.

use crate::Detection;
use crate::data::MIN_VISIBLE_PIXELS;
use crate::error::DetectError;
use crate::infer::Detector;
use crate::sources::DreamSource;
use crate::store;
use crate::train::{Budget, Progress, Start, TrainConfig, TrainReport, train};
use dreamitate_core::{BBox, Episode, Recording};
use dreamitate_dream::{CropSource, DreamConfig, Dreamer, ObjectBank};
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;
use std::ops::ControlFlow;
use std::path::Path;

/// Settings of the loop.
#[derive(Debug, Clone)]
pub struct RefineConfig {
    /// Score below which an object counts as lost.
    pub threshold: f32,
    /// Most fine-tuning rounds.
    pub rounds: usize,
    /// Most crops added per label per round (from the last confident frames before the first
    /// few runs of misses).
    pub crops_per_label: usize,
    /// Camera view of the episode to run on.
    pub view: usize,
    /// Fine-tuning run of each round (its seed is offset by the round number).
    pub train: TrainConfig,
    pub dream: DreamConfig,
    pub seed: u64,
}

/// Per-label coverage of one pass over the video.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Coverage {
    pub label: String,
    /// Frames with a score at or above the threshold.
    pub confident_frames: usize,
    pub frames: usize,
    /// Where the episode has ground truth: frames in which the object is visible and detected
    /// (score ≥ threshold, box IoU ≥ 0.5), over frames in which it is visible.
    pub recall: Option<f64>,
}

/// One round: coverage before fine-tuning, and the crops it added.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Round {
    pub coverage: Vec<Coverage>,
    /// `(label, frame)` of every crop added.
    pub crops: Vec<(String, usize)>,
    /// Fine-tuning steps the round trained (0 where it added no crop and so stopped the loop):
    /// what a control run ([`control`]) must match. Reports of older builds read 0.
    #[serde(default)]
    pub steps: u64,
}

/// What the loop did; `final_coverage` is measured with the refined model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RefineReport {
    pub rounds: Vec<Round>,
    pub final_coverage: Vec<Coverage>,
}

fn coverage(
    detections: &[Vec<Detection>],
    labels: &[String],
    truth: &[Vec<Option<(BBox, usize)>>],
    threshold: f32,
) -> Vec<Coverage> {
    labels
        .iter()
        .enumerate()
        .map(|(l, label)| {
            let confident = detections
                .iter()
                .filter(|d| d[l].score >= threshold)
                .count();
            let mut visible = 0usize;
            let mut found = 0usize;
            for (d, t) in detections.iter().zip(truth) {
                if let Some((b, area)) = t[l]
                    && area >= MIN_VISIBLE_PIXELS
                {
                    visible += 1;
                    if d[l].score >= threshold && d[l].bbox.iou(&b) >= 0.5 {
                        found += 1;
                    }
                }
            }
            Coverage {
                label: label.clone(),
                confident_frames: confident,
                frames: detections.len(),
                recall: (visible > 0).then(|| found as f64 / visible as f64),
            }
        })
        .collect()
}

/// Last confident frames before each run of misses of label `l`, latest runs last.
fn crop_frames(detections: &[Vec<Detection>], l: usize, threshold: f32) -> Vec<usize> {
    let mut out = Vec::new();
    let mut last_confident = None;
    let mut in_miss = false;
    for (i, d) in detections.iter().enumerate() {
        if d[l].score >= threshold {
            last_confident = Some(i);
            in_miss = false;
        } else if !in_miss {
            in_miss = true;
            if let Some(c) = last_confident {
                out.push(c);
            }
        }
    }
    out
}

/// Runs the loop on one recording, writing the refined model (and the grown bank, under
/// `out/bank`) to `out`. `progress` receives each fine-tuning step with the round number.
///
/// The loop itself reads no ground truth: which frames it cuts and when it stops follow from
/// the detections alone. `truth`, the same episode with its ground truth where one exists
/// (evaluation only), adds each pass's recall to the report.
#[allow(clippy::too_many_arguments)]
pub fn refine(
    model: &Path,
    recording: &Recording,
    truth: Option<&Episode>,
    mut bank: ObjectBank,
    backgrounds: Vec<dreamitate_core::Frame>,
    config: &RefineConfig,
    out: &Path,
    progress: &mut dyn FnMut(usize, &Progress),
) -> Result<RefineReport, DetectError> {
    let ep = recording;
    let mut detector = Detector::load(model)?;
    let labels = detector.labels().to_vec();
    if bank.labels() != labels.as_slice() {
        return Err(DetectError::Setup(format!(
            "the bank's labels {:?} differ from the model's {:?}",
            bank.labels(),
            labels
        )));
    }
    // A detector over several tasks' objects is refined on this episode's task labels only:
    // the others are not in the scene, and a stray confident detection of one must not be cut
    // into the bank (an episode without a label list refines every label).
    let task = ep.labels();
    let refined: Vec<bool> = labels
        .iter()
        .map(|l| task.is_empty() || task.contains(l))
        .collect();
    let view = config.view;
    let mut frames = Vec::new();
    let mut visible = Vec::new();
    for i in 0..ep.num_frames() {
        let frame = ep.frame(view, i)?;
        visible.push(match truth {
            Some(t) => truth_boxes(t, &labels, view, i, &frame)?,
            None => vec![None; labels.len()],
        });
        frames.push(frame);
    }
    let truth = visible;
    let run = |d: &Detector| -> Vec<Vec<Detection>> {
        frames.chunks(16).flat_map(|c| d.detect_batch(c)).collect()
    };
    let mut used: BTreeSet<(usize, usize)> = BTreeSet::new();
    let mut rounds = Vec::new();
    let mut current = model.to_owned();
    let mut detections = run(&detector);
    let task_coverage = |detections: &[Vec<Detection>]| -> Vec<Coverage> {
        coverage(detections, &labels, &truth, config.threshold)
            .into_iter()
            .zip(&refined)
            .filter_map(|(c, &r)| r.then_some(c))
            .collect()
    };
    for round in 0..config.rounds {
        let cov = task_coverage(&detections);
        if cov.iter().all(|c| c.confident_frames == c.frames) {
            break;
        }
        let mut crops = Vec::new();
        for l in (0..labels.len()).filter(|&l| refined[l]) {
            for f in crop_frames(&detections, l, config.threshold) {
                if crops.iter().filter(|(x, _)| *x == labels[l]).count() >= config.crops_per_label {
                    break;
                }
                if !used.insert((l, f)) {
                    continue;
                }
                let mask = &detections[f][l].mask;
                let source = CropSource::episode_frame(ep.dir(), view, f);
                // A crop touching the border is probably cut off; such a frame is skipped.
                if bank.add_crop(&labels[l], &frames[f], mask, source).is_ok() {
                    crops.push((labels[l].clone(), f));
                }
            }
        }
        rounds.push(Round {
            coverage: cov,
            crops: crops.clone(),
            steps: 0,
        });
        if crops.is_empty() {
            break;
        }
        let trained = fine_tune_round(&bank, &backgrounds, config, round, &current, out, progress)?;
        if let Some(r) = rounds.last_mut() {
            r.steps = trained.steps;
        }
        current = out.to_owned();
        detector = Detector::load(&current)?;
        detections = run(&detector);
    }
    if current.as_path() != out {
        // No round ran: the refined model is the input model.
        detector.save(out)?;
    }
    bank.save(&out.join("bank"))
        .map_err(|e| DetectError::Source(e.to_string()))?;
    Ok(RefineReport {
        rounds,
        final_coverage: task_coverage(&detections),
    })
}

/// Round `round`'s fine-tuning of the loop: images dreamed from `bank` over `backgrounds` with
/// the dreaming seed `config.seed + round + 1`, training seed `config.train.seed + round + 1`,
/// from the weights in `current`, into `out`. The one implementation the loop and its
/// [`control`] share, so the two differ in the bank alone.
fn fine_tune_round(
    bank: &ObjectBank,
    backgrounds: &[dreamitate_core::Frame],
    config: &RefineConfig,
    round: usize,
    current: &Path,
    out: &Path,
    progress: &mut dyn FnMut(usize, &Progress),
) -> Result<TrainReport, DetectError> {
    let dreamer = Dreamer::new(
        bank.clone(),
        backgrounds.to_vec(),
        config.dream.clone(),
        config.seed.wrapping_add(round as u64 + 1),
    )
    .map_err(|e| DetectError::Source(e.to_string()))?;
    let source = DreamSource::new(dreamer);
    let mut train_cfg = config.train.clone();
    train_cfg.seed = train_cfg.seed.wrapping_add(round as u64 + 1);
    let (model_cfg, _) = store::read_config(current)?;
    train(
        &source,
        model_cfg,
        train_cfg,
        out,
        Start::FineTune(current),
        &mut |p| {
            progress(round, p);
            ControlFlow::Continue(())
        },
    )
}

/// The control of a re-dreaming run: the rounds that `report` fine-tuned, run again from the
/// same weights (`model`) with the same steps, seeds and dreaming settings, on `bank` as it
/// was before the loop, without the crops the loop cut. Whatever the re-dreamed detector
/// gains over this one comes from the new crops, not from the extra training. Writes the
/// model to `out` (the input model where the loop fine-tuned nothing) and returns the steps
/// each round trained.
pub fn control(
    model: &Path,
    report: &RefineReport,
    bank: &ObjectBank,
    backgrounds: &[dreamitate_core::Frame],
    config: &RefineConfig,
    out: &Path,
    progress: &mut dyn FnMut(usize, &Progress),
) -> Result<Vec<u64>, DetectError> {
    let mut current = model.to_owned();
    let mut steps = Vec::new();
    for (round, r) in report.rounds.iter().enumerate() {
        if r.crops.is_empty() {
            // The loop stopped here without training.
            break;
        }
        let mut cfg = config.clone();
        // The loop's round trained `r.steps`; a budget in minutes would not repeat them.
        cfg.train.budget = Budget::Steps(r.steps);
        let trained = fine_tune_round(bank, backgrounds, &cfg, round, &current, out, progress)?;
        steps.push(trained.steps);
        current = out.to_owned();
    }
    if current.as_path() != out {
        Detector::load(model)?.save(out)?;
    }
    Ok(steps)
}

/// Per label, the ground-truth amodal box (clipped) and visible area of frame `index`, where
/// the episode has them.
fn truth_boxes(
    ep: &Episode,
    labels: &[String],
    view: usize,
    index: usize,
    frame: &dreamitate_core::Frame,
) -> Result<Vec<Option<(BBox, usize)>>, DetectError> {
    let inst = ep.instance(view, index)?;
    let Some(rec) = ep.meta().frames.get(index) else {
        return Ok(vec![None; labels.len()]);
    };
    Ok(labels
        .iter()
        .map(|label| {
            let o = rec.objects.iter().find(|o| o.label == *label)?;
            let b = o.amodal_bbox.get(view).copied().flatten()?;
            let id = ep.meta().instance_id(label).unwrap_or(o.instance_id);
            let area = inst.as_ref().map_or(0, |m| m.mask_of(id).area());
            Some((b.clip(frame.width(), frame.height()), area))
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use dreamitate_core::Mask;

    fn det(score: f32) -> Vec<Detection> {
        vec![Detection {
            label: "a".into(),
            score,
            bbox: BBox::new(0.0, 0.0, 4.0, 4.0),
            mask: Mask::new(8, 8),
        }]
    }

    #[test]
    fn crops_come_from_the_last_confident_frame_before_each_miss() {
        let d: Vec<_> = [0.9, 0.8, 0.2, 0.1, 0.7, 0.9, 0.3, 0.95]
            .into_iter()
            .map(det)
            .collect();
        assert_eq!(crop_frames(&d, 0, 0.5), vec![1, 5]);
        // Missed from the start: nothing confident to cut yet.
        let d: Vec<_> = [0.1, 0.2, 0.9].into_iter().map(det).collect();
        assert!(crop_frames(&d, 0, 0.5).is_empty());
    }

    #[test]
    fn coverage_counts_confident_and_recalled_frames() {
        let d: Vec<_> = [0.9, 0.2, 0.9].into_iter().map(det).collect();
        let hit = Some((BBox::new(0.0, 0.0, 4.0, 4.0), 50));
        let off = Some((BBox::new(20.0, 20.0, 4.0, 4.0), 50));
        let truth = vec![vec![hit], vec![hit], vec![off]];
        let c = coverage(&d, &["a".to_string()], &truth, 0.5);
        assert_eq!(c[0].confident_frames, 2);
        assert_eq!(c[0].recall, Some(1.0 / 3.0));
    }
}

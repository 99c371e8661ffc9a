//! The re-dreaming loop end to end on a tiny configuration: a detector that loses an object
//! whose look drifts away from every crop in its bank regains recall after one round.
//!
//! The episode shows the demo scene's red block sliding across the table while its colour
//! drifts to yellow, a look the detector has never been shown (and that the green ball of the
//! same bank pulls it away from). The detector finds the block in the first frames and loses it
//! as the colour drifts; the loop cuts the block from the last confident frame, adds it to the
//! bank, dreams, fine-tunes, and the block is then found in more frames.

mod support;

use dreamitate_detect::refine::{RefineConfig, refine};
use dreamitate_detect::*;
use support::{Base, dream_config, train_base, write_drift_episode};

const FRAMES: usize = 12;

#[test]
fn one_round_of_re_dreaming_regains_recall() {
    let tmp = tempfile::tempdir().unwrap();
    let episode = tmp.path().join("episode");
    write_drift_episode(&episode, FRAMES, 0);

    let base = tmp.path().join("base");
    let Base {
        bank,
        background,
        train: train_cfg,
    } = train_base(&base, 300);

    // Scores of the base detector per frame, for the failure messages below.
    let base_detector = Detector::load(&base).unwrap();
    let episode_frames = dreamitate_core::Episode::open(&episode).unwrap();
    let scores: Vec<f32> = (0..FRAMES)
        .map(|i| base_detector.detect(&episode_frames.frame(0, i).unwrap())[0].score)
        .collect();

    // A tiny run is unsure of itself (scores near 0.5 at best), so the threshold sits just
    // under its score on frame 0, the bank's own view of the block.
    let threshold = 0.85 * scores[0];
    let config = RefineConfig {
        threshold,
        rounds: 1,
        crops_per_label: 2,
        view: 0,
        train: TrainConfig {
            budget: Budget::Steps(150),
            learning_rate: 1e-3,
            ..train_cfg
        },
        dream: dream_config(),
        seed: 3,
    };
    let out = tmp.path().join("refined");
    let truth = dreamitate_core::Episode::open(&episode).unwrap();
    let report = refine(
        &base,
        &truth.recording(),
        Some(&truth),
        bank,
        vec![background],
        &config,
        &out,
        &mut |_, _| {},
    )
    .unwrap();
    let before = report.rounds[0].coverage[0].recall.unwrap();
    let after = report.final_coverage[0].recall.unwrap();
    eprintln!("red_block recall {before:.3} -> {after:.3} (threshold {threshold:.2})");
    assert!(
        before > 0.0 && before < 0.9,
        "the base detector should find the block early and lose it: recall {before}, \
         scores {scores:.2?}, threshold {threshold:.2}"
    );
    assert!(
        !report.rounds[0].crops.is_empty(),
        "a crop from the last confident frame should have been added"
    );
    assert!(
        after >= before + 1.0 / FRAMES as f64,
        "recall should grow by at least a frame: {before} -> {after} (threshold {threshold:.2}, \
         base scores {scores:.2?})"
    );
    // The grown bank is written beside the refined model and holds the new crop.
    let grown = dreamitate_dream::ObjectBank::load(&out.join("bank")).unwrap();
    assert!(grown.crops_of("red_block").count() >= 2);
    assert!(Detector::load(&out).is_ok());
}

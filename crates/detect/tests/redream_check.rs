//! The re-dreaming check wired end to end at tiny budgets: the loop and its control train the
//! same steps with the same seeds from the same weights, the control on the bank without the
//! new crops (its weights are those of that fine-tuning done by hand), and the three detectors
//! are evaluated on a held-out episode, never on the demonstration.
//!
//! The episodes are `support`'s, as in `refine_loop.rs`: the demo scene's red block sliding across the
//! table while its colour drifts to yellow, which the detector finds early and then loses.

mod support;

use dreamitate_detect::redream_check::{
    CONTROL_DIR, CheckInputs, REDREAMED_DIR, REPORT_JSON, REPORT_TABLE, figures_of, redream_check,
};
use dreamitate_detect::refine::RefineConfig;
use dreamitate_detect::*;
use dreamitate_dream::Dreamer;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use support::{Base, base_model, dream_config, train_base, write_drift_episode};

const FRAMES: usize = 10;

fn weights(dir: &Path) -> Vec<u8> {
    std::fs::read(dir.join("model.safetensors")).unwrap()
}

fn train_seed(dir: &Path) -> u64 {
    let state: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("train.json")).unwrap()).unwrap();
    state["config"]["seed"].as_u64().unwrap()
}

#[test]
fn the_control_fine_tunes_the_same_steps_and_seeds_without_the_new_crops() {
    let tmp = tempfile::tempdir().unwrap();
    let demo_dir = tmp.path().join("demo");
    let held_dir = tmp.path().join("held-out");
    write_drift_episode(&demo_dir, FRAMES, 0);
    write_drift_episode(&held_dir, FRAMES, 3);

    let base = tmp.path().join("base");
    let Base {
        bank,
        background,
        train: base_cfg,
    } = train_base(&base, 150);
    let model = base_model(&bank);
    let base_detector = Detector::load(&base).unwrap();
    let demo = dreamitate_core::Episode::open(&demo_dir).unwrap();
    let scores: Vec<f32> = (0..FRAMES)
        .map(|i| base_detector.detect(&demo.frame(0, i).unwrap())[0].score)
        .collect();
    // Frame 0 (the bank's own look) counts as confident, the drifted frames that score lower
    // as misses, so the loop cuts a crop from the demonstration.
    let threshold = scores[0];
    let config = RefineConfig {
        threshold,
        rounds: 1,
        crops_per_label: 2,
        view: 0,
        train: TrainConfig {
            budget: Budget::Steps(12),
            learning_rate: 1e-3,
            seed: 9,
            ..base_cfg
        },
        dream: dream_config(),
        seed: 3,
    };
    let recording = demo.recording();
    let held = vec![held_dir.clone()];
    let out = tmp.path().join("check");

    // The demonstration is not held out.
    let err = redream_check(
        CheckInputs {
            model: &base,
            demo: &recording,
            bank: bank.clone(),
            backgrounds: vec![background.clone()],
            held_out: std::slice::from_ref(&demo_dir),
        },
        &config,
        &out,
        &mut |_| {},
    )
    .unwrap_err();
    assert!(
        err.to_string().contains("is the demonstration itself"),
        "{err}"
    );

    let mut phases = Vec::new();
    let report = redream_check(
        CheckInputs {
            model: &base,
            demo: &recording,
            bank: bank.clone(),
            backgrounds: vec![background.clone()],
            held_out: &held,
        },
        &config,
        &out,
        &mut |p| {
            let name = match p {
                redream_check::Phase::Redream(..) => "redream",
                redream_check::Phase::Control(..) => "control",
                redream_check::Phase::Evaluating(n) => n,
            };
            if phases.last().map(String::as_str) != Some(name) {
                phases.push(name.to_string());
            }
        },
    )
    .unwrap();
    assert!(
        !report.crops.is_empty(),
        "the loop should cut a crop (base scores {scores:.2?}, threshold {threshold:.2})"
    );
    assert_eq!(
        phases,
        ["base", "redream", "control", "redreamed", "control"],
        "progress"
    );
    // Same steps, same seeds.
    assert_eq!(report.redream_steps, vec![12]);
    assert_eq!(report.control_steps, report.redream_steps);
    assert_eq!((report.redreamed.steps, report.control.steps), (12, 12));
    let (redreamed, control) = (out.join(REDREAMED_DIR), out.join(CONTROL_DIR));
    assert_eq!(train_seed(&redreamed), 10);
    assert_eq!(train_seed(&control), 10);
    // The control is round 0's fine-tuning from the base on the original bank: done by hand
    // with the loop's seeds it gives the same weights; with the grown bank, the loop's.
    let by_hand = |bank: dreamitate_dream::ObjectBank, dir: &Path| {
        let source = DreamSource::new(
            Dreamer::new(bank, vec![background.clone()], dream_config(), 4).unwrap(),
        );
        let mut cfg = config.train.clone();
        cfg.seed = 10;
        train(
            &source,
            model.clone(),
            cfg,
            dir,
            Start::FineTune(&base),
            &mut |_| ControlFlow::Continue(()),
        )
        .unwrap();
        weights(dir)
    };
    let grown = dreamitate_dream::ObjectBank::load(&redreamed.join("bank")).unwrap();
    assert!(grown.crops_of("red_block").count() > bank.crops_of("red_block").count());
    assert_eq!(
        weights(&control),
        by_hand(bank, &tmp.path().join("hand-control"))
    );
    assert_eq!(
        weights(&redreamed),
        by_hand(grown, &tmp.path().join("hand-redream"))
    );
    assert_ne!(weights(&control), weights(&redreamed));

    // Evaluated on the held-out episode, as the evaluation itself computes it.
    assert_eq!(report.frames, FRAMES);
    assert_eq!(report.held_out, held);
    let held_paths: Vec<&Path> = held.iter().map(PathBuf::as_path).collect();
    let set = eval::from_episodes(&Detector::load(&control).unwrap(), &held_paths).unwrap();
    // Through JSON: an empty occlusion bin is NaN, which equals nothing.
    assert_eq!(
        serde_json::to_value(figures_of("control", 12, &set, threshold).unwrap()).unwrap(),
        serde_json::to_value(&report.control).unwrap()
    );
    assert_eq!(report.base.per_label.len(), 1, "only the label in view");
    assert_eq!(report.base.per_label[0].objects, FRAMES);
    assert!(
        (report.recall_gain_over_control
            - (report.redreamed.mean_recall - report.control.mean_recall))
            .abs()
            < 1e-12
    );
    let table = std::fs::read_to_string(out.join(REPORT_TABLE)).unwrap();
    assert!(
        table.contains("control: 1 round(s), 12 steps, no new crops"),
        "{table}"
    );
    let back: redream_check::CheckReport =
        serde_json::from_slice(&std::fs::read(out.join(REPORT_JSON)).unwrap()).unwrap();
    assert_eq!(back.control_steps, vec![12]);
}

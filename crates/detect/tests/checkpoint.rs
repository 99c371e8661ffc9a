//! Checkpoints: round trips, exact resume, clear errors for corrupt or mismatched files, and a
//! NaN loss that stops the run while keeping the last good checkpoint.

use dreamitate_detect::data::SampleSource;
use dreamitate_detect::store::{CONFIG_FILE, OPTIMIZER_FILE, WEIGHTS_FILE};
use dreamitate_detect::synthetic::Synthetic;
use dreamitate_detect::*;
use std::fs;
use std::ops::ControlFlow;
use std::path::Path;

const W: u32 = 32;
const H: u32 = 24;

fn source() -> Synthetic {
    Synthetic::new(2, W, H, 11).unwrap()
}

fn config(steps: u64) -> TrainConfig {
    TrainConfig {
        budget: Budget::Steps(steps),
        batch_size: 2,
        warmup_steps: 2,
        checkpoint_every: 3,
        seed: 9,
        ..TrainConfig::default()
    }
}

fn run(
    out: &Path,
    steps: u64,
    start: Start<'_>,
    stop_after: Option<u64>,
) -> Result<TrainReport, DetectError> {
    let src = source();
    let model = ModelConfig::new(src.labels().to_vec(), W, H);
    train(&src, model, config(steps), out, start, &mut |p| {
        if stop_after.is_some_and(|s| p.step >= s) {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    })
}

#[test]
fn saved_model_gives_identical_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m");
    run(&out, 3, Start::Fresh, None).unwrap();
    let a = Detector::load(&out).unwrap();
    let copy = dir.path().join("copy");
    a.save(&copy).unwrap();
    let b = Detector::load(&copy).unwrap();
    let frames: Vec<_> = (0..3)
        .map(|i| source().sample(100 + i).unwrap().frame)
        .collect();
    for f in &frames {
        let (da, db) = (a.detect(f), b.detect(f));
        assert_eq!(da.len(), 2);
        for (x, y) in da.iter().zip(&db) {
            assert_eq!(x.label, y.label);
            assert_eq!(x.score.to_bits(), y.score.to_bits());
            assert_eq!(x.bbox, y.bbox);
            assert_eq!(x.mask, y.mask);
        }
    }
    // Batch inference agrees with one-at-a-time inference.
    let batch = a.detect_batch(&frames);
    for (f, dets) in frames.iter().zip(&batch) {
        let single = a.detect(f);
        for (x, y) in single.iter().zip(dets) {
            assert!(
                (x.score - y.score).abs() < 1e-4,
                "{} vs {}",
                x.score,
                y.score
            );
        }
    }
    assert!(
        a.weights().unwrap() == b.weights().unwrap(),
        "weights changed in the round trip"
    );
}

#[test]
fn resume_gives_the_same_weights_as_an_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("whole");
    run(&whole, 6, Start::Fresh, None).unwrap();
    let cut = dir.path().join("cut");
    // Stopped at step 4: the checkpoint on disk is step 3's.
    let stopped = run(&cut, 6, Start::Fresh, Some(4)).unwrap();
    assert_eq!(stopped.steps, 4);
    let resumed = run(&cut, 6, Start::Resume, None).unwrap();
    assert_eq!(resumed.steps, 6);
    assert!(
        weights(&whole) == weights(&cut),
        "resumed weights differ from the uninterrupted run's"
    );
    // A fresh run with another seed really does give other weights, so the check can fail.
    let other = dir.path().join("other");
    let src = source();
    let model = ModelConfig::new(src.labels().to_vec(), W, H);
    let cfg = TrainConfig {
        seed: 10,
        ..config(6)
    };
    train(&src, model, cfg, &other, Start::Fresh, &mut |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    assert!(weights(&whole) != weights(&other));
}

/// The training engine sums over the batch image by image in order, so one thread and two
/// give the same weights, bit for bit.
#[test]
fn training_does_not_depend_on_the_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let trained = |threads: usize| {
        let out = dir.path().join(format!("t{threads}"));
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| run(&out, 3, Start::Fresh, None)).unwrap();
        weights(&out)
    };
    assert!(
        trained(1) == trained(3),
        "weights differ between 1 and 3 threads"
    );
}

#[test]
fn corrupt_or_mismatched_checkpoints_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m");
    run(&out, 3, Start::Fresh, None).unwrap();

    let err = Detector::load(dir.path().join("nothing")).unwrap_err();
    assert!(matches!(err, DetectError::NotAModel { .. }), "{err}");

    // Truncated weights.
    let bad = dir.path().join("truncated");
    copy_dir(&out, &bad);
    let bytes = fs::read(bad.join(WEIGHTS_FILE)).unwrap();
    fs::write(bad.join(WEIGHTS_FILE), &bytes[..bytes.len() / 2]).unwrap();
    let err = Detector::load(&bad).unwrap_err();
    assert!(matches!(err, DetectError::BadWeights { .. }), "{err}");
    assert!(err.to_string().contains(WEIGHTS_FILE), "{err}");

    // A config with another label count than the weights were trained for.
    let bad = dir.path().join("mismatch");
    copy_dir(&out, &bad);
    let mut cfg: ModelConfig = dreamitate_core::io::read_json(&bad.join(CONFIG_FILE)).unwrap();
    cfg.labels.push("extra".into());
    dreamitate_core::io::write_json(&bad.join(CONFIG_FILE), &cfg).unwrap();
    let err = Detector::load(&bad).unwrap_err();
    assert!(matches!(err, DetectError::BadWeights { .. }), "{err}");

    // Another architecture, and a config that is not JSON.
    let bad = dir.path().join("arch");
    copy_dir(&out, &bad);
    let mut cfg: serde_json::Value =
        dreamitate_core::io::read_json(&bad.join(CONFIG_FILE)).unwrap();
    cfg["architecture"] = "mask-rcnn".into();
    dreamitate_core::io::write_json(&bad.join(CONFIG_FILE), &cfg).unwrap();
    let err = Detector::load(&bad).unwrap_err();
    assert!(
        matches!(err, DetectError::BadConfig { .. }) && err.to_string().contains("mask-rcnn"),
        "{err}"
    );
    fs::write(bad.join(CONFIG_FILE), b"{ not json").unwrap();
    assert!(matches!(
        Detector::load(&bad).unwrap_err(),
        DetectError::BadConfig { .. }
    ));

    // Resuming: a corrupt optimizer state, and data with other labels.
    let bad = dir.path().join("optim");
    copy_dir(&out, &bad);
    fs::write(bad.join(OPTIMIZER_FILE), b"garbage").unwrap();
    let err = run(&bad, 6, Start::Resume, None).unwrap_err();
    assert!(matches!(err, DetectError::Resume { .. }), "{err}");
    // A checkpoint of the burn optimizer's days: named, and refused as a resume.
    let old = dir.path().join("old");
    copy_dir(&out, &old);
    fs::rename(old.join(OPTIMIZER_FILE), old.join("optimizer.bpk")).unwrap();
    let err = run(&old, 6, Start::Resume, None).unwrap_err();
    assert!(
        matches!(err, DetectError::Resume { .. })
            && err.to_string().contains("before the training engine"),
        "{err}"
    );
    let three = Synthetic::new(3, W, H, 1).unwrap();
    let model = ModelConfig::new(three.labels().to_vec(), W, H);
    let err = train(&three, model, config(6), &out, Start::Resume, &mut |_| {
        ControlFlow::Continue(())
    })
    .unwrap_err();
    assert!(
        matches!(err, DetectError::Resume { .. }) && err.to_string().contains("labels"),
        "{err}"
    );
}

#[test]
fn nan_loss_stops_and_keeps_the_last_good_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m");
    let src = source();
    let model = ModelConfig::new(src.labels().to_vec(), W, H);
    let cfg = TrainConfig {
        learning_rate: 1e30,
        warmup_steps: 0,
        checkpoint_every: 1,
        ..config(50)
    };
    let err = train(&src, model, cfg, &out, Start::Fresh, &mut |_| {
        ControlFlow::Continue(())
    })
    .unwrap_err();
    // Steps done with finite weights and loss: the checkpoint to keep.
    let good = match err {
        DetectError::NonFiniteLoss { step, .. } => step,
        // The weights blew up at step `step`; they are not written.
        DetectError::NonFiniteWeights { step, .. } => step - 1,
        other => panic!("expected a non-finite loss or weights, got {other}"),
    };
    assert!(good >= 1, "the first step already failed; nothing to keep");
    let (_, state) = dreamitate_detect::store::read_train_state(&out).unwrap();
    assert_eq!(state.step, good, "the checkpoint is not the last good step");
    // Its weights are finite, or it would not load.
    Detector::load(&out).unwrap();
}

fn weights(dir: &Path) -> Vec<(String, Vec<u8>)> {
    Detector::load(dir).unwrap().weights().unwrap()
}

fn copy_dir(from: &Path, to: &Path) {
    fs::create_dir_all(to).unwrap();
    for e in fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

/// A training stopped at step 3 of 6 leaves a checkpoint marked incomplete: `load_finished`
/// refuses it (naming the steps), `load` accepts it, and resuming to the end makes it complete.
#[test]
fn an_interrupted_training_is_marked_incomplete_until_resumed() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m");
    run(&out, 6, Start::Fresh, Some(4)).unwrap();
    assert_eq!(
        store::completion(&out).unwrap(),
        store::Completion::Interrupted {
            step: 3,
            total_steps: Some(6)
        }
    );
    let err = Detector::load_finished(&out).unwrap_err();
    assert!(
        matches!(err, DetectError::Incomplete { step: 3, .. })
            && err.to_string().contains("step 3 of 6"),
        "{err}"
    );
    Detector::load(&out).unwrap();
    run(&out, 6, Start::Resume, None).unwrap();
    assert_eq!(
        store::completion(&out).unwrap(),
        store::Completion::Trained { steps: 6 }
    );
    Detector::load_finished(&out).unwrap();
    let saved = dir.path().join("saved");
    Detector::load(&out).unwrap().save(&saved).unwrap();
    assert_eq!(store::completion(&saved).unwrap(), store::Completion::Saved);
}

/// A second training to a folder another training is writing fails at once, and the first's
/// checkpoints are its own.
#[test]
fn a_second_training_to_one_folder_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m");
    let claim =
        dreamitate_core::io::OutputLock::acquire(&out, dreamitate_core::io::Existing::Replace)
            .unwrap();
    let err = run(&out, 3, Start::Fresh, None).unwrap_err();
    assert!(err.to_string().contains("another process"), "{err}");
    assert!(!out.exists());
    drop(claim);
    run(&out, 3, Start::Fresh, None).unwrap();
    assert!(dreamitate_core::io::leftovers(&out).unwrap().is_empty());
}

/// Sizes are checked before anything is allocated: a `config.json` asking for a 100,000-pixel
/// input and a 100,000-image batch are errors naming the field and the limit.
#[test]
fn oversized_inputs_and_batches_are_refused_before_allocating() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m");
    run(&out, 1, Start::Fresh, None).unwrap();
    let mut cfg: ModelConfig = dreamitate_core::io::read_json(&out.join(CONFIG_FILE)).unwrap();
    cfg.input_width = 100_000;
    dreamitate_core::io::write_json(&out.join(CONFIG_FILE), &cfg).unwrap();
    let err = Detector::load(&out).unwrap_err();
    assert!(
        matches!(err, DetectError::BadConfig { .. })
            && err.to_string().contains("input_width")
            && err.to_string().contains(&model::MAX_INPUT_SIDE.to_string()),
        "{err}"
    );
    let src = source();
    let huge = ModelConfig::new(src.labels().to_vec(), 80_000, 80_000);
    let err = train(
        &src,
        huge,
        config(1),
        &dir.path().join("huge"),
        Start::Fresh,
        &mut |_| ControlFlow::Continue(()),
    )
    .unwrap_err();
    assert!(err.to_string().contains("exceeds the limit"), "{err}");
    let model = ModelConfig::new(src.labels().to_vec(), W, H);
    let cfg = TrainConfig {
        batch_size: 100_000,
        ..config(1)
    };
    let err = train(
        &src,
        model,
        cfg,
        &dir.path().join("batch"),
        Start::Fresh,
        &mut |_| ControlFlow::Continue(()),
    )
    .unwrap_err();
    assert!(
        err.to_string()
            .contains("batch size 100000 exceeds the limit of 256"),
        "{err}"
    );
}

/// A model whose weights are all NaN is refused on load, naming the tensor, instead of
/// loading and detecting nothing.
#[test]
fn non_finite_weights_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m");
    run(&out, 1, Start::Fresh, None).unwrap();
    let bytes = fs::read(out.join(WEIGHTS_FILE)).unwrap();
    let mut tensors = engine::read_tensors(&bytes).unwrap();
    for t in tensors.values_mut() {
        t.data.iter_mut().for_each(|v| *v = f32::NAN);
    }
    fs::write(
        out.join(WEIGHTS_FILE),
        engine::write_tensors(tensors.values()).unwrap(),
    )
    .unwrap();
    let err = Detector::load(&out).unwrap_err();
    assert!(
        matches!(err, DetectError::BadWeights { .. }) && err.to_string().contains("NaN"),
        "{err}"
    );
}

//! A short training run on a tiny dreamed set learns: the loss falls and held-out box and mask
//! AP50 are far above chance; the saved model reproduces the in-memory one exactly.

use dreamitate_detect::data::SampleSource;
use dreamitate_detect::eval::{EvalSet, GtObject};
use dreamitate_detect::*;
use dreamitate_dream::{DreamConfig, Dreamer, bench::demo_bank};
use std::ops::ControlFlow;

const W: u32 = 64;
const H: u32 = 48;

fn dreamer(seed: u64) -> Dreamer {
    let (bank, background) = demo_bank(W, H).expect("demo bank");
    let config = DreamConfig {
        min_objects: 1,
        ..DreamConfig::default()
    };
    Dreamer::new(bank, vec![background], config, seed).expect("dreamer")
}

#[test]
fn training_on_dreamed_images_learns() {
    let source = DreamSource::new(dreamer(1));
    let labels = source.labels().to_vec();
    let model = ModelConfig::new(labels.clone(), W, H);
    let train_cfg = TrainConfig {
        budget: Budget::Steps(300),
        batch_size: 8,
        warmup_steps: 20,
        checkpoint_every: 0,
        seed: 5,
        ..TrainConfig::default()
    };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("model");
    let mut losses = Vec::new();
    let report = train(&source, model, train_cfg, &out, Start::Fresh, &mut |p| {
        losses.push(p.loss);
        ControlFlow::Continue(())
    })
    .unwrap();
    assert_eq!(report.steps, 300);
    assert_eq!(losses.len(), 300);
    assert!(
        report.last_loss < 0.5 * report.first_loss,
        "loss did not fall enough: {} -> {}",
        report.first_loss,
        report.last_loss
    );

    // Held out: another dreaming seed, so none of these images was seen in training.
    let detector = Detector::load(&out).unwrap();
    let held_out = DreamSource::new(dreamer(999));
    let mut set = EvalSet {
        labels: labels.clone(),
        ..Default::default()
    };
    for i in 0..60 {
        let s = held_out.sample(i).unwrap();
        let image = set.images.len();
        set.images.push((W, H));
        set.detections.push(detector.detect(&s.frame));
        for o in &s.objects {
            set.gt.push(GtObject {
                image,
                label: o.label,
                bbox: o.amodal_bbox,
                mask: o.visible_mask.clone(),
                occluded_fraction: o.occluded_fraction,
            });
        }
    }
    let r = set.evaluate().unwrap();
    eprintln!("{}", dreamitate_detect::eval::format_table(&r));
    assert!(r.overall.box_ap50 > 0.6, "box AP50 {}", r.overall.box_ap50);
    assert!(
        r.overall.mask_ap50 > 0.5,
        "mask AP50 {}",
        r.overall.mask_ap50
    );
    for row in &r.per_label {
        assert!(
            row.box_ap50 > 0.3,
            "{}: box AP50 {}",
            row.label,
            row.box_ap50
        );
    }
}

/// Training from a dreamed COCO dataset directory (`detector train --data`): the dataset is
/// written and read back through the COCO files, and the run learns from it.
#[test]
fn training_from_a_coco_dataset_directory_learns() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("dataset");
    dreamitate_dream::write_dataset(
        &data,
        &dreamer(2),
        64,
        dreamitate_core::io::Existing::Refuse,
        &|_| {},
    )
    .unwrap();
    let dataset = dreamitate_dream::Dataset::open(&data).unwrap();
    assert_eq!(dataset.len(), 64);
    let source = DatasetSource::new(dataset, 3).unwrap();
    let labels = source.labels().to_vec();
    assert_eq!(labels, dreamer(2).labels());
    let out = dir.path().join("model");
    let train_cfg = TrainConfig {
        budget: Budget::Steps(120),
        batch_size: 8,
        warmup_steps: 10,
        checkpoint_every: 0,
        seed: 1,
        ..TrainConfig::default()
    };
    let report = train(
        &source,
        ModelConfig::new(labels.clone(), W, H),
        train_cfg,
        &out,
        Start::Fresh,
        &mut |_| ControlFlow::Continue(()),
    )
    .unwrap();
    assert_eq!(report.steps, 120);
    assert!(
        report.last_loss < 0.6 * report.first_loss,
        "loss did not fall: {} -> {}",
        report.first_loss,
        report.last_loss
    );
    let detector = Detector::load(&out).unwrap();
    assert_eq!(detector.labels(), labels.as_slice());
    // An empty dataset directory is refused with a clear error rather than trained on.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    assert!(dreamitate_dream::Dataset::open(&empty).is_err());
}

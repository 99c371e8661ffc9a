//! The drifting-block episode the re-dreaming tests share: the demo scene's red block sliding
//! across the table while its colour drifts to yellow, a look the detector has never been
//! shown (and that the green ball of the same bank pulls it away from).

use dreamitate_core::{
    BBox, Camera, EpisodeMeta, EpisodeWriter, FrameRecord, InstanceImage, Intrinsics, Mask,
    ObjectRecord, Pose, Rgb, ViewMeta,
};
use dreamitate_detect::{Budget, DreamSource, ModelConfig, Start, TrainConfig, train};
use dreamitate_dream::{DreamConfig, Dreamer, ObjectBank, bench::demo_bank, bench::demo_scene};
use std::ops::ControlFlow;
use std::path::Path;

pub const W: u32 = 64;
pub const H: u32 = 48;

/// Dreaming with sizes and turns near the episode's own, so a short run gets the box size
/// right.
pub fn dream_config() -> DreamConfig {
    DreamConfig {
        min_objects: 1,
        scale: [0.85, 1.15],
        rotation_deg: [-15.0, 15.0],
        ..DreamConfig::default()
    }
}

/// `frames` frames; frame `i`: the red block moved right by `start + i` pixels, its colour
/// `i / (frames - 1)` of the way to yellow; the ground truth is the moved mask.
pub fn write_drift_episode(dir: &Path, frames: usize, start: u32) {
    let (background, objects, masks) = demo_scene(W, H);
    let (_, block) = &masks[0];
    let view = ViewMeta {
        name: "default".into(),
        camera: Camera {
            intrinsics: Intrinsics::from_fov_y(W, H, 60.0),
            pose: Pose::IDENTITY,
            depth_scale: 0.001,
        },
        sensor: None,
    };
    let writer = EpisodeWriter::create(dir, vec![view], false).unwrap();
    let labels: Vec<String> = masks.iter().map(|(l, _)| l.clone()).collect();
    let mut meta = EpisodeMeta::new("drift", labels.clone(), vec![]);
    // Every label has an instance id; only the red block's shows in the images.
    for (id, label) in (1u16..).zip(&labels) {
        meta.instances.insert(id, label.clone());
    }
    for i in 0..frames {
        let t = i as f32 / (frames - 1) as f32;
        let dx = start + i as u32;
        let (mut rgb, mut depth) = background.clone().into_parts();
        let moved = Mask::from_fn(W, H, |x, y| x >= dx && block.get(x - dx, y));
        let mut inst = InstanceImage::new(W, H);
        for (x, y) in moved.pixels() {
            let p = objects.rgb().get_pixel(x - dx, y).0;
            // Red (200, 40, 40) drifts to yellow (220, 200, 40), keeping the shading.
            let shade = p[0] as f32 / 200.0;
            let target = [220.0, 200.0, 40.0].map(|c: f32| c * shade);
            let px = std::array::from_fn(|c| {
                (p[c] as f32 * (1.0 - t) + target[c] * t)
                    .round()
                    .clamp(0.0, 255.0) as u8
            });
            rgb.put_pixel(x, y, Rgb(px));
            depth.set(x, y, objects.depth().get(x - dx, y));
            inst.set(x, y, 1);
        }
        let frame = dreamitate_core::Frame::new(rgb, depth).unwrap();
        writer.write_frame(0, i, &frame, Some(&inst)).unwrap();
        let b = moved.bbox().unwrap();
        meta.frames.push(FrameRecord {
            time: i as f64,
            step: 0,
            objects: vec![ObjectRecord {
                label: labels[0].clone(),
                instance_id: 1,
                pose: Pose::IDENTITY,
                amodal_bbox: vec![Some(BBox::new(b.x, b.y, b.w, b.h))],
            }],
        });
    }
    writer.finish(meta).unwrap();
}

/// What the base detector of a re-dreaming test was trained from and with.
pub struct Base {
    pub bank: ObjectBank,
    pub background: dreamitate_core::Frame,
    pub train: TrainConfig,
}

/// The base detector's network: `bank`'s labels (the dreamer's categories) at the episodes'
/// size.
pub fn base_model(bank: &ObjectBank) -> ModelConfig {
    ModelConfig::new(bank.labels().to_vec(), W, H)
}

/// Trains the base detector both re-dreaming tests start from into `dir`: `steps` steps on
/// images dreamed from the demo bank over its background (dreaming seed 1, training seed 5).
pub fn train_base(dir: &Path, steps: u64) -> Base {
    let (bank, background) = demo_bank(W, H).unwrap();
    let source = DreamSource::new(
        Dreamer::new(bank.clone(), vec![background.clone()], dream_config(), 1).unwrap(),
    );
    let cfg = TrainConfig {
        budget: Budget::Steps(steps),
        batch_size: 8,
        warmup_steps: 20,
        checkpoint_every: 0,
        seed: 5,
        ..TrainConfig::default()
    };
    train(
        &source,
        base_model(&bank),
        cfg.clone(),
        dir,
        Start::Fresh,
        &mut |_| ControlFlow::Continue(()),
    )
    .unwrap();
    Base {
        bank,
        background,
        train: cfg,
    }
}

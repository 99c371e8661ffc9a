//! Background subtraction through the simulated sensors, with known answers: a background
//! episode per task recorded through the ideal, RealSense and Kinect models (five empty frames,
//! then four placements of the objects apart) must give exactly the task's objects in every
//! object frame, each mask close to the simulator's instance mask (ground truth, read here in
//! a test only), and the ideal sensor's masks must be those of the authors' one-frame rule.
//!
//! Thresholds, measured with `examples/segment_noise.rs` over seeds 0–2 (least IoU of any
//! object in any frame): ideal ≥ 0.9916, RealSense ≥ 0.9417, Kinect ≥ 0.9324; asserted with a
//! margin as ≥ 0.98 (ideal) and ≥ 0.90 (noisy), means ≥ 0.99 and ≥ 0.95.

use dreamitate_core::{Episode, SensorModel};
use dreamitate_dream::segment::components;
use dreamitate_dream::{SegmentConfig, background_of, leading_empty_frames};
use dreamitate_sim::env::EnvConfig;
use dreamitate_sim::record::{RecordConfig, record_background};
use dreamitate_sim::surfaces::SceneStyle;
use dreamitate_sim::tasks::TaskKind;

const EMPTY: usize = 5;
const PLACEMENTS: usize = 4;

/// A background episode of `task` from `seed` through `sensor` on a `scene`, `empty` empty
/// frames first (recorded once per folder).
fn record(
    task: TaskKind,
    sensor: SensorModel,
    empty: usize,
    scene: SceneStyle,
    seed: u64,
    dir: &std::path::Path,
) -> Episode {
    let rec = RecordConfig {
        sensor,
        empty_frames: empty,
        scene,
        ..RecordConfig::default()
    };
    let out = dir.join(format!("{}-{sensor}-{empty}-{scene}-{seed}", task.name()));
    if out.exists() {
        return Episode::open(&out).unwrap();
    }
    record_background(
        task,
        &EnvConfig::default(),
        seed,
        PLACEMENTS,
        &rec,
        &out,
        &|_, _| {},
    )
    .unwrap();
    Episode::open(&out).unwrap()
}

/// Per object frame, the components' masks, and per task object its IoU with the best one.
fn segment(ep: &Episode, empty: usize, cfg: &SegmentConfig) -> Vec<(Vec<usize>, Vec<f64>)> {
    let rec = ep.recording();
    let bg = background_of(&rec, 0, &(0..empty).collect::<Vec<_>>()).unwrap();
    (empty..ep.num_frames())
        .map(|f| {
            let comps = components(&bg, &ep.frame(0, f).unwrap(), cfg).unwrap();
            let inst = ep.instance(0, f).unwrap().unwrap();
            let ious = ep
                .meta()
                .labels
                .iter()
                .map(|l| {
                    let truth = inst.mask_of(ep.meta().instance_id(l).unwrap());
                    comps
                        .iter()
                        .map(|c| c.mask.iou(&truth).unwrap())
                        .fold(0.0, f64::max)
                })
                .collect();
            (comps.iter().map(|c| c.area).collect(), ious)
        })
        .collect()
}

fn check_task(task: TaskKind) {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = SegmentConfig::default();
    for sensor in SensorModel::ALL {
        let ep = record(task, sensor, EMPTY, SceneStyle::Flat, 0, tmp.path());
        let n = ep.meta().labels.len();
        // `bank create`'s default background: the five empty frames the episode starts with.
        assert_eq!(
            leading_empty_frames(&ep.recording(), 0, &cfg).unwrap(),
            EMPTY,
            "{task:?} {sensor}"
        );
        let found = segment(&ep, EMPTY, &cfg);
        let ious: Vec<f64> = found.iter().flat_map(|(_, i)| i.clone()).collect();
        for (k, (areas, _)) in found.iter().enumerate() {
            assert_eq!(
                areas.len(),
                n,
                "{task:?} {sensor} frame {k}: areas {areas:?}"
            );
        }
        let mean = ious.iter().sum::<f64>() / ious.len() as f64;
        let min = ious.iter().copied().fold(f64::INFINITY, f64::min);
        let (want_min, want_mean) = if sensor == SensorModel::Ideal {
            (0.98, 0.99)
        } else {
            (0.90, 0.95)
        };
        assert!(
            min >= want_min && mean >= want_mean,
            "{task:?} {sensor}: IoU mean {mean:.4} min {min:.4}"
        );
    }
    // Ideal depth has no noise: the noise model changes no pixel of the authors' rule on one
    // empty frame (the same placements, one empty frame instead of five).
    let one = record(task, SensorModel::Ideal, 1, SceneStyle::Flat, 0, tmp.path());
    let five = record(
        task,
        SensorModel::Ideal,
        EMPTY,
        SceneStyle::Flat,
        0,
        tmp.path(),
    );
    let fixed = SegmentConfig {
        noise_sigmas: 0.0,
        ..SegmentConfig::default()
    };
    let old_rule = background_of(&one.recording(), 0, &[0]).unwrap();
    let new_rule = background_of(&five.recording(), 0, &(0..EMPTY).collect::<Vec<_>>()).unwrap();
    for p in 0..PLACEMENTS {
        let (a, b) = (
            one.frame(0, 1 + p).unwrap(),
            five.frame(0, EMPTY + p).unwrap(),
        );
        assert_eq!(a, b);
        let old: Vec<_> = components(&old_rule, &a, &fixed).unwrap();
        let new: Vec<_> = components(&new_rule, &b, &cfg).unwrap();
        assert_eq!(
            old.iter().map(|c| &c.mask).collect::<Vec<_>>(),
            new.iter().map(|c| &c.mask).collect::<Vec<_>>(),
            "{task:?} placement {p}"
        );
    }
}

#[test]
fn block_on_block_objects_are_found_through_every_sensor() {
    check_task(TaskKind::BlockOnBlock);
}

#[test]
fn block_in_bowl_objects_are_found_through_every_sensor() {
    check_task(TaskKind::BlockInBowl);
}

#[test]
fn ring_on_tower_objects_are_found_through_every_sensor() {
    check_task(TaskKind::RingOnTower);
}

/// The fixed thresholds of one RealSense frame take the far wall's noise for objects (the
/// failure this model fixes): the test above can fail.
#[test]
fn one_realsense_frame_with_fixed_thresholds_finds_noise() {
    let tmp = tempfile::tempdir().unwrap();
    let ep = record(
        TaskKind::BlockOnBlock,
        SensorModel::RealSense,
        1,
        SceneStyle::Flat,
        0,
        tmp.path(),
    );
    let fixed = SegmentConfig {
        noise_sigmas: 0.0,
        ..SegmentConfig::default()
    };
    let found = segment(&ep, 1, &fixed);
    assert!(
        found.iter().all(|(areas, _)| areas.len() > 2),
        "{:?}",
        found.iter().map(|(a, _)| a.len()).collect::<Vec<_>>()
    );
}

// Background subtraction on textured scenes (`--scene textured`: photographs on the table and
// a wall, a seeded light), with known answers: a background episode per task and seed,
// recorded through the ideal and the RealSense sensor (five empty frames, then four placements
// of the objects apart), must give exactly the task's objects in every object frame, each
// mask close to the simulator's instance mask (ground truth, read here in a test only).
//
// Thresholds, measured with this test's figures printed (`-- --nocapture`) over its seeds
// 0–2 and the three tasks, least IoU of any object in any frame (least per-episode mean):
// ideal 0.9503 (0.9767), RealSense 0.8522 (0.9342); asserted with a margin as ≥ 0.93 (0.96)
// and ≥ 0.82 (0.90). The flat scene gives ≥ 0.9916 and ≥ 0.9417 (the tests above): the
// textured scenes lower the least IoU by about 0.04 (ideal) and 0.09 (RealSense), while the
// number of objects found stays exact in every frame.

/// Least IoU asserted (ideal, noisy sensor), and least mean.
const TEXTURED_MIN_IOU: (f64, f64) = (0.93, 0.82);
const TEXTURED_MIN_MEAN: (f64, f64) = (0.96, 0.90);

fn check_textured(task: TaskKind) {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = SegmentConfig::default();
    for sensor in [SensorModel::Ideal, SensorModel::RealSense] {
        for seed in 0..3 {
            let ep = record(task, sensor, EMPTY, SceneStyle::Textured, seed, tmp.path());
            let n = ep.meta().labels.len();
            let found = segment(&ep, EMPTY, &cfg);
            let ious: Vec<f64> = found.iter().flat_map(|(_, i)| i.clone()).collect();
            let counts: Vec<usize> = found.iter().map(|(areas, _)| areas.len()).collect();
            let mean = ious.iter().sum::<f64>() / ious.len() as f64;
            let min = ious.iter().copied().fold(f64::INFINITY, f64::min);
            println!(
                "{task:?} {sensor} seed {seed}: components {counts:?}, IoU mean {mean:.4} min {min:.4}"
            );
            assert!(
                counts.iter().all(|&c| c == n),
                "{task:?} {sensor} seed {seed}: {counts:?}"
            );
            let (want_min, want_mean) = if sensor == SensorModel::Ideal {
                (TEXTURED_MIN_IOU.0, TEXTURED_MIN_MEAN.0)
            } else {
                (TEXTURED_MIN_IOU.1, TEXTURED_MIN_MEAN.1)
            };
            assert!(
                min >= want_min && mean >= want_mean,
                "{task:?} {sensor} seed {seed}: IoU mean {mean:.4} min {min:.4}"
            );
        }
    }
}

#[test]
fn block_on_block_objects_are_found_on_textured_scenes() {
    check_textured(TaskKind::BlockOnBlock);
}

#[test]
fn block_in_bowl_objects_are_found_on_textured_scenes() {
    check_textured(TaskKind::BlockInBowl);
}

#[test]
fn ring_on_tower_objects_are_found_on_textured_scenes() {
    check_textured(TaskKind::RingOnTower);
}

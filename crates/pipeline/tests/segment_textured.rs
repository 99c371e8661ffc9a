//! Background subtraction on textured scenes (`--scene textured`: photographs on the table and
//! a wall, a seeded light), with known answers: a background episode per task and seed,
//! recorded through the ideal and the RealSense sensor (five empty frames, then four placements
//! of the objects apart), must give exactly the task's objects in every object frame, each
//! mask close to the simulator's instance mask (ground truth, read here in a test only).
//!
//! Thresholds, measured with this test's figures printed (`-- --nocapture`) over its seeds
//! 0–2 and the three tasks, least IoU of any object in any frame (least per-episode mean):
//! ideal 0.9503 (0.9767), RealSense 0.8522 (0.9342); asserted with a margin as ≥ 0.93 (0.96)
//! and ≥ 0.82 (0.90). The flat scene gives ≥ 0.9916 and ≥ 0.9417 (`segment_sensors.rs`): the
//! textured scenes lower the least IoU by about 0.04 (ideal) and 0.09 (RealSense), while the
//! number of objects found stays exact in every frame.

use dreamitate_core::{Episode, SensorModel};
use dreamitate_dream::segment::components;
use dreamitate_dream::{SegmentConfig, background_of};
use dreamitate_sim::env::EnvConfig;
use dreamitate_sim::record::{RecordConfig, record_background};
use dreamitate_sim::surfaces::SceneStyle;
use dreamitate_sim::tasks::TaskKind;

const EMPTY: usize = 5;
const PLACEMENTS: usize = 4;

fn record(task: TaskKind, sensor: SensorModel, seed: u64, dir: &std::path::Path) -> Episode {
    let rec = RecordConfig {
        sensor,
        empty_frames: EMPTY,
        scene: SceneStyle::Textured,
        ..RecordConfig::default()
    };
    let out = dir.join(format!("{}-{sensor}-{seed}", task.name()));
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

/// Per object frame: the number of components and, per task object, its IoU with the best one.
fn segment(ep: &Episode, cfg: &SegmentConfig) -> Vec<(usize, Vec<f64>)> {
    let rec = ep.recording();
    let bg = background_of(&rec, 0, &(0..EMPTY).collect::<Vec<_>>()).unwrap();
    (EMPTY..ep.num_frames())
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
            (comps.len(), ious)
        })
        .collect()
}

/// Least IoU asserted (ideal, noisy sensor), and least mean.
const MIN_IOU: (f64, f64) = (0.93, 0.82);
const MIN_MEAN: (f64, f64) = (0.96, 0.90);

fn check_task(task: TaskKind) {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = SegmentConfig::default();
    for sensor in [SensorModel::Ideal, SensorModel::RealSense] {
        for seed in 0..3 {
            let ep = record(task, sensor, seed, tmp.path());
            let n = ep.meta().labels.len();
            let found = segment(&ep, &cfg);
            let ious: Vec<f64> = found.iter().flat_map(|(_, i)| i.clone()).collect();
            let counts: Vec<usize> = found.iter().map(|(c, _)| *c).collect();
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
                (MIN_IOU.0, MIN_MEAN.0)
            } else {
                (MIN_IOU.1, MIN_MEAN.1)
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
    check_task(TaskKind::BlockOnBlock);
}

#[test]
fn block_in_bowl_objects_are_found_on_textured_scenes() {
    check_task(TaskKind::BlockInBowl);
}

#[test]
fn ring_on_tower_objects_are_found_on_textured_scenes() {
    check_task(TaskKind::RingOnTower);
}

//! Background subtraction through each simulated sensor, before and after the noise model:
//! per task and sensor, the components found per object frame and the mean and least mask IoU
//! against the simulator's instance masks (ground truth: an evaluation, not a pipeline stage).
//!
//! "before" is the authors' rule: one empty frame, fixed thresholds (`noise_sigmas` 0);
//! "after" the default: the median and spread of five empty frames and the sensor's σ(z);
//! "1frame" the default rule with one empty frame (the sensor's σ(z) alone).
//!
//! Run: cargo run --release -p dreamitate-pipeline --example segment_noise -- [SEEDS]

use dreamitate_core::{Episode, SensorModel};
use dreamitate_dream::segment::components;
use dreamitate_dream::{SegmentConfig, background_of};
use dreamitate_sim::env::EnvConfig;
use dreamitate_sim::record::{RecordConfig, record_background};
use dreamitate_sim::tasks::TaskKind;

const PLACEMENTS: usize = 4;

/// (frames with exactly the task's objects, object frames, components per frame, IoUs).
fn measure(
    task: TaskKind,
    sensor: SensorModel,
    seed: u64,
    empty: usize,
    cfg: &SegmentConfig,
    dir: &std::path::Path,
) -> (usize, usize, Vec<usize>, Vec<f64>) {
    let rec = RecordConfig {
        sensor,
        empty_frames: empty,
        overwrite: true,
        ..RecordConfig::default()
    };
    let out = dir.join(format!("{}-{sensor}-{seed}-{empty}", task.name()));
    record_background(
        task,
        &EnvConfig::default(),
        seed,
        PLACEMENTS,
        &rec,
        &out,
        &|_, _| {},
    )
    .expect("record");
    let ep = Episode::open(&out).expect("open");
    let bg = background_of(&ep.recording(), 0, &(0..empty).collect::<Vec<_>>()).expect("bg");
    let (mut exact, mut counts, mut ious) = (0, Vec::new(), Vec::new());
    for f in empty..ep.num_frames() {
        let frame = ep.frame(0, f).expect("frame");
        let comps = components(&bg, &frame, cfg).expect("components");
        let inst = ep.instance(0, f).expect("instance").expect("ground truth");
        let labels = &ep.meta().labels;
        exact += usize::from(comps.len() == labels.len());
        counts.push(comps.len());
        for label in labels {
            let truth = inst.mask_of(ep.meta().instance_id(label).expect("id"));
            let best = comps
                .iter()
                .map(|c| c.mask.iou(&truth).expect("iou"))
                .fold(0.0, f64::max);
            ious.push(best);
        }
    }
    (exact, PLACEMENTS, counts, ious)
}

fn main() {
    let seeds: u64 = std::env::args()
        .nth(1)
        .map_or(1, |s| s.parse().expect("SEEDS is a number"));
    let tmp = tempfile::tempdir().expect("tempdir");
    let before = SegmentConfig {
        noise_sigmas: 0.0,
        ..SegmentConfig::default()
    };
    let after = SegmentConfig::default();
    println!(
        "task            sensor     rule    exact/frames  components per frame        IoU mean  IoU min"
    );
    for task in TaskKind::ALL {
        for sensor in SensorModel::ALL {
            let rules = [
                ("before", 1, &before),
                ("1frame", 1, &after),
                ("after", 5, &after),
            ];
            for (name, empty, cfg) in rules {
                let (mut exact, mut total, mut counts, mut ious) = (0, 0, Vec::new(), Vec::new());
                for seed in 0..seeds {
                    let (e, t, c, i) = measure(task, sensor, seed, empty, cfg, tmp.path());
                    exact += e;
                    total += t;
                    counts.extend(c);
                    ious.extend(i);
                }
                let mean = ious.iter().sum::<f64>() / ious.len() as f64;
                let min = ious.iter().copied().fold(f64::INFINITY, f64::min);
                let shown: Vec<String> = counts.iter().map(|c| c.to_string()).collect();
                println!(
                    "{:<15} {:<10} {:<7} {:>3}/{:<3}       {:<27} {:.4}    {:.4}",
                    task.name(),
                    sensor.name(),
                    name,
                    exact,
                    total,
                    shown.join(","),
                    mean,
                    min
                );
            }
        }
    }
}

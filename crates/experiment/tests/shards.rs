//! A tiny experiment run in one go and the same experiment run as jobs (each phase's jobs at
//! once, on threads, in reverse order) and merged give the same results.json, results.csv,
//! plots and report.md: byte for byte, but for the clock readings (each stage's and run's
//! `seconds`, a detector's training time), which two executions cannot share and which the
//! comparison masks.

use dreamitate_embed::track::Tracking;
use dreamitate_experiment::{
    ExperimentConfig, JobKind, Method, RunSettings, TrackingByPerception, jobs, merge, run_all,
    run_job,
};
use dreamitate_imitate::agent::Split;
use dreamitate_imitate::learn::LearnConfig;
use dreamitate_imitate::run::{PerceptionKind, tracker_for};
use dreamitate_pipeline::{Silent, TaskPlan};
use dreamitate_sim::tasks::TaskKind;
use std::path::{Path, PathBuf};

fn tiny(out: PathBuf) -> ExperimentConfig {
    let mut plan = TaskPlan::for_task(TaskKind::BlockOnBlock, 0).unwrap();
    plan.set_detector_steps(2).unwrap();
    plan.embed_steps = 2;
    plan.detector_max_minutes = None;
    let kalman = |p| Tracking::Kalman(tracker_for(p));
    ExperimentConfig {
        task: TaskKind::BlockOnBlock,
        methods: vec![Method::OursSpatial, Method::Blob],
        seeds: 1,
        detector_seeds: 1,
        iterations: 1,
        // The fewest rollouts whose dynamics prior has enough points for this state.
        samples: 3,
        eval_starts: 1,
        split: Split::Validation,
        demo: None,
        detector: None,
        embedding: None,
        frame_embedding: None,
        plan,
        runs: RunSettings {
            appearance_weight: 0.01,
            appearance_components: 2,
            frame_weight: 1.0,
            min_score: 0.5,
            final_weight: LearnConfig::default().final_weight,
            learn: LearnConfig::default(),
            tracking: TrackingByPerception {
                detector: kalman(PerceptionKind::Detector),
                segmentation: kalman(PerceptionKind::Gt),
                blob: kalman(PerceptionKind::Blob),
            },
            fused_views: Vec::new(),
            start_radius: 0.10,
            local: None,
        },
        out,
    }
}

/// results.json with every clock reading (`seconds`, a detector's `train_seconds`) set to 0.
fn json_without_clock(path: &Path) -> serde_json::Value {
    fn walk(v: &mut serde_json::Value) {
        match v {
            serde_json::Value::Object(m) => {
                for (k, x) in m.iter_mut() {
                    if k.ends_with("seconds") {
                        *x = serde_json::json!(0);
                    } else {
                        walk(x);
                    }
                }
            }
            serde_json::Value::Array(a) => a.iter_mut().for_each(walk),
            _ => {}
        }
    }
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
    walk(&mut v);
    v
}

/// report.md with the seconds column of its stage-time table masked.
fn report_without_clock(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap();
    let mut rows = 0;
    let masked: Vec<String> = text
        .lines()
        .map(|l| {
            let cells: Vec<&str> = l.split('|').collect();
            let timed =
                cells.len() == 5 && cells[2].trim().trim_matches('*').parse::<f64>().is_ok();
            if timed && l.starts_with("| ") {
                rows += 1;
                format!("|{}| t |{}|", cells[1], cells[3])
            } else {
                l.to_string()
            }
        })
        .collect();
    assert!(rows >= 5, "the stage-time table was not found:\n{text}");
    masked.join("\n")
}

#[test]
fn jobs_run_apart_and_merged_give_the_one_machine_results() {
    let tmp = tempfile::tempdir().unwrap();
    // Both runs write under the same path (the report names its inputs' paths).
    let out = tmp.path().join("exp");
    let cfg = tiny(out.clone());

    // With two learning seeds and two detectors: the detector of a detector seed is built
    // once, by its job, and read by the runs of every learning seed.
    let wider = ExperimentConfig {
        seeds: 2,
        detector_seeds: 2,
        ..cfg.clone()
    };
    let list = jobs(&wider).unwrap();
    let ids: Vec<&str> = list.iter().map(|j| j.id.as_str()).collect();
    assert_eq!(
        ids,
        [
            "artefacts",
            "detector-d0",
            "detector-d1",
            "run-ours-spatial-d0-s0",
            "run-ours-spatial-d0-s1",
            "run-ours-spatial-d1-s0",
            "run-ours-spatial-d1-s1",
            "run-blob-s0",
            "run-blob-s1"
        ]
    );
    assert_eq!(list[4].needs, ["artefacts", "detector-d0"]);
    assert_eq!(list[5].needs, ["artefacts", "detector-d1"]);
    assert_eq!(list[8].needs, ["artefacts"]);
    assert_eq!(
        list.iter().map(|j| j.phase).collect::<Vec<_>>(),
        [0, 1, 1, 2, 2, 2, 2, 2, 2]
    );

    let list = jobs(&cfg).unwrap();
    assert_eq!(list.len(), 4);

    let one = run_all(&cfg, &Silent).unwrap();
    assert!(one.missing.is_empty());
    std::fs::rename(&out, tmp.path().join("one")).unwrap();

    // A run job started before its detector's job refuses, naming it, and writes nothing.
    run_job(&cfg, "artefacts", &Silent).unwrap();
    let err = run_job(&cfg, "run-ours-spatial-d0-s0", &Silent)
        .unwrap_err()
        .to_string();
    assert!(err.contains("needs job(s) detector-d0"), "{err}");
    assert!(!out.join("runs").join("ours-spatial-d0-s0").exists());
    let err = merge(&cfg).unwrap_err().to_string();
    assert!(err.contains("detector-d0 have not finished"), "{err}");
    assert!(run_job(&cfg, "run-nothing", &Silent).is_err());

    // Each later phase's jobs at once, last first.
    for phase in [1, 2] {
        let of_phase: Vec<_> = list.iter().rev().filter(|j| j.phase == phase).collect();
        std::thread::scope(|s| {
            for job in &of_phase {
                let cfg = &cfg;
                s.spawn(move || run_job(cfg, &job.id, &Silent).unwrap());
            }
        });
    }
    let merged = merge(&cfg).unwrap();
    assert_eq!(merged.table, one.table);

    let one_dir = tmp.path().join("one");
    let csv = std::fs::read(out.join("results.csv")).unwrap();
    assert_eq!(csv, std::fs::read(one_dir.join("results.csv")).unwrap());
    for plot in ["success.png", "cost.png"] {
        assert_eq!(
            std::fs::read(out.join(plot)).unwrap(),
            std::fs::read(one_dir.join(plot)).unwrap(),
            "{plot}"
        );
    }
    // Every run left its figures: its held-out row at least.
    let csv = String::from_utf8(csv).unwrap();
    assert_eq!(csv.matches(",heldout,").count(), 2, "{csv}");
    assert_eq!(
        json_without_clock(&out.join("results.json")),
        json_without_clock(&one_dir.join("results.json"))
    );
    assert_eq!(
        report_without_clock(&out.join("report.md")),
        report_without_clock(&one_dir.join("report.md"))
    );
    // The same folder for an experiment with one method more: the artefact job ran without
    // it (no frame-wide embedding), so the new method's run refuses until it runs again.
    let more = ExperimentConfig {
        methods: vec![Method::OursSpatial, Method::Blob, Method::Tcn],
        ..cfg.clone()
    };
    let err = run_job(&more, "run-tcn-s0", &Silent)
        .unwrap_err()
        .to_string();
    assert!(err.contains("needs job(s) artefacts"), "{err}");
    assert!(merge(&more).is_err());

    let runs = list
        .iter()
        .filter(|j| matches!(j.kind, JobKind::Run { .. }))
        .count();
    assert_eq!(runs, 2);
}

/// A given demonstration is the one a detector job reads: the detector's folder records no
/// demonstration of its own (it did once, from the plan, and so ignored `--demo`), and its
/// clutter is cut from the given one.
#[test]
fn a_detector_job_reads_the_given_demonstration() {
    let tmp = tempfile::tempdir().unwrap();
    // A demonstration recorded elsewhere, as a user's `--demo` would be.
    let source = tiny(tmp.path().join("source"));
    run_job(&source, "artefacts", &Silent).unwrap();
    let demo = tmp.path().join("source/artefacts/demo/episode");
    assert!(demo.join("episode.json").exists());

    let cfg = ExperimentConfig {
        demo: Some(demo),
        ..tiny(tmp.path().join("exp"))
    };
    run_job(&cfg, "artefacts", &Silent).unwrap();
    run_job(&cfg, "detector-d0", &Silent).unwrap();
    let root = tmp.path().join("exp/artefacts");
    assert!(
        !root.join("demo").exists(),
        "the given demonstration is not recorded again"
    );
    let own = root.join("detector-seed-0");
    assert!(
        !own.join("demo").exists(),
        "the detector recorded its own demonstration"
    );
    assert!(own.join("clutter/stage.json").exists());
    assert!(own.join("detector/stage.json").exists());
}

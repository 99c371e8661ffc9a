//! `detector train --demo`: the pipeline's two detector rounds by hand, from camera-only
//! recordings, with the demonstration's clutter cut without ground truth; bad input is refused
//! by name and leaves nothing behind.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn dreamitate(args: &[&str], paths: &[(&str, &Path)]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_dreamitate"));
    cmd.args(args);
    for (flag, path) in paths {
        cmd.arg(flag).arg(path);
    }
    cmd.output().unwrap()
}

fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Records a camera-only Block-on-Block demonstration (seed `seed`, `views` views, `width`
/// pixels wide) and background episode, and cuts the bank; returns (demo, background, bank).
fn inputs(root: &Path, seed: &str, views: &str) -> (PathBuf, PathBuf, PathBuf) {
    let (demo, bg, bank) = (root.join("demo"), root.join("bg"), root.join("bank"));
    let task = ["--task", "block-on-block", "--camera-only"];
    let mut args = vec!["sim", "demo", "--seed", seed, "--views", views];
    args.extend(task);
    ok(&dreamitate(&args, &[("--out", &demo)]));
    let mut args = vec!["sim", "background"];
    args.extend(task);
    ok(&dreamitate(&args, &[("--out", &bg)]));
    ok(&dreamitate(
        &[
            "bank",
            "create",
            "--frames",
            "1,2,3,4",
            "--labels",
            "red_cube,blue_cube",
        ],
        &[("--episode", &bg), ("--out", &bank)],
    ));
    (demo, bg, bank)
}

fn no_ground_truth_in(episode: &Path) {
    assert!(!episode.join("cam0").join("instance").exists());
    let meta = std::fs::read_to_string(episode.join("episode.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&meta).unwrap();
    assert!(v["instances"].as_object().is_none_or(|m| m.is_empty()));
    for f in v["frames"].as_array().unwrap() {
        assert!(f["objects"].as_array().is_none_or(|o| o.is_empty()));
    }
}

fn figures(stage: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(stage.join("stage.json")).unwrap();
    serde_json::from_str::<serde_json::Value>(&text).unwrap()["figures"].clone()
}

#[test]
fn detector_train_demo_cuts_the_clutter_of_a_camera_only_demonstration() {
    let tmp = tempfile::tempdir().unwrap();
    let (demo, bg, bank) = inputs(tmp.path(), "0", "1");
    no_ground_truth_in(&demo);
    no_ground_truth_in(&bg);
    let out = tmp.path().join("det");
    let run = dreamitate(
        &["detector", "train", "--steps", "150", "--seed", "0"],
        &[
            ("--bank", &bank),
            ("--backgrounds", &bg),
            ("--demo", &demo),
            ("--out", &out),
        ],
    );
    ok(&run);
    let stdout = String::from_utf8_lossy(&run.stdout);
    for stage in ["detector-bank", "clutter", "detector"] {
        assert!(out.join(stage).join("stage.json").exists(), "{stage}");
    }
    assert!(out.join("detector/model/model.safetensors").exists());
    assert!(stdout.contains("detector/model"), "{stdout}");
    // The rounds' split of the steps: a third in the first round.
    assert_eq!(figures(&out.join("detector-bank"))["steps"], 50);
    assert_eq!(figures(&out.join("detector"))["steps"], 100);
    // The clutter stage read the demonstration's every other frame and cut distractors from
    // the frames where the first round found both cubes: the arm, by background subtraction.
    let cut = figures(&out.join("clutter"));
    let frames = cut["frames"].as_u64().unwrap();
    let demo_frames = serde_json::from_str::<serde_json::Value>(
        &std::fs::read_to_string(demo.join("episode.json")).unwrap(),
    )
    .unwrap()["frames"]
        .as_array()
        .unwrap()
        .len() as u64;
    assert_eq!(
        frames + cut["skipped_frames"].as_u64().unwrap(),
        demo_frames.div_ceil(2)
    );
    assert!(frames > 0, "{cut}");
    let distractors = cut["distractors"].as_u64().unwrap();
    assert!(distractors > 0, "{cut}");
    let scenes = std::fs::read_dir(out.join("clutter/scenes"))
        .unwrap()
        .count() as u64;
    assert_eq!(scenes, cut["scenes"].as_u64().unwrap());
    // The bank with the distractors keeps the 8 object crops and adds exactly those cut.
    let grown: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("clutter/bank/bank.json")).unwrap())
            .unwrap();
    let crops = grown["crops"].as_array().unwrap();
    let cut_crops = crops.iter().filter(|c| c["distractor"] == true).count() as u64;
    assert_eq!(
        (crops.len() as u64 - cut_crops, cut_crops),
        (8, distractors)
    );
    // Nothing was written into the inputs.
    assert!(!demo.join("clutter").exists() && !bg.join("clutter").exists());
    // `bank clutter` with the first round's detector is the same stage: the same files, byte
    // for byte (its stage.json differs in the time taken alone).
    let again = tmp.path().join("again");
    ok(&dreamitate(
        &["bank", "clutter"],
        &[
            ("--episode", &demo),
            ("--background", &bg),
            ("--bank", &bank),
            ("--detector", &out.join("detector-bank/model")),
            ("--out", &again),
        ],
    ));
    let mut compared = 0;
    for sub in ["bank", "bank/crops", "scenes"] {
        for e in std::fs::read_dir(out.join("clutter").join(sub)).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                continue;
            }
            let name = p.file_name().unwrap();
            let copy = again.join("clutter").join(sub).join(name);
            assert_eq!(
                std::fs::read(&p).unwrap(),
                std::fs::read(&copy).unwrap(),
                "{p:?}"
            );
            compared += 1;
        }
    }
    assert!(compared as u64 > 8 + distractors, "{compared}");
    assert_eq!(figures(&again.join("clutter"))["distractors"], distractors);
}

#[test]
fn detector_train_demo_refuses_bad_input_by_name_and_writes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let (demo, bg, bank) = inputs(tmp.path(), "0", "1");
    let out = tmp.path().join("det");
    let train = |extra: &[&str], paths: &[(&str, &Path)]| {
        let mut args = vec!["detector", "train", "--steps", "2"];
        args.extend(extra);
        let mut all: Vec<(&str, &Path)> = vec![("--bank", &bank), ("--out", &out)];
        all.extend(paths);
        let run = dreamitate(&args, &all);
        assert!(!run.status.success());
        let listed: Vec<String> = std::fs::read_dir(tmp.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(
            listed.iter().all(|n| !n.starts_with("det")),
            "left behind: {listed:?}"
        );
        String::from_utf8_lossy(&run.stderr).into_owned()
    };
    // Two backgrounds: the rounds need the one background episode.
    let err = train(
        &[],
        &[
            ("--backgrounds", &bg),
            ("--backgrounds", &bg),
            ("--demo", &demo),
        ],
    );
    assert!(err.contains("one background episode"), "{err}");
    // A demonstration that is not there.
    let err = train(
        &[],
        &[("--backgrounds", &bg), ("--demo", &tmp.path().join("none"))],
    );
    assert!(err.contains("opening the demonstration"), "{err}");
    // A bank without the demonstration's task objects (Block-in-Bowl's bowl).
    let other = tmp.path().join("bib-demo");
    ok(&dreamitate(
        &[
            "sim",
            "demo",
            "--task",
            "block-in-bowl",
            "--camera-only",
            "--seed",
            "0",
        ],
        &[("--out", &other)],
    ));
    let err = train(&[], &[("--backgrounds", &bg), ("--demo", &other)]);
    assert!(err.contains("has no 'bowl'"), "{err}");
    // Options of the one-round training that the rounds do not take.
    let err = train(
        &["--minutes", "1"],
        &[("--backgrounds", &bg), ("--demo", &demo)],
    );
    assert!(err.contains("cannot be used with"), "{err}");
    // `bank clutter` without a detector, or with a bank that lacks the task's objects.
    let clutter = |demo: &Path, detector: &Path| {
        let run = dreamitate(
            &["bank", "clutter"],
            &[
                ("--episode", demo),
                ("--background", &bg),
                ("--bank", &bank),
                ("--detector", detector),
                ("--out", &out),
            ],
        );
        assert!(!run.status.success() && !out.exists());
        String::from_utf8_lossy(&run.stderr).into_owned()
    };
    let err = clutter(&demo, &tmp.path().join("none"));
    assert!(err.contains("reading the detector"), "{err}");
    // A demonstration seen by another camera: found once the first round has trained, and
    // its model is not left behind either.
    let moved = tmp.path().join("demo-views");
    ok(&dreamitate(
        &[
            "sim",
            "demo",
            "--task",
            "block-on-block",
            "--camera-only",
            "--seed",
            "0",
            "--width",
            "128",
            "--height",
            "96",
        ],
        &[("--out", &moved)],
    ));
    let err = train(&[], &[("--backgrounds", &bg), ("--demo", &moved)]);
    assert!(
        err.contains("not the camera of the background episode"),
        "{err}"
    );
}

//! `detector train --resume` on a training that already reached its last step says so and
//! leaves the model as it is (it used to print "loss NaN -> NaN").

use std::path::Path;
use std::process::{Command, Output};

fn run(args: &[&str], paths: &[(&str, &Path)]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_dreamitate"));
    c.args(args);
    for (flag, p) in paths {
        c.arg(flag).arg(p);
    }
    let out = c.output().unwrap();
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

#[test]
fn resuming_a_finished_training_says_it_is_finished() {
    let tmp = tempfile::tempdir().unwrap();
    let (bg, bank, model) = (
        tmp.path().join("bg"),
        tmp.path().join("bank"),
        tmp.path().join("model"),
    );
    run(
        &[
            "sim",
            "background",
            "--task",
            "block-on-block",
            "--placements",
            "1",
        ],
        &[("--out", &bg)],
    );
    run(
        &[
            "bank",
            "create",
            "--background-frame",
            "0",
            "--frames",
            "1",
            "--labels",
            "left,right",
        ],
        &[("--episode", &bg), ("--out", &bank)],
    );
    let run_args = [
        "detector",
        "train",
        "--steps",
        "2",
        "--batch",
        "2",
        "--checkpoint-every",
        "1",
    ];
    let paths = [
        ("--bank", bank.as_path()),
        ("--backgrounds", bg.as_path()),
        ("--out", model.as_path()),
    ];
    run(&run_args, &paths);
    let weights = std::fs::read(model.join("model.safetensors")).unwrap();
    let resumed: Vec<&str> = run_args.iter().copied().chain(["--resume"]).collect();
    let out = run(&resumed, &paths);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("training is finished"), "{stdout}");
    assert!(!stdout.contains("NaN"), "{stdout}");
    assert_eq!(
        std::fs::read(model.join("model.safetensors")).unwrap(),
        weights
    );
}

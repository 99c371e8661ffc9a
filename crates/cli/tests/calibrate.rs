//! `dreamitate sim calibration` then `dreamitate calibrate`: the camera pose recovered from a
//! simulated recording with the RealSense model, written as JSON and into an episode; and the
//! errors a bad recording gets.

use std::path::Path;
use std::process::{Command, Output};

fn dreamitate(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dreamitate"))
        .args(args)
        .output()
        .unwrap()
}

fn text(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Distance (m) and angle (degrees) between two poses as `episode.json` stores them.
fn difference(a: &serde_json::Value, b: &serde_json::Value) -> (f64, f64) {
    let t = |v: &serde_json::Value, i: usize| v["translation"][i].as_f64().unwrap();
    let q = |v: &serde_json::Value, i: usize| v["rotation"][i].as_f64().unwrap();
    let dp = (0..3)
        .map(|i| (t(a, i) - t(b, i)).powi(2))
        .sum::<f64>()
        .sqrt();
    let dot = (0..4)
        .map(|i| q(a, i) * q(b, i))
        .sum::<f64>()
        .abs()
        .min(1.0);
    (dp, 2.0 * dot.acos().to_degrees())
}

fn record(dir: &Path, extra: &[&str]) {
    let mut args = vec!["sim", "calibration", "--out", text(dir), "--seed", "4"];
    args.extend_from_slice(extra);
    let out = dreamitate(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn calibrate_recovers_the_camera_and_writes_it_into_an_episode() {
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("calib");
    record(&rec, &["--poses", "8", "--sensor", "realsense"]);
    // A second episode whose camera pose is unknown (identity) until the calibration fills it.
    let target = tmp.path().join("target");
    record(
        &target,
        &["--poses", "3", "--width", "64", "--height", "48"],
    );
    let meta_path = target.join("episode.json");
    let mut meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&meta_path).unwrap()).unwrap();
    let truth = meta["views"][0]["camera"]["pose"].clone();
    meta["views"][0]["camera"]["pose"] =
        serde_json::json!({"translation": [0.0, 0.0, 0.0], "rotation": [0.0, 0.0, 0.0, 1.0]});
    std::fs::write(&meta_path, serde_json::to_string(&meta).unwrap()).unwrap();

    let json = tmp.path().join("camera.json");
    let out = dreamitate(&[
        "calibrate",
        text(&rec),
        "--board",
        "6x5",
        "--square",
        "0.025",
        "--out",
        text(&json),
        "--write-into",
        text(&target),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("reprojection"), "{stdout}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let (dp, dr) = difference(&report["base_from_camera"], &truth);
    assert!(dp <= 2e-3 && dr <= 0.3, "{dp} m, {dr}°");
    assert_eq!(report["views"].as_array().unwrap().len(), 8);
    assert!(report["rms_px"].as_f64().unwrap() < 0.5);
    let back: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&meta_path).unwrap()).unwrap();
    let (dp, dr) = difference(
        &back["views"][0]["camera"]["pose"],
        &report["base_from_camera"],
    );
    assert!(dp < 1e-9 && dr < 1e-6, "written pose {dp} m, {dr}° off");
    // Everything else of the episode is as it was.
    assert_eq!(back["steps"], meta["steps"]);

    // The output exists now: refused without --force.
    let out = dreamitate(&[
        "calibrate",
        text(&rec),
        "--board",
        "6x5",
        "--square",
        "0.025",
        "--out",
        text(&json),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--force"));
}

#[test]
fn bad_recordings_get_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let fails = |args: &[&str], want: &str| {
        let out = dreamitate(args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        // 101 would be a panic; an error the binary reports exits 1.
        assert_eq!(out.status.code(), Some(1), "{stderr}");
        assert!(stderr.contains(want), "wanted '{want}' in: {stderr}");
    };
    let missing = tmp.path().join("nothing");
    fails(
        &[
            "calibrate",
            text(&missing),
            "--board",
            "6x5",
            "--square",
            "0.025",
        ],
        "does not exist",
    );
    // Translations only: the camera's orientation is undetermined.
    let flat = tmp.path().join("flat");
    record(
        &flat,
        &[
            "--poses", "4", "--tilt", "0", "--width", "320", "--height", "240",
        ],
    );
    fails(
        &[
            "calibrate",
            text(&flat),
            "--board",
            "6x5",
            "--square",
            "0.025",
        ],
        "never turns",
    );
    // A board of another size is never found.
    fails(
        &[
            "calibrate",
            text(&flat),
            "--board",
            "7x6",
            "--square",
            "0.025",
        ],
        "found in 0 of 4 frames",
    );
    // Boards that look alike turned by 180° are refused before anything is read.
    fails(
        &[
            "calibrate",
            text(&flat),
            "--board",
            "6x6",
            "--square",
            "0.025",
        ],
        "one count must be even",
    );
    // A malformed size is a usage error (exit 2, as every argument clap refuses).
    let out = dreamitate(&[
        "calibrate",
        text(&flat),
        "--board",
        "6by5",
        "--square",
        "0.025",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("expected COLSxROWS"));
}

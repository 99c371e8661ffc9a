//! The quickstart end to end at small budgets: every stage runs from camera-only recordings,
//! and no file a pipeline stage reads holds ground truth.

use std::path::Path;
use std::process::Command;

fn no_ground_truth_in(episode: &Path) {
    assert!(
        !episode.join("cam0").join("instance").exists(),
        "{}: instance images in a pipeline input",
        episode.display()
    );
    let meta = std::fs::read_to_string(episode.join("episode.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&meta).unwrap();
    assert!(
        v["instances"].as_object().is_none_or(|m| m.is_empty()),
        "{meta}"
    );
    assert!(v["success"].is_null(), "{}", episode.display());
    assert!(v["extra"].as_object().is_none_or(|m| m.is_empty()));
    for f in v["frames"].as_array().unwrap() {
        assert!(f["objects"].as_array().is_none_or(|o| o.is_empty()));
    }
    for s in v["steps"].as_array().unwrap() {
        assert!(
            s["holding"].is_null(),
            "the held object's label is ground truth"
        );
    }
}

#[test]
fn the_quickstart_runs_end_to_end_on_camera_only_recordings() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("qs");
    let status = Command::new(env!("CARGO_BIN_EXE_dreamitate"))
        .args(["quickstart", "--out"])
        .arg(&out)
        .args([
            "--detector-steps",
            "90",
            "--embed-steps",
            "10",
            "--iterations",
            "1",
            "--samples",
            "15",
            "--eval-starts",
            "2",
            "--redream-rounds",
            "1",
        ])
        .status()
        .unwrap();
    assert!(status.success(), "quickstart failed: {status}");
    for stage in [
        "demo",
        "background",
        "bank",
        "detector-bank",
        "clutter",
        "detector",
        "redream",
        "embedding",
        "learn",
    ] {
        assert!(
            out.join(stage).join("stage.json").exists(),
            "{stage} incomplete"
        );
    }
    no_ground_truth_in(&out.join("demo").join("episode"));
    no_ground_truth_in(&out.join("background").join("episode"));
    assert!(out.join("bank").join("bank").join("naming.png").exists());
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("test starts"), "{report}");
    assert!(!report.contains("ground-truth perception"), "{report}");
    // Ground truth appears only in evaluation: the bank's IoU and the trials.
    assert!(out.join("bank-eval").join("iou.json").exists());
    // The page beside the report: every link names a file in the run folder, and every test
    // start has its animation; `view` prints its path.
    let page = out.join("report.html");
    let html = std::fs::read_to_string(&page).unwrap();
    assert_eq!(
        dreamitate_report::links::broken_links(&page).unwrap(),
        Vec::<(String, String)>::new()
    );
    for i in 0..2 {
        assert!(
            html.contains(&format!("learn/run/rollouts/test-{i}.png")),
            "{i}"
        );
        // Drawn with the tracked centroids the rollout recorded.
        assert!(
            html.contains(&format!("report-files/test-{i}-tracked.png")),
            "{i}"
        );
    }
    // The demonstration's track as the learner measured it: one step per control step, every
    // task object with a centroid, drawn on the page.
    use dreamitate_imitate::tracked::TrackLog;
    let run = out.join("learn").join("run");
    let demo_track = TrackLog::load(&run.join(dreamitate_imitate::run::DEMO_TRACK_FILE)).unwrap();
    assert!(demo_track.steps.len() > 5, "{}", demo_track.steps.len());
    assert!(
        demo_track
            .steps
            .iter()
            .all(|s| s.objects.len() == demo_track.labels.len())
    );
    assert!(html.contains("report-files/tracked.png"));
    let rollouts: Vec<dreamitate_imitate::agent::RolloutRecord> = serde_json::from_str(
        &std::fs::read_to_string(run.join("quickstart-evaluation.json")).unwrap(),
    )
    .unwrap();
    assert!(
        rollouts
            .iter()
            .all(|r| r.track.as_ref().is_some_and(|t| !t.steps.is_empty()))
    );
    let view = Command::new(env!("CARGO_BIN_EXE_dreamitate"))
        .arg("view")
        .arg(&out)
        .output()
        .unwrap();
    assert!(view.status.success());
    assert_eq!(
        String::from_utf8_lossy(&view.stdout).trim(),
        page.display().to_string()
    );
    // The page in a browser: every image and animation loads and the console stays silent;
    // its screenshot goes to target/report-screenshots/ (skipped, saying so, where no
    // Chromium is on the PATH; CI installs one, so there it must run).
    use dreamitate_report::browser;
    match browser::find_chromium() {
        Some(chrome) => {
            let l = browser::load(&chrome, &page).unwrap();
            assert!(l.is_clean() && l.images >= 8, "{l:?}");
            let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/report-screenshots");
            std::fs::create_dir_all(&dir).unwrap();
            let shot = dir.join("quickstart-pixels-only.png");
            browser::screenshot(&chrome, &page, &shot, 1280, 2400).unwrap();
            assert!(shot.metadata().unwrap().len() > 10_000);
            println!(
                "{} images loaded in {} ms; {}",
                l.images,
                l.load_ms,
                shot.display()
            );
        }
        None => {
            assert!(
                std::env::var_os("DREAMITATE_REQUIRE_BROWSER").is_none(),
                "DREAMITATE_REQUIRE_BROWSER is set (.ci/run found or installed Chromium) but no Chromium was found"
            );
            println!("SKIPPED the browser check of the quickstart's page: no Chromium on the PATH");
        }
    }
}

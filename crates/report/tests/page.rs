//! The quickstart's and the experiment's pages built from run folders: the pipeline's own
//! stages at tiny budgets (demonstration, background, bank, a detector of a few steps,
//! clutter), and the learning stage's files written with the crates' record types. Every link
//! must name a file in the folder, and a headless Chromium must load every image with no
//! error (skipped, saying so, where no Chromium can be installed or run).

use dreamitate_core::{Recording, io};
use dreamitate_embed::pipeline::StepReward;
use dreamitate_imitate::agent::RolloutRecord;
use dreamitate_imitate::learn::IterationRecord;
use dreamitate_imitate::robot::Verdict;
use dreamitate_imitate::tracked::{TrackLog, TrackedObject, TrackedStatus, TrackedStep};
use dreamitate_pipeline::figures::LearnFigures;
use dreamitate_pipeline::{Stages, TaskPlan, artefacts};
use dreamitate_report::html::{Img, Page};
use dreamitate_report::quickstart::{self, EVALUATION_FILE, RUN_DIR, stage};
use dreamitate_report::{PAGE, browser, links};
use dreamitate_sim::tasks::TaskKind;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

fn verdict(success: bool, offset_mm: f64) -> Verdict {
    Verdict {
        success,
        detail: format!("placed {offset_mm} mm from the goal"),
        placement_offset_m: Some(offset_mm / 1000.0),
    }
}

/// A learning run's spec on `demo`, for a run folder written by the run crate's own writer.
fn learn_spec(demo: &Path) -> dreamitate_imitate::run::RunSpec {
    use dreamitate_embed::state::StateConfig;
    use dreamitate_embed::track::Tracking;
    use dreamitate_imitate::agent::Starts;
    use dreamitate_imitate::learn::LearnConfig;
    use dreamitate_imitate::run::{PerceptionKind, RunSpec};
    RunSpec {
        task: TaskKind::BlockOnBlock,
        demo: demo.to_owned(),
        view: 0,
        fused_views: Vec::new(),
        perception: PerceptionKind::Detector,
        detector: None,
        embedding: None,
        state: StateConfig {
            tracking: Tracking::HoldLast,
            ..StateConfig::default()
        },
        start_radius: 0.1,
        starts: Starts::Random,
        learn: LearnConfig::default(),
        options: None,
        appearance_components: None,
        scene: None,
        start_xy: None,
        blob_colours: None,
    }
}

/// A controller of zero actions for [`learn_spec`]'s run folders.
fn controller() -> dreamitate_pilqr::LinearGaussianController {
    dreamitate_pilqr::LinearGaussianController::from_mean_actions(
        &nalgebra::DMatrix::zeros(5, 4),
        3,
        0.1,
    )
    .unwrap()
}

/// A track of `demo`'s task objects at its frames `frames` through view 0's recorded camera, a
/// stand-in for what φ's tracker made of them (the recordings here are camera-only, so the
/// centroids are made up: each object 0.9 m ahead of the camera, moving 1 cm per step): the
/// second object coasted over the steps `coast`, re-acquired at the step after.
fn track_over(demo: &Recording, frames: &[usize], coast: std::ops::Range<usize>) -> TrackLog {
    let labels = demo.meta().labels.clone();
    let camera = *demo.camera(0).unwrap();
    TrackLog {
        labels: labels.clone(),
        steps: frames
            .iter()
            .enumerate()
            .map(|(k, &i)| TrackedStep {
                frame: i,
                camera,
                objects: (0..labels.len())
                    .map(|o| TrackedObject {
                        status: match (o, coast.contains(&k), k == coast.end) {
                            (1, true, _) => TrackedStatus::Coasted,
                            (1, _, true) => TrackedStatus::Reacquired,
                            _ => TrackedStatus::Detected,
                        },
                        centroid: Some(camera.pose.transform_point([
                            0.08 * o as f64 - 0.04,
                            0.01 * k as f64 - 0.05,
                            0.9,
                        ])),
                    })
                    .collect(),
            })
            .collect(),
    }
}

/// A quickstart folder: the pipeline's stages for real (tiny detector), the learn and reward
/// stages' files as their writers type them: the run folder by the run crate's `save_run`,
/// the learn stage's record by the stage runner with the learn stage's figures type.
fn quickstart_fixture(out: &Path) -> TaskPlan {
    let mut plan = TaskPlan::for_task(TaskKind::BlockOnBlock, 0).unwrap();
    plan.set_detector_steps(4).unwrap();
    plan.detector_max_minutes = None;
    let mut st = Stages::new(out);
    let demo = artefacts::demo(&mut st, &plan).unwrap();
    artefacts::detector(&mut st, &plan).unwrap();
    let reward = out.join(stage::REWARD);
    for (trial, slope) in [("correct", -0.01), ("wrong", -0.05)] {
        let steps: Vec<StepReward> = (0..20)
            .map(|t| StepReward {
                step: t,
                demo_frame: t,
                trial_frame: t,
                reward: slope * t as f64,
                block_sq_dist: Vec::new(),
                trial_missing: if t == 7 {
                    vec!["red_cube".into()]
                } else {
                    Vec::new()
                },
            })
            .collect();
        io::write_json(&reward.join(quickstart::reward_file(trial)), &steps).unwrap();
    }
    let run = out.join(stage::LEARN).join(RUN_DIR);
    let its: Vec<IterationRecord> = (0..3)
        .map(|i| IterationRecord {
            iteration: i,
            mean_cost: 10.0 - 3.0 * i as f64,
            std_cost: 1.0,
            successes: 5 * i,
            rollouts: 15,
            kl_mean: 0.1,
            model_error: None,
            seconds: 1.0,
            records: Vec::new(),
        })
        .collect();
    dreamitate_imitate::run::save_run(&run, &learn_spec(demo.dir()), &controller(), &its).unwrap();
    // What the controller saw: here the demonstration's frames stand in for it.
    let shown: Vec<usize> = (0..demo.num_frames().min(12)).collect();
    let frames: Vec<_> = shown
        .iter()
        .map(|&i| demo.frame(0, i).unwrap().into_parts().0)
        .collect();
    let rollouts = vec![
        RolloutRecord {
            start: 1,
            verdict: Some(verdict(true, 4.0)),
            tracked_frames: 0,
            track: Some(track_over(&demo, &shown, 0..0)),
        },
        RolloutRecord {
            start: 2,
            verdict: Some(verdict(false, 23.5)),
            tracked_frames: 3,
            track: Some(track_over(&demo, &shown, 4..7)),
        },
    ];
    io::write_json(&run.join(EVALUATION_FILE), &rollouts).unwrap();
    track_over(
        &demo,
        &dreamitate_report::anim::pick(demo.num_frames(), 20),
        5..8,
    )
    .save(&run.join(dreamitate_imitate::run::DEMO_TRACK_FILE))
    .unwrap();
    quickstart::write_rollouts(&run, &[frames.clone(), frames], 10.0).unwrap();
    st.run(stage::LEARN, "learn with PILQR", |_| {
        Ok(LearnFigures {
            iterations: 3,
            samples: 15,
            starts: 2,
            successes: 1,
            success_rate: 0.5,
            per_iteration: "0: 10.000, 0/15; 1: 7.000, 5/15; 2: 4.000, 10/15".into(),
            perception: dreamitate_imitate::run::PerceptionKind::Detector,
        })
    })
    .unwrap();
    std::fs::write(out.join("report.md"), "# report\n").unwrap();
    plan
}

/// Where the screenshots go: the workspace's target folder.
fn target_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/report-screenshots")
}

/// A Chromium to run, installing Debian's package once if none is found (once per test
/// binary: the tests run in parallel and apt takes one lock).
fn chromium() -> Option<&'static Path> {
    static FOUND: OnceLock<Option<PathBuf>> = OnceLock::new();
    FOUND
        .get_or_init(|| {
            browser::find_chromium().or_else(|| {
                let installed = Command::new("sh")
                    .args([
                        "-c",
                        "(apt-get update -qq && DEBIAN_FRONTEND=noninteractive \
                         apt-get install -y -qq chromium) >/dev/null 2>&1",
                    ])
                    .status()
                    .is_ok_and(|s| s.success());
                if installed {
                    browser::find_chromium()
                } else {
                    None
                }
            })
        })
        .as_deref()
}

/// The browser, or `None` with a message saying the check is skipped. Where .ci/run found or
/// installed Chromium (`DREAMITATE_REQUIRE_BROWSER`), a missing browser fails instead: the check
/// must not vanish silently.
fn chrome() -> Option<&'static Path> {
    let found = chromium();
    if found.is_none() {
        assert!(
            std::env::var_os("DREAMITATE_REQUIRE_BROWSER").is_none(),
            "DREAMITATE_REQUIRE_BROWSER is set (.ci/run found or installed Chromium) but no Chromium was found"
        );
        println!(
            "SKIPPED the browser check: no Chromium on the PATH (Debian: apt-get install chromium)"
        );
    }
    found
}

/// A screenshot of the page's top `height` pixels at 1280 wide, under target/; checks that it
/// decodes at that size and is not blank.
fn screenshot(chrome: &Path, page: &Path, name: &str, height: u32) -> PathBuf {
    std::fs::create_dir_all(target_dir()).unwrap();
    let png = target_dir().join(name);
    let _ = std::fs::remove_file(&png);
    browser::screenshot(chrome, page, &png, 1280, height).unwrap();
    let img = image::open(&png).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (1280, height));
    let first = *img.get_pixel(0, 0);
    let differ = img.pixels().filter(|p| **p != first).count();
    assert!(
        differ > img.len() / 3 / 100,
        "a blank screenshot: {differ} pixels differ from the corner"
    );
    png
}

/// Loads `page` in headless Chromium and checks that every image loaded with no broken link
/// and no console message; saves a screenshot. Returns the load time (ms), or `None` where no
/// Chromium can run.
fn check_in_chromium(page: &Path, shot: &str) -> Option<u64> {
    let chrome = chrome()?;
    let l = browser::load(chrome, page).unwrap();
    assert_eq!(
        l.broken,
        Vec::<String>::new(),
        "images or scripts that failed"
    );
    assert!(l.console.is_empty(), "console messages: {:?}", l.console);
    assert!(l.images > 0 && l.is_clean(), "{l:?}");
    let png = screenshot(chrome, page, shot, 2400);
    println!(
        "screenshot: {}; loaded {}/{} images in {} ms",
        png.display(),
        l.loaded_images,
        l.images,
        l.load_ms
    );
    Some(l.load_ms)
}

#[test]
fn the_browser_check_sees_a_missing_image_and_a_script_error() {
    let Some(chrome) = chrome() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    io::write_rgb_png(
        &dir.join("f/ok.png"),
        &dreamitate_core::RgbImage::from_pixel(8, 8, image::Rgb([200, 30, 30])),
    )
    .unwrap();
    let img = |src: &str| Img {
        src: src.into(),
        alt: src.into(),
        width: Some(64),
        caption: src.into(),
        link: None,
    };
    let mut p = Page::new("a page with faults");
    p.figures(&[img("f/ok.png"), img("f/missing.png")]);
    let html = p
        .finish()
        .replace("</body>", "<script>undefinedFunction();</script>\n</body>");
    let page = dir.join(PAGE);
    std::fs::write(&page, html).unwrap();
    let l = browser::load(chrome, &page).unwrap();
    assert!(!l.is_clean());
    assert_eq!((l.loaded_images, l.images), (1, 2), "{l:?}");
    assert!(l.broken.contains(&"img:f/missing.png".to_string()), "{l:?}");
    assert!(
        l.broken
            .iter()
            .any(|b| b.starts_with("script:") && b.contains("undefinedFunction")),
        "the script error is recorded: {l:?}"
    );
    assert!(
        l.console.iter().any(|c| c.contains("undefinedFunction")),
        "{l:?}"
    );
    // The same page without its faults passes.
    std::fs::write(&page, {
        let mut p = Page::new("a page without faults");
        p.figures(&[img("f/ok.png")]);
        p.finish()
    })
    .unwrap();
    let l = browser::load(chrome, &page).unwrap();
    assert!(l.is_clean() && l.loaded_images == 1, "{l:?}");
}

fn folder_bytes(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            if p.is_dir() {
                folder_bytes(&p)
            } else {
                p.metadata().unwrap().len()
            }
        })
        .sum()
}

#[test]
fn the_quickstart_page_links_only_files_in_its_folder_and_loads_in_a_browser() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("qs");
    let plan = quickstart_fixture(&out);
    let page = quickstart::write(&out, &plan).unwrap();
    assert_eq!(page, out.join(PAGE));
    let html = std::fs::read_to_string(&page).unwrap();
    assert_eq!(
        links::broken_links(&page).unwrap(),
        Vec::<(String, String)>::new()
    );
    // Failures first, with their placement error; every plot inline with axis labels.
    let fail = html
        .find("test start 1: FAILED, placement error 23.5 mm")
        .unwrap();
    let ok = html
        .find("test start 0: success, placement error 4.0 mm")
        .unwrap();
    assert!(fail < ok);
    assert!(
        html.matches("<svg").count() >= 4,
        "detections, reward, cost, success"
    );
    assert!(html.contains("PILQR iteration") && html.contains("control step"));
    for f in [
        "demo.png",
        "background.png",
        "bank.png",
        "dreamed.png",
        "detections.png",
        "tracked.png",
        "test-1-tracked.png",
        "test-0-tracked.png",
    ] {
        assert!(html.contains(&format!("report-files/{f}")), "{f}");
    }
    // The demonstration's track: 3 of its 20 steps coasted, one re-acquired, all shown.
    assert!(
        html.contains("4 of 20 shown frames banded"),
        "tracked demonstration"
    );
    // The demonstration's animation holds every view of each shown frame.
    let demo = Recording::open(out.join("demo/episode")).unwrap();
    let anim = std::fs::File::open(out.join("report-files/demo.png")).unwrap();
    let reader = png::Decoder::new(std::io::BufReader::new(anim))
        .read_info()
        .unwrap();
    let frame_w = demo.frame(0, 0).unwrap().width();
    assert!(reader.info().width >= frame_w * demo.num_views() as u32);
    assert!(reader.info().animation_control().unwrap().num_frames > 1);
    // Written again over itself: the old page's files are replaced, not mixed in.
    quickstart::write(&out, &plan).unwrap();
    assert!(links::broken_links(&page).unwrap().is_empty());
    // An episode folder's own page (`dreamitate view EPISODE`).
    let episode_page =
        dreamitate_report::episode::write_episode_page(&out.join("demo/episode")).unwrap();
    assert!(links::broken_links(&episode_page).unwrap().is_empty());
    assert!(
        Recording::open(out.join("demo/episode")).is_ok(),
        "the episode still opens"
    );
    println!(
        "quickstart fixture page: {} bytes loaded, {} in report-files/",
        page_weight(&page),
        folder_bytes(&out.join("report-files"))
    );
    check_in_chromium(&page, "quickstart-fixture.png");
}

#[test]
fn a_folder_that_is_not_a_run_is_refused_and_gets_no_page() {
    let tmp = tempfile::tempdir().unwrap();
    let plan = TaskPlan::for_task(TaskKind::BlockOnBlock, 0).unwrap();
    let e = quickstart::write(tmp.path(), &plan)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("demonstration") && e.contains("quickstart run folder"),
        "{e}"
    );
    assert!(!tmp.path().join(PAGE).exists());
    assert!(!tmp.path().join(dreamitate_report::FILES).exists());
    let e = dreamitate_report::experiment::write(tmp.path())
        .unwrap_err()
        .to_string();
    assert!(e.contains("results.json"), "{e}");
    assert!(!tmp.path().join(PAGE).exists());
}

/// An experiment folder of 3 methods × 10 seeds: results.json and each run's files as the
/// command writes them, its held-out rollout rendered from a recorded episode's frames (one
/// tile per step, as many steps as a learned rollout has), and the demonstration recorded by
/// the pipeline's own stage.
fn experiment_fixture(out: &Path) {
    let plan = TaskPlan::for_task(TaskKind::BlockOnBlock, 0).unwrap();
    let mut st = Stages::new(out.join("artefacts"));
    let demo = artefacts::demo(&mut st, &plan).unwrap();
    let picked = dreamitate_report::anim::pick(demo.num_frames(), 40);
    let frames: Vec<_> = picked
        .iter()
        .map(|&i| demo.frame(0, i).unwrap().into_parts().0)
        .collect();
    let methods = ["ours", "ours_spatial", "blob"];
    let mut runs = Vec::new();
    for (m, method) in methods.iter().enumerate() {
        for seed in 0..10u64 {
            let success = !(seed + m as u64).is_multiple_of(4);
            let run = serde_json::json!({
                "method": method, "seed": seed, "detector_seed": 0,
                "success": [0.2, 0.6, 0.8], "cost": [10.0, 7.0, 5.0],
                "model_error_spatial": [null, 0.3, 0.2], "tracked_fraction": [0.0, 0.0, 0.0],
                "heldout_success": if success { 0.9 } else { 0.4 },
                "heldout_tracked_fraction": 0.0, "heldout_median_offset_mm": 6.5,
                "seconds": 120.0, "error": null,
            });
            let dir = out
                .join("runs")
                .join(format!("{}-d0-s{seed}", method.replace('_', "-")));
            io::write_json(&dir.join(dreamitate_report::experiment::RUN_FILE), &run).unwrap();
            let evaluation: Vec<RolloutRecord> = (0..10)
                .map(|k| RolloutRecord {
                    start: k,
                    verdict: Some(verdict(k != 0 || success, 6.5)),
                    tracked_frames: 0,
                    track: None,
                })
                .collect();
            io::write_json(
                &dir.join(dreamitate_imitate::run::EVALUATION_FILE),
                &evaluation,
            )
            .unwrap();
            // Sheet, frames and record as `write_rendered_rollouts` keeps them, the track
            // included.
            dreamitate_imitate::run::save_rendered_rollout(
                &dir,
                0,
                &frames,
                &RolloutRecord {
                    start: 0,
                    verdict: Some(verdict(success, 6.5)),
                    tracked_frames: 3,
                    track: Some(track_over(&demo, &picked, 10..13)),
                },
            )
            .unwrap();
            runs.push(run);
        }
    }
    let summary: Vec<serde_json::Value> = methods
        .iter()
        .map(|m| {
            serde_json::json!({
                "method": m, "runs": 10, "failed_runs": 0,
                "success_mean": [0.2, 0.6, 0.8], "success_std": [0.1, 0.1, null],
                "relative_cost_mean": [1.0, 0.7, 0.5], "relative_cost_std": [0.0, 0.1, 0.1],
                "heldout_mean": 0.75, "heldout_std": 0.25, "heldout_ci95": [0.57, 0.93],
                "heldout_median_offset_mm_mean": 6.5,
            })
        })
        .collect();
    io::write_json(
        &out.join(dreamitate_report::experiment::RESULTS_FILE),
        &serde_json::json!({"task": "block-on-block", "iterations": 3, "samples": 15,
            "eval_starts": 10, "target": 0.95, "methods": summary, "runs": runs}),
    )
    .unwrap();
    std::fs::write(out.join("report.md"), "# report\n").unwrap();
}

/// The page and every file a browser loads with it (its sources, not the files its links
/// lead to), bytes; prints the five heaviest.
fn page_weight(page: &Path) -> u64 {
    let html = std::fs::read_to_string(page).unwrap();
    let dir = page.parent().unwrap();
    let mut files: Vec<String> = links::sources(&html);
    files.sort();
    files.dedup();
    let mut sized: Vec<(u64, &String)> = files
        .iter()
        .map(|l| (dir.join(l).metadata().unwrap().len(), l))
        .collect();
    sized.sort_unstable_by(|a, b| b.cmp(a));
    println!(
        "heaviest files of {}: {:?}",
        page.display(),
        &sized[..sized.len().min(5)]
    );
    html.len() as u64 + sized.iter().map(|(b, _)| b).sum::<u64>()
}

#[test]
fn a_ten_seed_experiment_page_weighs_under_20_mb_and_loads_under_2_s() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("exp");
    experiment_fixture(&out);
    let page = dreamitate_report::experiment::write(&out).unwrap();
    assert_eq!(
        links::broken_links(&page).unwrap(),
        Vec::<(String, String)>::new()
    );
    let html = std::fs::read_to_string(&page).unwrap();
    assert_eq!(
        html.matches("<circle").count(),
        3,
        "one interval per method"
    );
    assert!(html.contains("target 95 %"));
    // The worst runs first.
    let worst = html.find("ours-d0-s0").unwrap();
    let best = html.find("ours-d0-s1").unwrap();
    assert!(worst < best);
    // Each run's rollout (the worst animated) leads to its full sheet.
    assert!(html.contains(
        "<a href=\"runs/ours-d0-s0/rollouts/heldout-0.png\"><img class=\"px\" \
         src=\"report-files/rollout-ours-d0-s0.png\""
    ));
    let animated = html.matches("steps banded: coast or re-acquired").count();
    println!("10-seed experiment page: {animated} of 30 rollouts animated");
    assert!(
        animated >= 3,
        "every failure and a success per method: {animated}"
    );
    let bytes = page_weight(&page);
    println!("10-seed experiment page: {bytes} bytes with every linked file");
    assert!(bytes < 20_000_000, "{bytes} bytes");
    if let Some(ms) = check_in_chromium(&page, "experiment-fixture.png") {
        assert!(ms < 2000, "{ms} ms");
    }
}

/// A learning run folder as `learn` writes it (the run's spec, controller and iterations by
/// the crate's own writer, so `run.json` names the demonstration relative to the run) and
/// `evaluate` then adds to it.
#[test]
fn a_learning_run_page_shows_its_updates_and_its_failures_first() {
    use dreamitate_imitate::run::save_run;
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("runs");
    let plan = TaskPlan::for_task(TaskKind::BlockOnBlock, 0).unwrap();
    let mut st = Stages::new(out.join("artefacts"));
    let demo = artefacts::demo(&mut st, &plan).unwrap();
    let run = out.join("learn");
    let spec = learn_spec(demo.dir());
    let controller = controller();
    let its: Vec<IterationRecord> = (0..4)
        .map(|i| IterationRecord {
            iteration: i,
            mean_cost: 8.0 - i as f64,
            std_cost: 0.5,
            successes: 3 * i,
            rollouts: 10,
            kl_mean: 0.1,
            model_error: None,
            seconds: 1.0,
            records: Vec::new(),
        })
        .collect();
    save_run(&run, &spec, &controller, &its).unwrap();
    // Before `evaluate`: the updates, and a note that the held-out starts are still to run.
    let page = dreamitate_report::run::write(&run).unwrap();
    let html = std::fs::read_to_string(&page).unwrap();
    assert!(html.contains("Not evaluated yet"), "{html}");
    assert!(html.contains("the last one&#39;s training rollouts: 9 of 10 succeeded"));
    let rollouts = vec![
        RolloutRecord {
            start: 4,
            verdict: Some(verdict(true, 3.0)),
            tracked_frames: 0,
            track: None,
        },
        RolloutRecord {
            start: 7,
            verdict: Some(verdict(false, 41.0)),
            tracked_frames: 2,
            track: None,
        },
    ];
    io::write_json(
        &run.join(dreamitate_imitate::run::EVALUATION_FILE),
        &serde_json::json!({"starts": 2, "successes": 1, "success_rate": 0.5,
            "rollouts": rollouts}),
    )
    .unwrap();
    let shown: Vec<usize> = (0..demo.num_frames().min(10)).collect();
    let frames: Vec<_> = shown
        .iter()
        .map(|&i| demo.frame(0, i).unwrap().into_parts().0)
        .collect();
    // Rollout 0 is from before rollouts kept their frames and track: its sheet alone.
    io::write_rgb_png(
        &run.join("rollouts/heldout-0.png"),
        &dreamitate_imitate::sheet::contact_sheet(&frames, dreamitate_imitate::run::SHEET_COLUMNS)
            .unwrap(),
    )
    .unwrap();
    // Rollout 1 as `learn` writes it, its track kept: animated.
    dreamitate_imitate::run::save_rendered_rollout(
        &run,
        1,
        &frames,
        &RolloutRecord {
            track: Some(track_over(&demo, &shown, 3..5)),
            ..rollouts[1].clone()
        },
    )
    .unwrap();
    track_over(&demo, &shown, 0..0)
        .save(&run.join(dreamitate_imitate::run::DEMO_TRACK_FILE))
        .unwrap();
    // The run folder moved with its inputs: the demonstration is still found.
    let moved = tmp.path().join("moved");
    std::fs::rename(&out, &moved).unwrap();
    let run = moved.join("learn");
    let page = dreamitate_report::run::write(&run).unwrap();
    assert_eq!(
        links::broken_links(&page).unwrap(),
        Vec::<(String, String)>::new()
    );
    let html = std::fs::read_to_string(&page).unwrap();
    assert!(html.contains("1 of 2 held-out starts succeeded"));
    let failed = html.find("41.0 mm").unwrap();
    let passed = html.find("3.0 mm").unwrap();
    assert!(failed < passed, "failures first");
    for f in [
        "report-files/demo.png",
        "report-files/demo-tracked.png",
        "rollouts/heldout-0.png",
        "report-files/heldout-1.png",
    ] {
        assert!(html.contains(f), "{f}");
    }
    assert!(
        html.contains("held-out rollout 1 (FAILED, placement error 41.0 mm)")
            && html.contains("3 of 10 steps banded"),
        "rollout 1 animated with its track: 2 coasted steps, 1 re-acquired"
    );
    assert!(!html.contains("does not open here"));
    // `experiment` writes the bare list: read as well.
    io::write_json(
        &run.join(dreamitate_imitate::run::EVALUATION_FILE),
        &rollouts,
    )
    .unwrap();
    let html = std::fs::read_to_string(dreamitate_report::run::write(&run).unwrap()).unwrap();
    assert!(html.contains("1 of 2 held-out starts succeeded"));
    check_in_chromium(&page, "run-fixture.png");
}

/// `detector eval --report`'s page: a tiny detector (the pipeline's first-round stage at a few
/// steps) evaluated on a recorded episode with ground truth.
#[test]
fn a_detector_evaluation_page_shows_ap_curves_and_the_worst_frames_first() {
    use dreamitate_detect::{Detector, eval};
    use dreamitate_sim::record::{RecordConfig, record_demo};
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("det");
    let mut plan = TaskPlan::for_task(TaskKind::BlockOnBlock, 0).unwrap();
    plan.set_detector_steps(4).unwrap();
    plan.detector_max_minutes = None;
    let mut st = Stages::new(out.join("artefacts"));
    let model = artefacts::first_detector(&mut st, &plan).unwrap();
    let episode = out.join("trial");
    let rec = RecordConfig {
        views: 1,
        fps: Some(2.0),
        overwrite: true,
        ..RecordConfig::default()
    };
    record_demo(
        TaskKind::BlockOnBlock,
        &dreamitate_sim::env::EnvConfig::default(),
        1,
        &rec,
        &episode,
        &|_, _| {},
    )
    .unwrap();
    let detector = Detector::load(&model).unwrap();
    let set = eval::from_episodes(&detector, &[episode.as_path()]).unwrap();
    let report = set.evaluate().unwrap();
    let dir = out.join("eval");
    let page =
        dreamitate_report::detector::write(&dir, &model, &[episode.as_path()], &set, &report)
            .unwrap();
    assert_eq!(page, dir.join(PAGE));
    assert_eq!(
        links::broken_links(&page).unwrap(),
        Vec::<(String, String)>::new()
    );
    let html = std::fs::read_to_string(&page).unwrap();
    assert!(html.contains("box AP50") && html.contains("mask AP50"));
    assert!(html.matches("<svg").count() >= 2, "box and mask curves");
    assert!(html.contains("recall (0-1)") && html.contains("precision (0-1)"));
    assert!(html.contains("report-files/frames.png") && html.contains("worst first"));
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(md.contains("| all |"), "{md}");
    println!(
        "detector evaluation page: {} frames, {} bytes loaded",
        set.images.len(),
        page_weight(&page)
    );
    check_in_chromium(&page, "detector-eval-fixture.png");
}

//! The page of a quickstart run folder: the demonstration and the background episode, the
//! object bank, dreamed training images with their labels drawn, the detector along the
//! demonstration, the reward of the correct and the wrong trial, PILQR's cost and success per
//! update and every held-out rollout beside the demonstration, failures first.
//!
//! Everything is read back from the files the stages wrote (typed: the crates' own record
//! types), except the dreamed images, which are dreamed again from the bank and scenes the
//! detector was trained on with the plan's dream settings and seed, and the detections, which
//! the run's detector makes again on the demonstration's frames.

use crate::anim::{self, MAX_FRAMES};
use crate::episode::{self, EpisodeAnimation};
use crate::html::{Cell, Img, Page, num};
use crate::{FILES, ReportError, Result, read, write_page};
use dreamitate_core::{Recording, RgbImage, io};
use dreamitate_detect::overlay::{draw, draw_text};
use dreamitate_detect::{Detection, Detector};
use dreamitate_dream::{Dreamer, ObjectBank, load_backgrounds};
use dreamitate_embed::pipeline::StepReward;
use dreamitate_imitate::agent::RolloutRecord;
use dreamitate_imitate::learn::IterationRecord;
use dreamitate_imitate::run::ITERATIONS_FILE;
use dreamitate_pipeline::artefacts::{CLUTTER_MIN_SCORE, stage as pstage};
use dreamitate_pipeline::figures::LearnFigures;
use dreamitate_pipeline::stages::MARKER;
use dreamitate_pipeline::{StageRecord, TaskPlan};
use dreamitate_plot::{LinePlot, Series};
use std::path::{Path, PathBuf};

/// The quickstart's own stage folders (beside the pipeline's [`pstage`] ones).
pub mod stage {
    pub const TRIALS: &str = "trials";
    pub const EVAL: &str = "detector-eval";
    pub const REWARD: &str = "reward";
    pub const LEARN: &str = "learn";
    pub const BANK_EVAL: &str = "bank-eval";
}

/// The learning run's folder under the learn stage.
pub const RUN_DIR: &str = "run";
/// The test starts' records in the run folder.
pub const EVALUATION_FILE: &str = "quickstart-evaluation.json";
/// The test starts' animations in the run folder: `rollouts/test-<i>.png`.
pub const ROLLOUTS_DIR: &str = "rollouts";
/// The trials the reward stage compares.
pub const TRIALS: [&str; 2] = ["correct", "wrong"];
/// The perception the reward stage uses (its files are named after it).
pub const PERCEPTION: &str = "detector";

/// Dreamed images shown in the grid.
const DREAMED: u64 = 12;
/// Bank crops shown (task objects first, then distractors).
const CROPS: usize = 24;

/// The reward stage's file of one trial's per-step rewards.
pub fn reward_file(trial: &str) -> String {
    format!("reward-{trial}-{PERCEPTION}.json")
}

/// The animation file of test start `index` under a run folder.
pub fn rollout_file(index: usize) -> PathBuf {
    Path::new(ROLLOUTS_DIR).join(format!("test-{index}.png"))
}

/// Writes each test rollout's frames (what the controller saw, one per control step) as the
/// animation [`rollout_file`] under `run_dir`, played at the control rate.
pub fn write_rollouts(run_dir: &Path, rollouts: &[Vec<RgbImage>], control_hz: f64) -> Result<()> {
    let delay = episode::delay_ms(1.0 / control_hz.max(1e-3), 1);
    for (i, frames) in rollouts.iter().enumerate() {
        let picks = anim::pick(frames.len(), MAX_FRAMES);
        let shown: Vec<RgbImage> = picks.iter().map(|&k| frames[k].clone()).collect();
        let step = frames.len().max(1) as f64 / shown.len().max(1) as f64;
        dreamitate_core::io::write_apng(
            &run_dir.join(rollout_file(i)),
            &shown,
            (f64::from(delay) * step).round().min(2000.0) as u16,
        )?;
    }
    Ok(())
}

/// The stage record of `name`, if that stage finished.
fn record(out: &Path, name: &str) -> Result<Option<StageRecord>> {
    let p = out.join(name).join(MARKER);
    if p.exists() {
        Ok(Some(read(&p)?))
    } else {
        Ok(None)
    }
}

fn need(path: PathBuf, what: &str) -> Result<PathBuf> {
    if path.exists() {
        Ok(path)
    } else {
        Err(ReportError::input(
            &path,
            format!("missing ({what}): is this a finished quickstart run folder?"),
        ))
    }
}

/// Writes `out/report.html` (and `out/report-files/`) for the quickstart run in `out`, made
/// with `plan`. Returns the page's path.
pub fn write(out: &Path, plan: &TaskPlan) -> Result<PathBuf> {
    let demo = Recording::open(need(
        out.join(pstage::DEMO).join("episode"),
        "demonstration",
    )?)?;
    let background = Recording::open(need(
        out.join(pstage::BACKGROUND).join("episode"),
        "background episode",
    )?)?;
    let detector_dir = if out.join(pstage::REDREAM).join(MARKER).exists() {
        out.join(pstage::REDREAM).join("model")
    } else {
        out.join(pstage::DETECTOR).join("model")
    };
    let detector = Detector::load(need(detector_dir, "detector")?)?;
    let run_dir = out.join(stage::LEARN).join(RUN_DIR);
    let prefix = format!("{FILES}/");
    write_page(out, |files| {
        let mut page = Page::new(format!(
            "dreamitate quickstart: {} (seed {})",
            plan.task(),
            plan.seed
        ));
        summary(&mut page, out)?;

        page.section("1. The demonstration and the background episode");
        let demo_anim = episode::write_animation(&demo, files, &prefix, "demo.png")?;
        let bg_anim = episode::write_animation(&background, files, &prefix, "background.png")?;
        page.figures(&[demo_anim.img("demonstration", 320)]);
        page.figures(&[bg_anim.img(
            "background episode (empty scene, then each object placed)",
            320,
        )]);

        page.section("2. The object bank (background subtraction, a click per object)");
        bank_section(&mut page, out, files, &prefix)?;

        page.section("3. Dreamed training images (amodal boxes, visible masks)");
        dreamed_section(&mut page, out, plan, &background, files, &prefix)?;

        page.section("4. The detector along the demonstration (view 0)");
        detections_section(&mut page, &demo, &detector, files, &prefix)?;
        let tracked = "tracked.png";
        crate::track::demonstration_section(&mut page, &demo, &run_dir, files, &prefix, tracked)?;
        if out.join(stage::EVAL).join("ap.txt").exists() {
            let ap =
                std::fs::read_to_string(out.join(stage::EVAL).join("ap.txt")).map_err(|e| {
                    ReportError::input(&out.join(stage::EVAL).join("ap.txt"), e.to_string())
                })?;
            page.note(
                "Average precision on the two trials' frames (held out, never dreamed from):",
            );
            page.pre(&ap);
        }

        page.section("5. Reward per step against the demonstration (Eq. 1)");
        reward_section(&mut page, out)?;

        page.section("6. Learning with PILQR");
        learning_section(&mut page, &run_dir)?;

        page.section("7. Held-out rollouts beside the demonstration (failures first)");
        rollouts_section(&mut page, out, &run_dir, &demo, &demo_anim, files, &prefix)?;

        page.section("Time per stage");
        times_section(&mut page, out)?;
        page.linked(&[
            ("The text report: ", None),
            ("report.md", Some("report.md")),
        ]);
        Ok(page.finish())
    })
}

fn summary(page: &mut Page, out: &Path) -> Result<()> {
    if let Some(r) = record(out, stage::LEARN)? {
        let f: LearnFigures = r
            .figures_as()
            .map_err(|e| ReportError::input(&out.join(stage::LEARN).join(MARKER), e.to_string()))?;
        page.text(&format!(
            "The learned controller succeeded from {} of {} test starts, after {} PILQR \
             updates of {} rollouts each.",
            f.successes, f.starts, f.iterations, f.samples
        ));
    }
    Ok(())
}

/// A crop composited over a grey checkerboard beside its mask, enlarged, with its label.
fn crop_tile(c: &dreamitate_dream::Crop, zoom: u32) -> RgbImage {
    let (w, h) = c.rgba.dimensions();
    let mut tile =
        RgbImage::from_pixel(2 * w * zoom + 4, h * zoom + 9, image::Rgb([255, 255, 255]));
    for y in 0..h * zoom {
        for x in 0..w * zoom {
            let p = c.rgba.get_pixel(x / zoom, y / zoom).0;
            let check = if ((x / 4) + (y / 4)) % 2 == 0 {
                200
            } else {
                150
            };
            let a = u16::from(p[3]);
            let mix = |v: u8| ((u16::from(v) * a + check * (255 - a)) / 255) as u8;
            tile.put_pixel(x, y + 9, image::Rgb([mix(p[0]), mix(p[1]), mix(p[2])]));
            let m = if p[3] > 127 { 255 } else { 0 };
            tile.put_pixel(w * zoom + 4 + x, y + 9, image::Rgb([m, m, m]));
        }
    }
    let name = if c.distractor {
        format!("({})", c.label)
    } else {
        c.label.clone()
    };
    draw_text(&mut tile, 0, 1, &name, [0, 0, 0]);
    tile
}

fn bank_section(page: &mut Page, out: &Path, files: &Path, prefix: &str) -> Result<()> {
    let dir = out.join(pstage::CLUTTER).join("bank");
    let dir = if dir.exists() {
        dir
    } else {
        out.join(pstage::BANK).join("bank")
    };
    let bank = ObjectBank::load(&dir)?;
    let mut crops: Vec<&dreamitate_dream::Crop> =
        bank.crops().iter().filter(|c| !c.distractor).collect();
    let objects = crops.len();
    crops.extend(bank.distractors());
    crops.truncate(CROPS);
    // Each crop enlarged to about 64 pixels (at most 4×): the arm's crops among the
    // distractors are many times a cube's size, and one zoom for all would shrink the cubes.
    let tiles: Vec<RgbImage> = crops
        .iter()
        .map(|c| {
            crop_tile(
                c,
                (64 / c.rgba.width().max(c.rgba.height()).max(1)).clamp(1, 4),
            )
        })
        .collect();
    if tiles.is_empty() {
        page.text("The bank holds no crops.");
        return Ok(());
    }
    io::write_rgb_png(&files.join("bank.png"), &anim::grid(&tiles, 6, 6))?;
    let naming = out
        .join(pstage::BANK)
        .join("bank")
        .join(dreamitate_pipeline::bank::NAMING_OVERLAY);
    let mut imgs = vec![Img {
        src: format!("{prefix}bank.png"),
        alt: "object bank crops".into(),
        width: None,
        caption: format!(
            "{} of the bank's {} crops ({objects} of task objects; distractors cut from the \
             demonstration in brackets), each over a checkerboard beside its mask, enlarged \
             up to 4× to about 64 pixels",
            tiles.len(),
            bank.crops().len()
        ),
        link: None,
    }];
    if naming.is_file() {
        imgs.push(Img {
            src: format!(
                "{}/bank/{}",
                pstage::BANK,
                dreamitate_pipeline::bank::NAMING_OVERLAY
            ),
            alt: "naming overlay".into(),
            width: Some(320),
            caption: "which object got which name (the clicks)".into(),
            link: None,
        });
    }
    page.figures(&imgs);
    Ok(())
}

/// A dreamed object as the detector's training target: its amodal box and visible mask.
fn as_detection(o: &dreamitate_dream::dreamer::DreamedObject) -> Detection {
    Detection {
        label: o.label.clone(),
        score: 1.0,
        bbox: o.amodal_bbox,
        mask: o.visible_mask.clone(),
    }
}

fn dreamed_section(
    page: &mut Page,
    out: &Path,
    plan: &TaskPlan,
    background: &Recording,
    files: &Path,
    prefix: &str,
) -> Result<()> {
    let bank_dir = out.join(pstage::CLUTTER).join("bank");
    let scenes = out.join(pstage::CLUTTER).join("scenes");
    let mut sources = vec![background.dir().to_owned()];
    let has_scenes = std::fs::read_dir(&scenes).is_ok_and(|mut d| d.next().is_some());
    if has_scenes {
        sources.push(scenes);
    }
    let bank_dir = if bank_dir.exists() {
        bank_dir
    } else {
        out.join(pstage::BANK).join("bank")
    };
    let bank = ObjectBank::load(&bank_dir)?;
    let backgrounds = load_backgrounds(&sources, &[0], 0, true)?;
    let dreamer = Dreamer::new(
        bank,
        backgrounds,
        plan.recipe.dream.clone(),
        plan.detector_seed,
    )?;
    let labels = dreamer.labels().to_vec();
    let tiles: Vec<RgbImage> = (0..DREAMED)
        .map(|i| {
            let s = dreamer.sample(i);
            let dets: Vec<Detection> = s.objects.iter().map(as_detection).collect();
            draw(s.frame.rgb(), &dets, &labels)
        })
        .collect();
    io::write_rgb_png(&files.join("dreamed.png"), &anim::grid(&tiles, 4, 4))?;
    let w = tiles.first().map_or(160, |t| t.width());
    page.figures(&[Img {
        src: format!("{prefix}dreamed.png"),
        alt: "dreamed images".into(),
        width: Some((w + 4) * 4 * 3 / 2),
        caption: format!(
            "{DREAMED} images dreamed from the bank over the empty scene{} with the detector's \
             dream settings and seed ({}): amodal box outlined, visible mask tinted",
            if has_scenes {
                " and the painted-out demonstration frames"
            } else {
                ""
            },
            plan.detector_seed
        ),
        link: None,
    }]);
    Ok(())
}

fn detections_section(
    page: &mut Page,
    demo: &Recording,
    detector: &Detector,
    files: &Path,
    prefix: &str,
) -> Result<()> {
    let labels = detector.labels().to_vec();
    let picks = anim::pick(demo.num_frames(), MAX_FRAMES);
    let mut frames = Vec::with_capacity(picks.len());
    let mut best: Vec<Vec<f64>> = vec![Vec::with_capacity(picks.len()); labels.len()];
    let mut missed_frames = 0;
    for &i in &picks {
        let frame = demo.frame(0, i)?;
        let dets = detector.detect(&frame);
        let mut img = draw(frame.rgb(), &dets, &labels);
        let mut missed = Vec::new();
        for (k, l) in labels.iter().enumerate() {
            let s = dets
                .iter()
                .filter(|d| d.label == *l)
                .map(|d| f64::from(d.score))
                .fold(0.0, f64::max);
            best[k].push(s);
            if s < f64::from(CLUTTER_MIN_SCORE) {
                missed.push(l.as_str());
            }
        }
        if !missed.is_empty() {
            missed_frames += 1;
            anim::mark_top(&mut img, 8, [200, 0, 0]);
            draw_text(
                &mut img,
                2,
                1,
                &format!("missed: {}", missed.join(", ")),
                [255, 255, 255],
            );
        }
        frames.push(img);
    }
    let delay = episode::delay_ms(episode::span_s(demo), picks.len());
    dreamitate_core::io::write_apng(&files.join("detections.png"), &frames, delay)?;
    let w = frames.first().map_or(160, |f| f.width());
    page.figures(&[Img {
        src: format!("{prefix}detections.png"),
        alt: "detections along the demonstration".into(),
        width: Some(w * 3),
        caption: format!(
            "the run's detector on {} of {} frames: masks tinted, boxes outlined (dashed below \
             a score of 0.5); {missed_frames} frames where a task object has no detection \
             scoring {CLUTTER_MIN_SCORE} are marked red",
            picks.len(),
            demo.num_frames()
        ),
        link: None,
    }]);
    let mut plot = LinePlot::new(
        "best detection score of each object along the demonstration",
        "demonstration frame",
        "score (0-1)",
    )
    .y_range(0.0, 1.0);
    let xs: Vec<f64> = picks.iter().map(|&i| i as f64).collect();
    for (k, l) in labels.iter().enumerate() {
        plot = plot.series(Series::xy(l.clone(), xs.clone(), best[k].clone()));
    }
    page.plot(&plot)
}

fn reward_section(page: &mut Page, out: &Path) -> Result<()> {
    let dir = out.join(stage::REWARD);
    let mut plot = LinePlot::new(
        "reward per control step against the demonstration (detector perception)",
        "control step",
        "reward (Eq. 1; 0 = the demonstration's state)",
    );
    let mut rows = Vec::new();
    for trial in TRIALS {
        let path = dir.join(reward_file(trial));
        if !path.exists() {
            page.note(&format!(
                "No {} (the reward stage did not finish).",
                path.display()
            ));
            return Ok(());
        }
        let steps: Vec<StepReward> = read(&path)?;
        let x: Vec<f64> = steps.iter().map(|s| s.step as f64).collect();
        let y: Vec<f64> = steps.iter().map(|s| s.reward).collect();
        let mean = y.iter().sum::<f64>() / y.len().max(1) as f64;
        let carried = steps.iter().filter(|s| !s.trial_missing.is_empty()).count();
        rows.push(vec![
            Cell::Text(format!("{trial} trial")),
            Cell::Text(format!("{mean:.4}")),
            Cell::Text(num(y.last().copied(), 4, "")),
            Cell::Text(format!("{carried} of {}", steps.len())),
        ]);
        plot = plot.series(Series::xy(format!("{trial} trial"), x, y));
    }
    page.plot(&plot)?;
    page.table(
        &[
            "trial",
            "mean reward",
            "last step",
            "steps with an object carried over",
        ],
        &rows,
    );
    Ok(())
}

fn learning_section(page: &mut Page, run_dir: &Path) -> Result<()> {
    let path = run_dir.join(ITERATIONS_FILE);
    if !path.exists() {
        page.note("The learning stage did not finish.");
        return Ok(());
    }
    let its: Vec<IterationRecord> = read(&path)?;
    for plot in crate::run::learning_plots(&its) {
        page.plot(&plot)?;
    }
    Ok(())
}

/// Placement error of a rollout, millimetres.
fn offset_mm(r: &RolloutRecord) -> Option<f64> {
    r.verdict.as_ref()?.placement_offset_m.map(|m| 1000.0 * m)
}

#[allow(clippy::too_many_arguments)]
fn rollouts_section(
    page: &mut Page,
    out: &Path,
    run_dir: &Path,
    demo: &Recording,
    demo_anim: &EpisodeAnimation,
    files: &Path,
    prefix: &str,
) -> Result<()> {
    let path = run_dir.join(EVALUATION_FILE);
    if !path.exists() {
        page.note("The learning stage did not evaluate on test starts.");
        return Ok(());
    }
    let rollouts: Vec<RolloutRecord> = read(&path)?;
    // The demonstration's first view alone, at its own pace, to watch beside each rollout.
    let picks = anim::pick(demo.num_frames(), MAX_FRAMES);
    let frames = picks
        .iter()
        .map(|&i| demo.frame(0, i).map(|f| f.into_parts().0))
        .collect::<dreamitate_core::Result<Vec<_>>>()?;
    dreamitate_core::io::write_apng(
        &files.join("demo-view0.png"),
        &frames,
        episode::delay_ms(demo_anim.seconds, picks.len()),
    )?;
    let mut order: Vec<usize> = (0..rollouts.len()).collect();
    let ok = |r: &RolloutRecord| r.verdict.as_ref().is_some_and(|v| v.success);
    order.sort_by_key(|&i| (ok(&rollouts[i]), i));
    let mut rows = Vec::new();
    for &i in &order {
        let r = &rollouts[i];
        let verdict = r
            .verdict
            .as_ref()
            .map_or("no verdict".to_string(), |v| v.detail.clone());
        let outcome = if ok(r) { "success" } else { "FAILED" };
        let anim_rel = Path::new(stage::LEARN).join(RUN_DIR).join(rollout_file(i));
        let src = anim_rel.to_string_lossy().replace('\\', "/");
        let w = frames.first().map_or(160, |f| f.width()) * 2;
        page.subsection(&format!(
            "test start {i}: {outcome}, placement error {}",
            num(offset_mm(r), 1, " mm")
        ));
        let mut imgs = Vec::new();
        if out.join(&anim_rel).is_file() {
            // With the tracked centroids drawn where the rollout kept its track (a click
            // shows the plain animation).
            let tracked = format!("test-{i}-tracked.png");
            let drawn = match &r.track {
                Some(log) => {
                    crate::track::over_animation(&out.join(&anim_rel), log, files, &tracked)?
                }
                None => None,
            };
            imgs.push(Img {
                src: drawn
                    .as_ref()
                    .map_or(src.clone(), |n| format!("{prefix}{n}")),
                alt: format!("test start {i}"),
                width: Some(w),
                caption: match drawn {
                    Some(_) => format!(
                        "learned controller from test start {i} ({verdict}); {}",
                        crate::track::LEGEND
                    ),
                    None => format!("learned controller from test start {i} ({verdict})"),
                },
                link: drawn.map(|_| src),
            });
        } else {
            page.note("(no animation: this run was made before rollouts were rendered)");
        }
        imgs.push(Img {
            src: format!("{prefix}demo-view0.png"),
            alt: "the demonstration, view 0".into(),
            width: Some(w),
            caption: "the demonstration (view 0)".into(),
            link: None,
        });
        page.figures(&imgs);
        rows.push(vec![
            Cell::Text(format!("{i}")),
            if ok(r) {
                Cell::Ok(outcome.into())
            } else {
                Cell::Fail(outcome.into())
            },
            Cell::Text(num(offset_mm(r), 1, " mm")),
            Cell::Text(r.tracked_frames.to_string()),
            Cell::Text(verdict),
        ]);
    }
    page.table(
        &[
            "test start",
            "outcome",
            "placement error",
            "object-frames tracked, not measured",
            "success test",
        ],
        &rows,
    );
    Ok(())
}

fn times_section(page: &mut Page, out: &Path) -> Result<()> {
    let names = [
        pstage::DEMO,
        pstage::BACKGROUND,
        pstage::BANK,
        stage::BANK_EVAL,
        pstage::FIRST_DETECTOR,
        pstage::CLUTTER,
        pstage::DETECTOR,
        pstage::REDREAM,
        pstage::EMBEDDING,
        stage::TRIALS,
        stage::EVAL,
        stage::REWARD,
        stage::LEARN,
    ];
    let mut rows = Vec::new();
    let mut sum = 0.0;
    for n in names {
        if let Some(r) = record(out, n)? {
            sum += r.seconds;
            rows.push(vec![
                Cell::Text(n.into()),
                Cell::Text(format!("{:.1}", r.seconds)),
            ]);
        }
    }
    rows.push(vec![
        Cell::Text("all stages".into()),
        Cell::Text(format!("{sum:.1}")),
    ]);
    page.table(&["stage", "seconds"], &rows);
    Ok(())
}

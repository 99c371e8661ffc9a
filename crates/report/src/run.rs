//! The page of a learning run folder (`dreamitate learn`, then `evaluate`): the cost and
//! success of the training rollouts per PILQR update, the held-out rollouts (failures first,
//! with their placement error) and their rendered contact sheets, and the demonstration the
//! run learned from.
//!
//! Read from the run's own files: `run.json` (only the fields shown: the command's spec type
//! resolves its paths privately, so the demonstration's path is resolved here the same way,
//! relative to the run folder), `iterations.json`, `evaluation.json` (as `evaluate` writes it,
//! with its totals, or as `experiment` writes it, the bare list), `rollouts/heldout-*.png`
//! with their records `rollouts/heldout-*.json` (animated with the tracked centroids drawn,
//! see [`crate::track`]) and `demonstration-track.json`.

use crate::anim::MAX_FRAMES;
use crate::episode;
use crate::html::{Cell, Img, Page, num};
use crate::{FILES, Result, read, track, write_page};
use dreamitate_core::Recording;
use dreamitate_imitate::agent::RolloutRecord;
use dreamitate_imitate::learn::IterationRecord;
use dreamitate_imitate::run::{EVALUATION_FILE, ITERATIONS_FILE, ROLLOUTS_DIR, SPEC_FILE};
use dreamitate_plot::{LinePlot, Series};
use dreamitate_sim::tasks::TaskKind;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// The fields of `run.json` the page shows.
#[derive(Debug, Deserialize)]
struct SpecView {
    task: TaskKind,
    demo: PathBuf,
    perception: dreamitate_imitate::run::PerceptionKind,
}

/// `evaluation.json` in either of its two forms.
#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum EvaluationView {
    Totals { rollouts: Vec<RolloutRecord> },
    List(Vec<RolloutRecord>),
}

impl EvaluationView {
    fn rollouts(self) -> Vec<RolloutRecord> {
        match self {
            EvaluationView::Totals { rollouts } | EvaluationView::List(rollouts) => rollouts,
        }
    }
}

/// Placement error of a rollout, millimetres.
fn offset_mm(r: &RolloutRecord) -> Option<f64> {
    r.verdict.as_ref()?.placement_offset_m.map(|m| 1000.0 * m)
}

fn success(r: &RolloutRecord) -> bool {
    r.verdict.as_ref().is_some_and(|v| v.success)
}

/// Writes `dir/report.html` (and `dir/report-files/`) for the learning run in `dir`. Returns
/// the page's path.
pub fn write(dir: &Path) -> Result<PathBuf> {
    let spec: SpecView = read(&dir.join(SPEC_FILE))?;
    let demo_dir = if spec.demo.is_relative() {
        dir.join(&spec.demo)
    } else {
        spec.demo.clone()
    };
    let iterations: Vec<IterationRecord> = read(&dir.join(ITERATIONS_FILE))?;
    let evaluation = if dir.join(EVALUATION_FILE).is_file() {
        Some(read::<EvaluationView>(&dir.join(EVALUATION_FILE))?.rollouts())
    } else {
        None
    };
    let mut sheets: Vec<(usize, String)> = std::fs::read_dir(dir.join(ROLLOUTS_DIR))
        .into_iter()
        .flatten()
        .filter_map(|e| {
            let name = e.ok()?.file_name().to_string_lossy().into_owned();
            let i = name
                .strip_prefix("heldout-")?
                .strip_suffix(".png")?
                .parse()
                .ok()?;
            Some((i, format!("{ROLLOUTS_DIR}/{name}")))
        })
        .collect();
    sheets.sort();
    write_page(dir, |files| {
        let mut page = Page::new(format!(
            "dreamitate learning run: {} ({} perception)",
            spec.task,
            spec.perception.name()
        ));
        let last = iterations.last();
        page.text(&format!(
            "{} PILQR updates; the last one's training rollouts: {} of {} succeeded.",
            iterations.len(),
            last.map_or(0, |r| r.successes),
            last.map_or(0, |r| r.rollouts)
        ));

        page.section("Training rollouts per PILQR update");
        for plot in learning_plots(&iterations) {
            page.plot(&plot)?;
        }

        page.section("Held-out rollouts (failures first)");
        match &evaluation {
            None => page.note("Not evaluated yet: `dreamitate evaluate --run` writes them."),
            Some(rollouts) => {
                let passed = rollouts.iter().filter(|r| success(r)).count();
                page.text(&format!(
                    "{passed} of {} held-out starts succeeded.",
                    rollouts.len()
                ));
                // Numbered in the file's order (a start's own number is a 64-bit seed).
                let mut order: Vec<(usize, &RolloutRecord)> = rollouts.iter().enumerate().collect();
                order.sort_by_key(|&(i, r)| (success(r), i));
                let rows: Vec<Vec<Cell>> = order
                    .iter()
                    .map(|&(i, r)| {
                        let offset = offset_mm(r);
                        vec![
                            Cell::Text(i.to_string()),
                            if success(r) {
                                Cell::Ok("success".into())
                            } else {
                                Cell::Fail("FAILED".into())
                            },
                            Cell::Text(num(offset, 1, " mm")),
                            Cell::Text(r.tracked_frames.to_string()),
                            Cell::Text(
                                r.verdict
                                    .as_ref()
                                    .map_or("no verdict".into(), |v| v.detail.clone()),
                            ),
                        ]
                    })
                    .collect();
                page.table(
                    &[
                        "held-out start",
                        "outcome",
                        "placement error",
                        "object-frames tracked, not measured",
                        "success test",
                    ],
                    &rows,
                );
            }
        }
        let demo = Recording::open(&demo_dir);
        if !sheets.is_empty() {
            page.subsection(
                "Rendered held-out rollouts (what the controller saw, with the tracked \
                 centroids; click for the contact sheet)",
            );
            let hz = demo.as_ref().map_or(10.0, |r| r.meta().control_rate_hz);
            let delay = episode::delay_ms(1.0 / hz.max(1e-3), 1);
            let mut imgs = Vec::new();
            for (i, src) in &sheets {
                let name = format!("heldout-{i}.png");
                imgs.push(
                    match track::rollout_animation(dir, *i, files, &name, delay, MAX_FRAMES)? {
                        Some((t, r)) => Img {
                            src: format!("{FILES}/{name}"),
                            alt: format!("held-out rollout {i}"),
                            width: Some(t.width * 2),
                            caption: format!(
                                "held-out rollout {i} ({}, placement error {}): {}; {} of {} \
                             steps banded",
                                if success(&r) { "success" } else { "FAILED" },
                                num(offset_mm(&r), 1, " mm"),
                                track::LEGEND,
                                t.banded,
                                t.steps
                            ),
                            link: Some(src.clone()),
                        },
                        None => Img {
                            src: src.clone(),
                            alt: format!("held-out rollout {i}"),
                            width: Some(520),
                            caption: format!(
                                "held-out rollout {i}: what the controller saw, one tile per step"
                            ),
                            link: None,
                        },
                    },
                );
            }
            page.figures(&imgs);
        }

        page.section("The demonstration");
        match demo {
            Ok(rec) => {
                let a = episode::write_animation(&rec, files, &format!("{FILES}/"), "demo.png")?;
                page.figures(&[a.img("demonstration", 320)]);
                track::demonstration_section(
                    &mut page,
                    &rec,
                    dir,
                    files,
                    &format!("{FILES}/"),
                    "demo-tracked.png",
                )?;
            }
            Err(e) => page.note(&format!(
                "The demonstration {} does not open here: {e}",
                demo_dir.display()
            )),
        }
        Ok(page.finish())
    })
}

/// The cost (mean ± sd) and the success of the training rollouts per PILQR update, for every
/// page that shows a learning run.
pub(crate) fn learning_plots(iterations: &[IterationRecord]) -> [LinePlot; 2] {
    let x: Vec<f64> = iterations.iter().map(|r| r.iteration as f64).collect();
    let cost = LinePlot::new(
        "PILQR: cost of the training rollouts per update (mean ± sd)",
        "PILQR iteration",
        "summed per-step cost",
    )
    .series(
        Series::xy(
            "mean cost",
            x.clone(),
            iterations.iter().map(|r| r.mean_cost).collect(),
        )
        .with_spread(iterations.iter().map(|r| r.std_cost).collect()),
    );
    let success = LinePlot::new(
        "PILQR: success of the training rollouts per update",
        "PILQR iteration",
        "success rate (0-1)",
    )
    .series(Series::xy(
        "training rollouts",
        x,
        iterations
            .iter()
            .map(IterationRecord::success_rate)
            .collect(),
    ))
    .y_range(0.0, 1.0);
    [cost, success]
}

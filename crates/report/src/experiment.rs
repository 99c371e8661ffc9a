//! The page of an `experiment` output folder: held-out success per method with its 95 %
//! interval, the training rollouts' success and cost per PILQR update, every run (worst
//! first) with its rendered held-out rollout, and the demonstration the methods learned from.
//!
//! Read from `results.json` and each run's `experiment.json`. The types here are the page's
//! reading of those files, the fields it shows (the command's own types live in the binary,
//! which a library cannot depend on); a float the command wrote as `null` (NaN: no finite
//! value) reads as none.

use crate::episode;
use crate::html::{Cell, Img, Page, num};
use crate::{FILES, ReportError, Result, read, track, write_page};
use dreamitate_core::Recording;
use dreamitate_imitate::agent::RolloutRecord;
use dreamitate_imitate::run::{EVALUATION_FILE, ROLLOUTS_DIR};
use dreamitate_plot::{Interval, IntervalPlot, LinePlot, Series};
use dreamitate_sim::tasks::TaskKind;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// The command's summary file.
pub const RESULTS_FILE: &str = "results.json";
/// Each run's record in its folder under `runs/`.
pub const RUN_FILE: &str = "experiment.json";
/// The folder of the runs.
pub const RUNS_DIR: &str = "runs";

/// One method's summary over its runs.
#[derive(Debug, Deserialize)]
pub struct MethodView {
    pub method: String,
    pub runs: usize,
    pub failed_runs: usize,
    pub success_mean: Vec<Option<f64>>,
    pub success_std: Vec<Option<f64>>,
    pub relative_cost_mean: Vec<Option<f64>>,
    pub relative_cost_std: Vec<Option<f64>>,
    pub heldout_mean: Option<f64>,
    pub heldout_std: Option<f64>,
    pub heldout_ci95: [Option<f64>; 2],
    pub heldout_median_offset_mm_mean: Option<f64>,
}

/// One learning run.
#[derive(Debug, Deserialize)]
pub struct RunView {
    pub method: String,
    pub seed: u64,
    #[serde(default)]
    pub detector_seed: Option<u64>,
    pub heldout_success: Option<f64>,
    pub heldout_median_offset_mm: Option<f64>,
    pub seconds: Option<f64>,
    pub error: Option<String>,
}

/// The summary file.
#[derive(Debug, Deserialize)]
pub struct ResultsView {
    pub task: TaskKind,
    pub iterations: usize,
    pub samples: usize,
    pub eval_starts: usize,
    pub target: f64,
    pub methods: Vec<MethodView>,
    pub runs: Vec<RunView>,
}

/// Width of a run's rollout thumbnail, pixels (shown at half that: sharp on a dense screen).
/// Every run's full sheet in the page would weigh 1.5 MB each, 45 MB for 3 methods × 10 seeds.
const THUMB_WIDTH: u32 = 640;

/// A copy of the image at `src` scaled down to [`THUMB_WIDTH`] wide (never up), at `dst`.
fn write_thumbnail(src: &Path, dst: &Path) -> Result<()> {
    let img = image::open(src)
        .map_err(|e| ReportError::input(src, e.to_string()))?
        .to_rgb8();
    let (w, h) = img.dimensions();
    let small = if w > THUMB_WIDTH {
        let th = (u64::from(h) * u64::from(THUMB_WIDTH) / u64::from(w)).max(1) as u32;
        image::imageops::thumbnail(&img, THUMB_WIDTH, th)
    } else {
        img
    };
    dreamitate_core::io::write_rgb_png(dst, &small)?;
    Ok(())
}

/// Bytes of rollout animations a page carries at most. Measured on the 10-seed test page
/// (3 methods × 10 runs, 40-step rollouts at 160 × 120): the demonstration's animation weighs
/// 4.2 MB and a contact-sheet thumbnail 0.4 MB, so 30 thumbnails made a 16 MB page; a
/// rollout animated at 40 frames weighed 0.95 MB, and animating the 10 the first budget
/// (12 MB) allowed made 21.9 MB. At [`ROLLOUT_FRAMES`] frames an animation weighs about half
/// that, and this budget keeps the page under 20 MB with room for larger frames.
pub const ANIMATION_BUDGET: u64 = 6_000_000;
/// Frames of a rollout's animation on this page at most (spread over its steps).
pub const ROLLOUT_FRAMES: usize = 20;

/// Which runs' rollouts get animated: while under [`ANIMATION_BUDGET`], every failed rollout
/// and the first successful one of each method (in the page's worst-first order), then more
/// successes while the budget lasts; the others are shown as contact-sheet thumbnails.
#[derive(Debug, Default)]
struct Animated {
    bytes: u64,
    shown: usize,
    failures: usize,
    skipped: usize,
    /// Methods that have an animated success.
    succeeded: Vec<String>,
}

impl Animated {
    /// Whether the run in `dir` gets an animation: it must fit the budget, and a success of a
    /// method that already has one waits until every failure is in (the runs come worst first,
    /// and a run whose own held-out rollout failed reads so from its record).
    fn wanted(&mut self, dir: &Path, method: &str) -> bool {
        let record = dir
            .join(ROLLOUTS_DIR)
            .join(dreamitate_imitate::run::rendered_record_file(0));
        let failed = read::<RolloutRecord>(&record)
            .ok()
            .is_some_and(|r| !r.verdict.is_some_and(|v| v.success));
        let want = self.bytes < ANIMATION_BUDGET
            && (failed
                || !self.succeeded.iter().any(|m| m == method)
                || self.bytes < ANIMATION_BUDGET / 2);
        if !want {
            self.skipped += 1;
        }
        want
    }

    fn count(&mut self, path: &Path, method: &str, ok: bool) -> Result<()> {
        self.bytes += path
            .metadata()
            .map_err(|e| ReportError::input(path, e.to_string()))?
            .len();
        self.shown += 1;
        if ok {
            self.succeeded.push(method.to_string());
        } else {
            self.failures += 1;
        }
        Ok(())
    }
}

fn finite(v: &[Option<f64>]) -> Vec<f64> {
    v.iter().map(|x| x.unwrap_or(f64::NAN)).collect()
}

/// Every run folder under `out/runs` with its record, in name order.
fn run_folders(out: &Path) -> Result<Vec<(PathBuf, RunView)>> {
    let dir = out.join(RUNS_DIR);
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Ok(Vec::new());
    };
    let mut found = Vec::new();
    for e in entries {
        let e = e.map_err(|e| ReportError::input(&dir, e.to_string()))?;
        let file = e.path().join(RUN_FILE);
        if file.is_file() {
            found.push((e.path(), read::<RunView>(&file)?));
        }
    }
    found.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(found)
}

/// Writes `out/report.html` (and `out/report-files/`) for the experiment in `out`. Returns
/// the page's path.
pub fn write(out: &Path) -> Result<PathBuf> {
    let results: ResultsView = read(&out.join(RESULTS_FILE))?;
    let runs = run_folders(out)?;
    let demo_dir = out.join("artefacts").join("demo").join("episode");
    write_page(out, |files| {
        let r = &results;
        let mut page = Page::new(format!("dreamitate experiment: {}", r.task));
        page.text(&format!(
            "{} methods, {} runs; {} PILQR updates of {} rollouts each; every final controller \
             evaluated on {} held-out starts. Target: {:.0} % success.",
            r.methods.len(),
            r.runs.len(),
            r.iterations,
            r.samples,
            r.eval_starts,
            100.0 * r.target
        ));

        page.section("Held-out success per method");
        let items: Vec<Interval> = r
            .methods
            .iter()
            .map(|m| Interval {
                name: m.method.clone(),
                value: m.heldout_mean.unwrap_or(f64::NAN),
                lo: m.heldout_ci95[0].map_or(f64::NAN, |v| v.max(0.0)),
                hi: m.heldout_ci95[1].map_or(f64::NAN, |v| v.min(1.0)),
                note: format!("{} runs", m.runs - m.failed_runs),
            })
            .collect();
        page.interval_plot(&IntervalPlot {
            title: format!(
                "{}: held-out success of the final controller (mean, 95 % interval over runs)",
                r.task
            ),
            y_label: "success rate (0-1)".into(),
            items,
            y_range: Some((0.0, 1.0)),
            reference: Some((r.target, format!("target {:.0} %", 100.0 * r.target))),
        })?;
        let rows: Vec<Vec<Cell>> = r
            .methods
            .iter()
            .map(|m| {
                let mean = m.heldout_mean.unwrap_or(f64::NAN);
                let cell = format!(
                    "{} ± {}",
                    num(m.heldout_mean.map(|v| 100.0 * v), 0, " %"),
                    num(m.heldout_std.map(|v| 100.0 * v), 0, " %")
                );
                vec![
                    Cell::Text(m.method.clone()),
                    if mean >= r.target {
                        Cell::Ok(cell)
                    } else {
                        Cell::Fail(cell)
                    },
                    Cell::Text(format!(
                        "{}–{}",
                        num(m.heldout_ci95[0].map(|v| 100.0 * v.max(0.0)), 0, ""),
                        num(m.heldout_ci95[1].map(|v| 100.0 * v.min(1.0)), 0, " %")
                    )),
                    Cell::Text(num(m.heldout_median_offset_mm_mean, 1, " mm")),
                    Cell::Text(format!("{} ({} failed)", m.runs, m.failed_runs)),
                ]
            })
            .collect();
        page.table(
            &[
                "method",
                "held-out success (mean ± sd)",
                "95 % interval",
                "median placement error",
                "runs",
            ],
            &rows,
        );

        page.section("Training rollouts per PILQR update");
        let xs: Vec<f64> = (0..r.iterations).map(|i| i as f64).collect();
        let mut success = LinePlot::new(
            "success of the training rollouts (mean ± sd over runs)",
            "PILQR iteration",
            "success rate (0-1)",
        )
        .y_range(0.0, 1.0);
        let mut cost = LinePlot::new(
            "cost relative to iteration 0 (mean ± sd over runs)",
            "PILQR iteration",
            "cost / cost at iteration 0",
        );
        for m in &r.methods {
            success = success.series(
                Series::xy(m.method.clone(), xs.clone(), finite(&m.success_mean))
                    .with_spread(finite(&m.success_std)),
            );
            cost = cost.series(
                Series::xy(m.method.clone(), xs.clone(), finite(&m.relative_cost_mean))
                    .with_spread(finite(&m.relative_cost_std)),
            );
        }
        page.plot(&success)?;
        page.plot(&cost)?;

        page.section("The demonstration");
        if demo_dir.join("episode.json").is_file() {
            let rec = Recording::open(&demo_dir)?;
            let a = episode::write_animation(&rec, files, &format!("{FILES}/"), "demo.png")?;
            page.figures(&[a.img("demonstration", 240)]);
        } else {
            page.note("The demonstration was given (not built under artefacts/).");
        }

        page.section("Every run, the worst first");
        let mut order: Vec<&(PathBuf, RunView)> = runs.iter().collect();
        order.sort_by(|a, b| {
            let s = |v: &RunView| v.heldout_success.unwrap_or(-1.0);
            s(&a.1).total_cmp(&s(&b.1)).then(a.0.cmp(&b.0))
        });
        let mut rows = Vec::new();
        for (dir, v) in &order {
            let name = dir
                .file_name()
                .map_or(String::new(), |n| n.to_string_lossy().into_owned());
            let evaluation: Vec<RolloutRecord> = if dir.join(EVALUATION_FILE).is_file() {
                read(&dir.join(EVALUATION_FILE))?
            } else {
                Vec::new()
            };
            let passed = evaluation
                .iter()
                .filter(|e| e.verdict.as_ref().is_some_and(|x| x.success))
                .count();
            let rate = format!("{passed}/{}", evaluation.len());
            rows.push(vec![
                Cell::Text(name.clone()),
                Cell::Text(v.method.clone()),
                Cell::Text(v.seed.to_string()),
                Cell::Text(v.detector_seed.map_or("–".into(), |d| d.to_string())),
                if passed == evaluation.len() && !evaluation.is_empty() {
                    Cell::Ok(rate)
                } else {
                    Cell::Fail(rate)
                },
                Cell::Text(num(v.heldout_median_offset_mm, 1, " mm")),
                Cell::Text(num(v.seconds, 0, " s")),
            ]);
        }
        page.table(
            &[
                "run",
                "method",
                "seed",
                "detector seed",
                "held-out successes",
                "median placement error",
                "time",
            ],
            &rows,
        );
        let failed: Vec<&RunView> = r.runs.iter().filter(|v| v.error.is_some()).collect();
        for v in failed {
            page.note(&format!(
                "{} seed {}: stopped: {}",
                v.method,
                v.seed,
                v.error.as_deref().unwrap_or_default()
            ));
        }
        page.subsection(
            "A rendered held-out rollout of each run, the worst runs first (animated with the \
             tracked centroids where the run kept its rollout's track and the page's budget \
             allows; click for the contact sheet)",
        );
        let demo = Recording::open(&demo_dir).ok();
        let hz = demo.as_ref().map_or(10.0, |r| r.meta().control_rate_hz);
        let delay = episode::delay_ms(1.0 / hz.max(1e-3), 1);
        let mut imgs = Vec::new();
        let mut animated = Animated::default();
        for (dir, v) in &order {
            let sheet = dir.join(ROLLOUTS_DIR).join("heldout-0.png");
            let (Ok(rel), Some(name)) = (sheet.strip_prefix(out), dir.file_name()) else {
                continue;
            };
            if !sheet.is_file() {
                continue;
            }
            let name = format!("rollout-{}.png", name.to_string_lossy());
            let link = Some(rel.to_string_lossy().replace('\\', "/"));
            let title = format!("{} seed {}", v.method, v.seed);
            let heldout = num(v.heldout_success.map(|s| 100.0 * s), 0, " %");
            if animated.wanted(dir, &v.method)
                && let Some((t, r)) =
                    track::rollout_animation(dir, 0, files, &name, delay, ROLLOUT_FRAMES)?
            {
                let ok = r.verdict.as_ref().is_some_and(|x| x.success);
                animated.count(&files.join(&name), &v.method, ok)?;
                imgs.push(Img {
                    src: format!("{FILES}/{name}"),
                    alt: title.clone(),
                    width: Some(t.width * 2),
                    caption: format!(
                        "{title}: held-out success {heldout}; this rollout {} ({} of {} \
                         steps banded: coast or re-acquired)",
                        if ok { "succeeded" } else { "FAILED" },
                        t.banded,
                        t.steps
                    ),
                    link,
                });
                continue;
            }
            write_thumbnail(&sheet, &files.join(&name))?;
            imgs.push(Img {
                src: format!("{FILES}/{name}"),
                alt: title.clone(),
                width: Some(THUMB_WIDTH / 2),
                caption: format!("{title}: held-out success {heldout}"),
                link,
            });
        }
        if animated.skipped > 0 {
            page.note(&format!(
                "{} animated ({} of them failures); {} more shown as contact sheets: every \
                 failure and one success per method are animated first, and animations stop \
                 at {} MB so that the page stays light.",
                animated.shown,
                animated.failures,
                animated.skipped,
                ANIMATION_BUDGET / 1_000_000
            ));
        }
        page.figures(&imgs);
        page.linked(&[
            ("The text report: ", None),
            ("report.md", Some("report.md")),
            ("; every figure: ", None),
            (RESULTS_FILE, Some(RESULTS_FILE)),
        ]);
        Ok(page.finish())
    })
}

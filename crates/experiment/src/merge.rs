//! The merge: every job's folder read back into one set of tables, plots and a report, the
//! same whether the jobs ran on one machine or on many.
//!
//! Nothing here depends on the order the jobs ran in or on where: the runs are taken in the
//! job list's order, the stage records from the artefact folders' `stage.json` files. The
//! merged files hold no clock reading of their own; the time each stage and run took is the
//! one its job recorded.

use crate::config::{ExperimentConfig, Method, target};
use crate::error::Result;
use crate::jobs::{Inputs, JobKind, RUN_FILE, RunResult, finished_inputs, jobs};
use dreamitate_core::io;
use dreamitate_core::stats::{mean_std, t95_half_width};
use dreamitate_pipeline::StageRecord;
use dreamitate_plot::{LinePlot, Series};
use dreamitate_sim::tasks::TaskKind;
use serde::Serialize;
use std::fmt::Write;
use std::path::{Path, PathBuf};

/// The merged summary file.
pub const RESULTS_FILE: &str = "results.json";
/// The per-iteration figures of every run.
pub const CSV_FILE: &str = "results.csv";
/// The report.
pub const REPORT_FILE: &str = "report.md";

/// What the merge wrote.
#[derive(Debug)]
pub struct Merged {
    /// The success table (markdown), as the report has it.
    pub table: String,
    /// `report.md`.
    pub report: PathBuf,
    /// The run jobs that left no record (reported as runs that did not finish).
    pub missing: Vec<String>,
}

/// Reads every finished job's folder under the experiment's output and writes `results.json`,
/// `results.csv`, `success.png`, `cost.png` and `report.md` there. Fails naming an artefact
/// job that has not finished; a run job that left no record is reported as a run that did not
/// finish (and named in [`Merged::missing`]), so a sweep with a lost job still gives its
/// report.
pub fn merge(cfg: &ExperimentConfig) -> Result<Merged> {
    let list = jobs(cfg)?;
    let (inputs, artefacts) = finished_inputs(cfg, &list)?;
    let mut runs = Vec::new();
    let mut missing = Vec::new();
    for job in &list {
        let JobKind::Run {
            method,
            detector_seed,
            seed,
        } = job.kind
        else {
            continue;
        };
        match io::read_json::<RunResult>(&job.out.join(RUN_FILE)) {
            Ok(r) => runs.push(r),
            Err(e) => {
                tracing::warn!("{}: no record ({e})", job.id);
                missing.push(job.id.clone());
                runs.push(RunResult::failed(
                    method,
                    detector_seed,
                    seed,
                    format!("job {} left no record", job.id),
                ));
            }
        }
    }
    let summaries: Vec<MethodSummary> = cfg
        .methods()
        .iter()
        .map(|&m| {
            let rs: Vec<&RunResult> = runs.iter().filter(|r| r.method == m).collect();
            summarise(m, &rs, cfg.iterations)
        })
        .collect();
    let results = Results {
        task: cfg.task,
        inputs: &inputs,
        artefacts: &artefacts,
        iterations: cfg.iterations,
        samples: cfg.samples,
        eval_starts: cfg.eval_starts,
        target: target(cfg.task),
        methods: summaries,
        runs: &runs,
        start_radius: cfg.runs.start_radius,
    };
    let out = &cfg.out;
    io::write_json(&out.join(RESULTS_FILE), &results)?;
    io::write_atomic(&out.join(CSV_FILE), results_csv(&runs).as_bytes())?;
    write_plots(out, &results)?;
    let report_path = out.join(REPORT_FILE);
    io::write_atomic(&report_path, report(&results).as_bytes())?;
    Ok(Merged {
        table: table(&results),
        report: report_path,
        missing,
    })
}

/// Per method: mean and spread over seeds of every per-iteration figure.
#[derive(Debug, Clone, Serialize)]
struct MethodSummary {
    method: Method,
    runs: usize,
    failed_runs: usize,
    success_mean: Vec<f64>,
    success_std: Vec<f64>,
    /// Mean cost relative to the same run's iteration 0 (methods' costs have different
    /// scales: φ has different entries).
    relative_cost_mean: Vec<f64>,
    relative_cost_std: Vec<f64>,
    model_error_spatial_mean: Vec<f64>,
    model_error_phi_mean: Vec<f64>,
    tracked_fraction_mean: Vec<f64>,
    heldout_mean: f64,
    heldout_std: f64,
    /// 95 % interval of the mean held-out success over every run (Student's t).
    heldout_ci95: [f64; 2],
    /// Per detector seed (none for methods without one): the mean held-out success of its runs.
    heldout_per_detector: Vec<(Option<u64>, f64)>,
    heldout_tracked_fraction_mean: f64,
    heldout_median_offset_mm_mean: f64,
    demo_spatial_error_mm_mean: f64,
}

fn summarise(method: Method, runs: &[&RunResult], iterations: usize) -> MethodSummary {
    let ok: Vec<&&RunResult> = runs.iter().filter(|r| r.error.is_none()).collect();
    let column = |f: &dyn Fn(&RunResult, usize) -> f64| -> (Vec<f64>, Vec<f64>) {
        (0..iterations)
            .map(|i| mean_std(&ok.iter().map(|r| f(r, i)).collect::<Vec<_>>()))
            .unzip()
    };
    let get = |v: &[f64], i: usize| v.get(i).copied().unwrap_or(f64::NAN);
    let (success_mean, success_std) = column(&|r, i| get(&r.success, i));
    let (relative_cost_mean, relative_cost_std) = column(&|r, i| get(&r.cost, i) / get(&r.cost, 0));
    let (model_error_spatial_mean, _) = column(&|r, i| {
        r.model_error_spatial
            .get(i)
            .copied()
            .flatten()
            .unwrap_or(f64::NAN)
    });
    let (model_error_phi_mean, _) = column(&|r, i| {
        r.model_error_phi
            .get(i)
            .copied()
            .flatten()
            .unwrap_or(f64::NAN)
    });
    let (tracked_fraction_mean, _) = column(&|r, i| get(&r.tracked_fraction, i));
    let each =
        |f: &dyn Fn(&RunResult) -> f64| mean_std(&ok.iter().map(|r| f(r)).collect::<Vec<_>>());
    let (heldout_mean, heldout_std) = each(&|r| r.heldout_success);
    let half = t95_half_width(&ok.iter().map(|r| r.heldout_success).collect::<Vec<_>>());
    let mut detector_seeds: Vec<Option<u64>> = ok.iter().map(|r| r.detector_seed).collect();
    detector_seeds.sort_unstable();
    detector_seeds.dedup();
    let heldout_per_detector = detector_seeds
        .into_iter()
        .map(|d| {
            let v: Vec<f64> = ok
                .iter()
                .filter(|r| r.detector_seed == d)
                .map(|r| r.heldout_success)
                .collect();
            (d, mean_std(&v).0)
        })
        .collect();
    MethodSummary {
        method,
        runs: runs.len(),
        failed_runs: runs.len() - ok.len(),
        success_mean,
        success_std,
        relative_cost_mean,
        relative_cost_std,
        model_error_spatial_mean,
        model_error_phi_mean,
        tracked_fraction_mean,
        heldout_mean,
        heldout_std,
        heldout_ci95: [heldout_mean - half, heldout_mean + half],
        heldout_per_detector,
        heldout_tracked_fraction_mean: each(&|r| r.heldout_tracked_fraction).0,
        heldout_median_offset_mm_mean: each(&|r| r.heldout_median_offset_mm.unwrap_or(f64::NAN)).0,
        demo_spatial_error_mm_mean: each(&|r| r.demo_spatial_error_mm.unwrap_or(f64::NAN)).0,
    }
}

#[derive(Debug, Serialize)]
struct Results<'a> {
    task: TaskKind,
    inputs: &'a Inputs,
    /// The artefact stages the jobs ran, from their `stage.json` (given paths have none).
    artefacts: &'a [StageRecord],
    iterations: usize,
    samples: usize,
    eval_starts: usize,
    target: f64,
    methods: Vec<MethodSummary>,
    runs: &'a [RunResult],
    /// How far from the demonstration's the starts lie (metres), for the report's text.
    #[serde(skip)]
    start_radius: f64,
}

/// One row per run and iteration, and one for its held-out starts. `detector_seed` is the
/// detector instance the run perceived through, empty for methods that use none, so that a
/// table or plot can group the runs by detector as the report's per-detector figures do.
fn results_csv(runs: &[RunResult]) -> String {
    let mut s = String::from(
        "method,seed,detector_seed,iteration,success_rate,mean_cost,model_error_spatial,\
         tracked_fraction\n",
    );
    let num = |v: Option<f64>| v.map_or(String::new(), |x| format!("{x}"));
    for r in runs {
        let detector = r.detector_seed.map_or(String::new(), |k| k.to_string());
        for i in 0..r.success.len() {
            let _ = writeln!(
                s,
                "{},{},{detector},{i},{},{},{},{}",
                r.method.name(),
                r.seed,
                r.success[i],
                r.cost[i],
                num(r.model_error_spatial.get(i).copied().flatten()),
                r.tracked_fraction[i]
            );
        }
        let _ = writeln!(
            s,
            "{},{},{detector},heldout,{},,,{}",
            r.method.name(),
            r.seed,
            r.heldout_success,
            r.heldout_tracked_fraction
        );
    }
    s
}

fn write_plots(out: &Path, r: &Results) -> Result<()> {
    let xs: Vec<f64> = (0..r.iterations).map(|i| i as f64).collect();
    let mut success = LinePlot::new(
        format!(
            "{}: success rate of the training rollouts (mean ± sd over seeds)",
            r.task
        ),
        "iteration",
        "success rate",
    )
    .y_range(0.0, 1.0);
    let mut cost = LinePlot::new(
        format!(
            "{}: cost relative to iteration 0 (mean ± sd over seeds)",
            r.task
        ),
        "iteration",
        "cost / cost at iteration 0",
    );
    for m in &r.methods {
        let clean = |v: &[f64]| {
            v.iter()
                .map(|x| if x.is_finite() { *x } else { 0.0 })
                .collect()
        };
        success = success.series(
            Series::xy(m.method.name(), xs.clone(), clean(&m.success_mean))
                .with_spread(clean(&m.success_std)),
        );
        cost = cost.series(
            Series::xy(m.method.name(), xs.clone(), clean(&m.relative_cost_mean))
                .with_spread(clean(&m.relative_cost_std)),
        );
    }
    success.write_png(&out.join("success.png"))?;
    cost.write_png(&out.join("cost.png"))?;
    Ok(())
}

fn pct(m: f64, s: f64) -> String {
    if m.is_finite() {
        format!("{:.0} ± {:.0} %", 100.0 * m, 100.0 * s)
    } else {
        "–".into()
    }
}

fn table(r: &Results) -> String {
    let mut t = String::from("| method |");
    for i in 0..r.iterations {
        let _ = write!(t, " iteration {i} |");
    }
    t.push_str(" held-out (final controller) | 95 % interval | per detector | runs |\n|---|");
    for _ in 0..=r.iterations {
        t.push_str("---:|");
    }
    t.push_str("---:|---|---:|\n");
    for m in &r.methods {
        let _ = write!(t, "| {} |", m.method.name());
        for i in 0..r.iterations {
            let _ = write!(t, " {} |", pct(m.success_mean[i], m.success_std[i]));
        }
        let per: Vec<String> = m
            .heldout_per_detector
            .iter()
            .filter_map(|(d, v)| Some(format!("d{}: {:.0} %", (*d)?, 100.0 * v)))
            .collect();
        let _ = writeln!(
            t,
            " **{}** | {} | {} | {}{} |",
            pct(m.heldout_mean, m.heldout_std),
            if m.heldout_ci95[0].is_finite() {
                format!(
                    "{:.0}–{:.0} %",
                    100.0 * m.heldout_ci95[0].max(0.0),
                    100.0 * m.heldout_ci95[1].min(1.0)
                )
            } else {
                "–".into()
            },
            if per.is_empty() {
                "–".into()
            } else {
                per.join(", ")
            },
            m.runs - m.failed_runs,
            if m.failed_runs > 0 {
                format!(" ({} failed)", m.failed_runs)
            } else {
                String::new()
            }
        );
    }
    t
}

fn report(r: &Results) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Imitation experiment: {}\n\nDemonstration `{}`; {} PILQR iterations × {} rollouts \
         per run, a new start within {:.0} cm of the demonstration's for every rollout; the final \
         controller's mean is run from {} held-out starts (the same for every run). Success is \
         the simulator's physical test, recorded and never used for learning. Iteration k's \
         column is the success rate of the rollouts of the controller after k updates (mean ± \
         sd over seeds).\n",
        r.task,
        r.inputs.demo.display(),
        r.iterations,
        r.samples,
        r.start_radius * 100.0,
        r.eval_starts
    );
    s.push_str(&table(r));
    let _ = writeln!(s, "\n## Artefacts\n");
    let given = |p: &Option<PathBuf>| {
        p.as_ref()
            .map_or("–".into(), |p| format!("`{}`", p.display()))
    };
    for d in &r.inputs.detectors {
        let _ = writeln!(
            s,
            "Detector{} `{}`, object embedding {}.",
            d.seed.map_or(String::new(), |k| format!(" (seed {k})")),
            d.detector.display(),
            given(&d.embedding),
        );
    }
    let _ = writeln!(
        s,
        "Frame-wide embedding {}.\n",
        given(&r.inputs.frame_embedding)
    );
    if r.artefacts.is_empty() {
        let _ = writeln!(s, "All given as paths: nothing was built.");
    } else {
        // Every record is read back from its stage.json: the time is the one the stage took
        // when its job built it, whichever machine and call that was.
        let (t, sum) = dreamitate_pipeline::time_table(r.artefacts, "");
        let _ = writeln!(
            s,
            "Built under `artefacts/` by the artefact jobs (time per stage as its job \
             recorded it; the figures of each stage are in its `stage.json`):\n\n{t}| **all** \
             | **{sum:.1}** | |"
        );
    }
    let _ = writeln!(
        s,
        "\n![success](success.png)\n\n![cost](cost.png)\n\nTarget for ours: ≥ {:.0} % after ≤ 2 \
         iterations.\n\n## Where each method stands\n\n| method | cost at the last iteration \
         / iteration 0 | dynamics one-step error on φ's spatial part (last iteration) | \
         object-frames bridged by the tracker (held-out) | φ's spatial part along the \
         demonstration vs the segmentation's (median mm) | median xy offset of the placed \
         object (held-out, mm) |\n|---|---:|---:|---:|---:|---:|",
        100.0 * r.target
    );
    let last = r.iterations - 1;
    let num = |v: f64, digits: usize| {
        if v.is_finite() {
            format!("{v:.digits$}")
        } else {
            "–".into()
        }
    };
    for m in &r.methods {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} |",
            m.method.name(),
            num(m.relative_cost_mean[last], 3),
            num(m.model_error_spatial_mean[last], 3),
            num(m.heldout_tracked_fraction_mean, 3),
            num(m.demo_spatial_error_mm_mean, 1),
            num(m.heldout_median_offset_mm_mean, 1),
        );
    }
    let find = |method: Method| r.methods.iter().find(|m| m.method == method);
    if let (Some(o), Some(sp)) = (find(Method::Ours), find(Method::OursSpatial)) {
        let _ = writeln!(
            s,
            "\nOurs and ours-spatial differ only in φ's appearance entries: the dynamics' \
             one-step error over all of φ (last iteration) is {} with them and {} without \
             (0 = exact, 1 = no better than \"nothing moves\").",
            num(o.model_error_phi_mean[last], 3),
            num(sp.model_error_phi_mean[last], 3)
        );
    }
    if let Some(ours) = r.methods.iter().find(|m| m.method == Method::Ours) {
        let _ = writeln!(s, "\n## Ours against the target\n");
        let reached = ours.heldout_mean >= r.target;
        if reached {
            let _ = writeln!(
                s,
                "Ours reaches {} on held-out starts (target {:.0} %).",
                pct(ours.heldout_mean, ours.heldout_std),
                100.0 * r.target
            );
        } else {
            let _ = writeln!(
                s,
                "Ours reaches {} on held-out starts, short of {:.0} %. Evidence by stage \
                 (`truth` is the same learner with perfect masks, so the gap between them is \
                 what perception costs):\n",
                pct(ours.heldout_mean, ours.heldout_std),
                100.0 * r.target
            );
            let truth = r.methods.iter().find(|m| m.method == Method::Truth);
            let _ = writeln!(
                s,
                "- **Perception**: along the demonstration, φ's spatial part with the detector \
                 lies a median {} mm from the segmentation's; {} of object-frames on held-out \
                 starts were bridged by the tracker (detector misses){}.",
                num(ours.demo_spatial_error_mm_mean, 1),
                num(ours.heldout_tracked_fraction_mean, 3),
                truth.map_or(String::new(), |t| format!(
                    "; truth: {}, held-out success {}",
                    num(t.heldout_tracked_fraction_mean, 3),
                    pct(t.heldout_mean, t.heldout_std)
                ))
            );
            let _ = writeln!(
                s,
                "- **Dynamics fit**: one-step error of the fitted linear dynamics on the next \
                 iteration's rollouts, φ's spatial part: {} (0 = exact, 1 = no better than \
                 \"nothing moves\"){}.",
                num(ours.model_error_spatial_mean[last], 3),
                truth.map_or(String::new(), |t| format!(
                    "; truth: {}",
                    num(t.model_error_spatial_mean[last], 3)
                ))
            );
            let _ = writeln!(
                s,
                "- **Cost**: the last iteration's cost is {} of iteration 0's{}; the placed \
                 object ends a median {} mm from its goal on held-out starts.",
                num(ours.relative_cost_mean[last], 3),
                truth.map_or(String::new(), |t| format!(
                    " (truth: {})",
                    num(t.relative_cost_mean[last], 3)
                )),
                num(ours.heldout_median_offset_mm_mean, 1)
            );
        }
    }
    let failed: Vec<&RunResult> = r.runs.iter().filter(|x| x.error.is_some()).collect();
    if !failed.is_empty() {
        let _ = writeln!(s, "\n## Runs that did not finish\n");
        for f in failed {
            let _ = writeln!(
                s,
                "- {} seed {}: {}",
                f.method.name(),
                f.seed,
                f.error.as_deref().unwrap_or("")
            );
        }
    }
    let _ = writeln!(
        s,
        "\nPer run: `runs/<method>[-d<detector seed>]-s<seed>/` (controller, per-iteration statistics with each \
         rollout's verdict, held-out evaluation, a rendered held-out rollout in `rollouts/`). \
         All figures: `results.json`, `results.csv`."
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run_result(method: Method, seed: u64, success: Vec<f64>, heldout: f64) -> RunResult {
        let n = success.len();
        RunResult {
            method,
            seed,
            detector_seed: None,
            cost: (0..n).map(|i| 10.0 / (i + 1) as f64).collect(),
            success,
            model_error_spatial: vec![None; n],
            model_error_phi: vec![None; n],
            tracked_fraction: vec![0.0; n],
            heldout_success: heldout,
            heldout_tracked_fraction: 0.1,
            heldout_median_offset_mm: Some(12.0),
            demo_spatial_error_mm: Some(4.0),
            seconds: 1.0,
            error: None,
        }
    }

    #[test]
    fn summary_averages_seeds_and_skips_failed_runs() {
        let a = run_result(Method::Ours, 0, vec![0.0, 0.5], 1.0);
        let b = run_result(Method::Ours, 1, vec![0.0, 1.0], 0.5);
        let mut c = run_result(Method::Ours, 2, vec![], f64::NAN);
        c.error = Some("detector lost the bowl".into());
        let s = summarise(Method::Ours, &[&a, &b, &c], 2);
        assert_eq!((s.runs, s.failed_runs), (3, 1));
        assert_eq!(s.success_mean, vec![0.0, 0.75]);
        assert_eq!(s.success_std[1], 0.25);
        assert_eq!(s.relative_cost_mean, vec![1.0, 0.5]);
        assert_eq!(s.heldout_mean, 0.75);
        let results = Results {
            task: TaskKind::BlockOnBlock,
            inputs: &Inputs {
                demo: PathBuf::from("demo"),
                ..Inputs::default()
            },
            artefacts: &[StageRecord {
                name: "detector".into(),
                seconds: 300.0,
                figures: serde_json::json!({}),
                skipped: true,
            }],
            iterations: 2,
            samples: 15,
            eval_starts: 20,
            target: 0.95,
            methods: vec![s],
            runs: &[a, b, c],
            start_radius: 0.2,
        };
        assert!(
            report(&results).contains("a new start within 20 cm of the demonstration's"),
            "{}",
            report(&results)
        );
        let t = table(&results);
        assert!(
            t.contains(
                "| ours | 0 ± 0 % | 75 ± 25 % | **75 ± 25 %** | 0–100 % | – | 2 (1 failed) |"
            ),
            "{t}"
        );
        let rep = report(&results);
        assert!(rep.contains("short of 95 %"), "{rep}");
        assert!(rep.contains("detector lost the bowl"));
        assert!(rep.contains("| detector | 300.0 |  |"), "{rep}");
        let csv = results_csv(results.runs);
        assert!(
            csv.starts_with("method,seed,detector_seed,iteration,success_rate,"),
            "{csv}"
        );
        // Runs without a detector seed leave its column empty.
        assert!(csv.contains("ours,1,,1,1,5,,0\n"), "{csv}");
        assert!(csv.contains("ours,0,,heldout,1,,,0.1\n"), "{csv}");
        let seeded = RunResult {
            detector_seed: Some(3),
            ..run_result(Method::Ours, 4, vec![0.5], 1.0)
        };
        let csv = results_csv(&[seeded]);
        assert!(csv.contains("\nours,4,3,0,0.5,"), "{csv}");
        assert!(csv.ends_with("\nours,4,3,heldout,1,,,0.1\n"), "{csv}");
    }

    #[test]
    fn a_summary_gives_each_detectors_mean_and_a_t_interval_over_every_run() {
        let runs: Vec<RunResult> = (0..6)
            .map(|k| RunResult {
                detector_seed: Some(k % 2),
                ..run_result(
                    Method::OursSpatial,
                    k / 2,
                    vec![0.5],
                    [0.8, 1.0][k as usize % 2],
                )
            })
            .collect();
        let refs: Vec<&RunResult> = runs.iter().collect();
        let s = summarise(Method::OursSpatial, &refs, 1);
        let per: Vec<(Option<u64>, f64)> = s.heldout_per_detector.clone();
        assert_eq!(
            per.iter().map(|p| p.0).collect::<Vec<_>>(),
            [Some(0), Some(1)]
        );
        assert!(
            (per[0].1 - 0.8).abs() < 1e-12 && (per[1].1 - 1.0).abs() < 1e-12,
            "{per:?}"
        );
        assert!((s.heldout_mean - 0.9).abs() < 1e-12);
        // Sample sd of three 0.8s and three 1.0s: 0.1095; t(5, 0.975) = 2.5706 (the table's
        // four digits, hence the tolerance).
        let half = 2.5706 * (0.06f64 / 5.0).sqrt() / 6f64.sqrt();
        assert!(
            (s.heldout_ci95[1] - 0.9 - half).abs() < 1e-5,
            "{:?}",
            s.heldout_ci95
        );
        assert!((0.9 - s.heldout_ci95[0] - half).abs() < 1e-5);
    }

    #[test]
    fn the_report_says_what_separates_ours_from_ours_spatial() {
        let mut a = run_result(Method::Ours, 0, vec![0.0, 0.5], 0.5);
        a.model_error_phi = vec![None, Some(1.5)];
        let mut b = run_result(Method::OursSpatial, 0, vec![0.0, 1.0], 1.0);
        b.model_error_phi = vec![None, Some(0.3)];
        let methods = vec![
            summarise(Method::Ours, &[&a], 2),
            summarise(Method::OursSpatial, &[&b], 2),
        ];
        let inputs = Inputs {
            demo: PathBuf::from("demo"),
            ..Inputs::default()
        };
        let runs = [a.clone(), b.clone()];
        let results = Results {
            task: TaskKind::BlockOnBlock,
            inputs: &inputs,
            artefacts: &[],
            iterations: 2,
            samples: 15,
            eval_starts: 20,
            target: 0.95,
            methods,
            runs: &runs,
            start_radius: 0.1,
        };
        let rep = report(&results);
        assert!(rep.contains("a new start within 10 cm of"), "{rep}");
        assert!(
            rep.contains("over all of φ (last iteration) is 1.500 with them and 0.300 without"),
            "{rep}"
        );
        assert!(table(&results).contains("| ours-spatial |"));
        // Without both methods the line is left out.
        let results = Results {
            methods: vec![summarise(Method::Ours, &[&a], 2)],
            ..results
        };
        assert!(!report(&results).contains("differ only"));
    }
}

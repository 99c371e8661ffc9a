//! `dreamitate pilqr`: run PILQR (or LQR / PI² alone) on the built-in test systems and print
//! per-iteration statistics.

use clap::{Subcommand, ValueEnum};
use dreamitate_core::bench::Figure;
use dreamitate_pilqr::algorithm::{Hyperparams, IterationStats, Learner, Method, run_iteration};
use dreamitate_pilqr::systems::{Problem, arm_problem, disc_problem, point_mass_problem};
use dreamitate_pilqr::{Agent, Cost};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MethodArg {
    Pilqr,
    Lqr,
    Pi2,
}

#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Iterations to run.
    #[arg(long, default_value_t = 5)]
    iterations: usize,
    /// Rollouts per iteration (default: 20 for the point masses, 15 for the arm).
    #[arg(long)]
    samples: Option<usize>,
    /// Seed of the rollouts and the GMM initialisation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Trajectory optimiser.
    #[arg(long, value_enum, default_value = "pilqr")]
    method: MethodArg,
    /// Print the statistics as JSON instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Subcommand)]
pub enum PilqrCommand {
    /// 2-D point mass to a goal (dX = 4, dU = 2, T = 100).
    Pointmass(RunArgs),
    /// Point mass with a gradient-free bonus region (T = 50): where PI² on the residual helps.
    Disc(RunArgs),
    /// Nonlinear 4-joint arm with end-effector and feature dimensions (dX = 80, dU = 4, T = 20).
    ArmToy(RunArgs),
}

/// Runs of each PILQR benchmark figure (after one warm-up iteration).
const BENCH_RUNS: usize = 7;

/// The PILQR figures for `dreamitate bench`, summarised from the library's raw timings.
pub fn bench_figures() -> anyhow::Result<Vec<Figure>> {
    Ok(dreamitate_pilqr::bench::figures(BENCH_RUNS)?
        .into_iter()
        .map(|f| Figure::from_values(f.name, f.unit, &f.values))
        .collect())
}

pub fn run(command: PilqrCommand) -> anyhow::Result<()> {
    match command {
        PilqrCommand::Pointmass(a) => run_problem(point_mass_problem()?, &a, 20),
        PilqrCommand::Disc(a) => run_problem(disc_problem()?, &a, 20),
        PilqrCommand::ArmToy(a) => run_problem(arm_problem()?, &a, 15),
    }
}

fn run_problem<A: Agent, C: Cost>(
    p: Problem<A, C>,
    args: &RunArgs,
    default_samples: usize,
) -> anyhow::Result<()> {
    let method = match args.method {
        MethodArg::Pilqr => Method::Pilqr,
        MethodArg::Lqr => Method::Lqr,
        MethodArg::Pi2 => Method::Pi2,
    };
    let params = Hyperparams {
        method,
        seed: args.seed,
        ..Hyperparams::default()
    };
    let n = args.samples.unwrap_or(default_samples);
    let mut learner = Learner::new(params, p.cost, p.init)?;
    let bar = crate::progress::bar(args.iterations as u64, "pilqr");
    let mut rows: Vec<(IterationStats, f64)> = Vec::new();
    for _ in 0..args.iterations {
        let (stats, samples) = run_iteration(&mut learner, &p.agent, n, args.seed)?;
        let dist = (p.goal_distance)(&samples);
        rows.push((stats, dist));
        bar.inc(1);
    }
    bar.finish_and_clear();
    if args.json {
        let list: Vec<serde_json::Value> = rows
            .iter()
            .map(|(s, d)| {
                let mut v = serde_json::to_value(s).unwrap_or_default();
                if let Some(obj) = v.as_object_mut() {
                    obj.insert("final_goal_distance".into(), serde_json::json!(d));
                }
                v
            })
            .collect();
        println!("{}", serde_json::to_string_pretty(&list)?);
        return Ok(());
    }
    println!(
        "{:>4} {:>12} {:>10} {:>8} {:>10} {:>10} {:>9} {:>8} {:>8} {:>9}",
        "iter",
        "mean cost",
        "std",
        "KL",
        "eta",
        "step mult",
        "temp",
        "fit ms",
        "opt ms",
        "goal dist"
    );
    let mean = |v: &[f64]| {
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    for (s, d) in &rows {
        println!(
            "{:>4} {:>12.4} {:>10.4} {:>8.4} {:>10.3e} {:>10.3} {:>9.3e} {:>8.1} {:>8.1} {:>9.4}",
            s.iteration,
            s.mean_cost,
            s.std_cost,
            s.kl_mean,
            mean(&s.eta),
            mean(&s.step_mult),
            s.temperature_mean,
            s.fit_ms,
            s.opt_ms,
            d,
        );
    }
    Ok(())
}

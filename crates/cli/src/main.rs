//! `dreamitate`: teach a robot a manipulation skill from one RGB-D video.
//!
//! The binary is a thin layer over the library crates: each subcommand parses its arguments,
//! calls one crate, and reports progress. Everything it can do is also a library call.

mod cmd_bank;
mod cmd_bench;
mod cmd_calibrate;
mod cmd_detector;
mod cmd_dream;
mod cmd_embed;
mod cmd_evaluate;
mod cmd_experiment;
mod cmd_import;
mod cmd_learn;
mod cmd_pilqr;
mod cmd_quickstart;
mod cmd_reward;
mod cmd_sim;
mod cmd_view;
mod progress;
mod tracking_args;

use clap::{Parser, Subcommand};

/// Teach a robot a manipulation skill from a single RGB-D video.
///
/// The pipeline: record or simulate episodes (`sim`), cut the objects out of a few frames
/// (`bank`), dream a labelled synthetic dataset (`dream`), train an instance detector on it
/// (`detector`), and learn a controller with PILQR (`pilqr`). `bench` measures every stage.
#[derive(Debug, Parser)]
#[command(name = "dreamitate", version, propagate_version = true)]
struct Cli {
    /// Log verbosity (error, warn, info, debug, trace); `RUST_LOG` overrides it.
    #[arg(long, global = true, default_value = "info")]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Simulated tabletop: record demonstrations and background episodes.
    #[command(subcommand)]
    Sim(cmd_sim::SimCommand),
    /// The camera's pose in the robot's base frame from views of a checkerboard held by the
    /// gripper (hand-eye calibration), written as JSON and into episodes.
    Calibrate(cmd_calibrate::CalibrateArgs),
    /// Import a real RGB-D recording (ROS 1 bag, MCAP, TUM RGB-D or plain folder) as an episode.
    Import(cmd_import::ImportArgs),
    /// Object bank: object masks from background subtraction, and crops added by hand.
    #[command(subcommand)]
    Bank(cmd_bank::BankCommand),
    /// Dream a synthetic COCO dataset from an object bank.
    Dream(cmd_dream::DreamArgs),
    /// Instance detector: train on dreamed data, evaluate, run, refine.
    #[command(subcommand)]
    Detector(cmd_detector::DetectorCommand),
    /// Object-centric appearance features: train the time-contrastive network, compute states.
    #[command(subcommand)]
    Embed(cmd_embed::EmbedCommand),
    /// Per-step reward (paper Eq. 1) of a trial against the demonstration.
    Reward(cmd_reward::RewardArgs),
    /// PILQR policy learning on its built-in test systems.
    #[command(subcommand)]
    Pilqr(cmd_pilqr::PilqrCommand),
    /// Learn a controller from one demonstration episode (PILQR on the object-centric state).
    Learn(cmd_learn::LearnArgs),
    /// Run a learned controller from held-out starts and report its success rate.
    Evaluate(cmd_evaluate::EvaluateArgs),
    /// The paper's imitation experiments: success per iteration per method over seeds, with
    /// plots and a report.
    Experiment(cmd_experiment::ExperimentArgs),
    /// Measure each stage's standard workload (median, min, max over several runs).
    Bench(cmd_bench::BenchArgs),
    /// Run the paper on Block-on-Block from nothing (record, bank, dream, detect, embed,
    /// reward, learn) and write a report with the time of every stage.
    Quickstart(cmd_quickstart::QuickstartArgs),
    /// Print the path of the report page of a run or an episode (writing an episode's page if
    /// it has none), and open it with --open.
    View(cmd_view::ViewArgs),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .or_else(|_| tracing_subscriber::EnvFilter::try_new(&cli.log))?;
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        // Colour codes only on a terminal, so logs redirected to a file stay readable.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false)
        .init();
    match cli.command {
        Command::Sim(c) => cmd_sim::run(c),
        Command::Calibrate(a) => cmd_calibrate::run(a),
        Command::Import(a) => cmd_import::run(a),
        Command::Bank(c) => cmd_bank::run(c),
        Command::Dream(a) => cmd_dream::run(a),
        Command::Detector(c) => cmd_detector::run(c),
        Command::Embed(c) => cmd_embed::run(c),
        Command::Reward(a) => cmd_reward::run(a),
        Command::Pilqr(c) => cmd_pilqr::run(c),
        Command::Learn(a) => cmd_learn::run(a),
        Command::Evaluate(a) => cmd_evaluate::run(a),
        Command::Experiment(a) => cmd_experiment::run(a),
        Command::Bench(a) => cmd_bench::run(a),
        Command::Quickstart(a) => cmd_quickstart::run(a),
        Command::View(a) => cmd_view::run(a),
    }
}

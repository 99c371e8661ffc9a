//! `dreamitate reward`: the per-step reward (paper Eq. 1) of a trial against the demonstration.

use crate::cmd_embed::{PerceptionArgs, StateArgs};
use anyhow::Context;
use dreamitate_core::{Episode, io};
use dreamitate_embed::model::Embedding;
use dreamitate_embed::pipeline::{states_of_episode, step_rewards};
use dreamitate_embed::plot::{Series, line_plot_svg};
use dreamitate_embed::reward::RewardConfig;
use std::path::PathBuf;

/// Example: dreamitate reward --embedding runs/emb --demo runs/demo --trial runs/trial
///          --plot reward.svg
#[derive(Debug, clap::Args)]
pub struct RewardArgs {
    /// Model directory from `embed train`; leave out for spatial features only.
    #[arg(long, value_name = "EMB")]
    embedding: Option<PathBuf>,
    /// The demonstration episode.
    #[arg(long, value_name = "DIR")]
    demo: PathBuf,
    /// The trial episode (a robot execution).
    #[arg(long, value_name = "DIR")]
    trial: PathBuf,
    /// Write the reward curve as an SVG plot.
    #[arg(long, value_name = "FILE.svg")]
    plot: Option<PathBuf>,
    /// Weight α of the squared term.
    #[arg(long, default_value_t = 10.0)]
    alpha: f64,
    /// Weight β of the square-root term.
    #[arg(long, default_value_t = 0.001)]
    beta: f64,
    /// Smoothing γ inside the square root.
    #[arg(long, default_value_t = 1e-5)]
    gamma: f64,
    /// Weight of a block kind (appearance, spatial, frame): KIND=W (repeatable).
    #[arg(long = "weight", value_name = "KIND=W")]
    weights: Vec<String>,
    #[command(flatten)]
    perception: PerceptionArgs,
    #[command(flatten)]
    state: StateArgs,
    /// Print the table as JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(a: RewardArgs) -> anyhow::Result<()> {
    let mut config = RewardConfig {
        alpha: a.alpha,
        beta: a.beta,
        gamma: a.gamma,
        ..RewardConfig::default()
    };
    for w in &a.weights {
        let (k, v) = w
            .split_once('=')
            .with_context(|| format!("--weight '{w}': expected KIND=W"))?;
        let v: f64 = v
            .parse()
            .with_context(|| format!("--weight '{w}': W must be a number"))?;
        config.block_weights.insert(k.to_owned(), v);
    }
    config.validate()?;
    let embedding = a.embedding.as_deref().map(Embedding::load).transpose()?;
    let demo = Episode::open(&a.demo).with_context(|| format!("opening {}", a.demo.display()))?;
    let trial =
        Episode::open(&a.trial).with_context(|| format!("opening {}", a.trial.display()))?;
    let labels = match &embedding {
        Some(e) if !e.config.labels.is_empty() => e.config.labels.clone(),
        _ => demo.meta().labels.clone(),
    };
    let state_config = a.state.config(a.perception.min_score);
    let mut states = Vec::new();
    for ep in [&demo, &trial] {
        let mut p = a.perception.make(ep, &labels)?;
        states.push(states_of_episode(
            embedding.as_ref(),
            ep,
            a.state.view,
            &labels,
            &state_config,
            p.as_mut(),
        )?);
    }
    let steps = step_rewards(&config, &labels, &states[0], &states[1])?;
    let mean = steps.iter().map(|s| s.reward).sum::<f64>() / steps.len() as f64;
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({"steps": steps, "mean": mean}))?
        );
    } else {
        println!(
            "{:>4} {:>6} {:>6} {:>14}  per-block ‖Δ‖²   (missed in trial)",
            "step", "demo", "trial", "reward"
        );
        for s in &steps {
            let blocks: Vec<String> = s
                .block_sq_dist
                .iter()
                .map(|(n, d)| format!("{n}={d:.3e}"))
                .collect();
            println!(
                "{:>4} {:>6} {:>6} {:>14.6}  {}{}",
                s.step,
                s.demo_frame,
                s.trial_frame,
                s.reward,
                blocks.join(" "),
                if s.trial_missing.is_empty() {
                    String::new()
                } else {
                    format!("   ({})", s.trial_missing.join(", "))
                }
            );
        }
        println!("mean reward {mean:.6} over {} steps", steps.len());
    }
    if let Some(path) = &a.plot {
        let values: Vec<f64> = steps.iter().map(|s| s.reward).collect();
        let name = a
            .trial
            .file_name()
            .map_or("trial".into(), |n| n.to_string_lossy().into_owned());
        let svg = line_plot_svg(
            "reward against the demonstration (Eq. 1)",
            "control step",
            "reward",
            &[Series {
                name: &name,
                values: &values,
            }],
        );
        io::write_atomic(path, svg.as_bytes())?;
        println!("plot written to {}", path.display());
    }
    Ok(())
}

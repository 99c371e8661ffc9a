//! `dreamitate bench`: each stage's standard workload, measured several times after a warm-up.

use dreamitate_core::bench::Figure;

/// Which stage to measure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Stage {
    All,
    /// Ray-cast RGB-D camera of the simulator.
    Render,
    /// Data dreaming: synthetic images per second, in memory and written as PNG + COCO.
    Dream,
    /// Object-centric state: one crop's embedding and φ of a 2-object frame (given masks, and
    /// with the detector) on one thread, and a TCN training step on every core.
    Embed,
    /// PILQR: one iteration (fit + optimise) at dX=80/T=20/N=15 and dX=4/T=100/N=20.
    Pilqr,
    /// Instance detector: inference per 160x120 frame on one thread, and one training step on
    /// every core.
    Detect,
}

#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// Stage to measure.
    #[arg(value_enum, default_value = "all")]
    stage: Stage,
    /// Print the figures as a JSON list instead of a table.
    #[arg(long)]
    json: bool,
    /// The reference renderer's script (PyBullet's TinyRenderer on the same scene), run with
    /// `python3` beside the render figures, repetition by repetition; the render figures go
    /// without it, with a warning, when it cannot be started.
    #[arg(long, default_value = "bench/reference/pybullet_render.py")]
    reference: std::path::PathBuf,
}

pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    let figures: Vec<Figure> = match args.stage {
        Stage::All => [
            render_figures(&args.reference)?,
            dreamitate_dream::bench::figures()?,
            embed_figures()?,
            crate::cmd_pilqr::bench_figures()?,
            dreamitate_detect::bench::figures()?,
        ]
        .concat(),
        Stage::Render => render_figures(&args.reference)?,
        Stage::Dream => dreamitate_dream::bench::figures()?,
        Stage::Embed => embed_figures()?,
        Stage::Pilqr => crate::cmd_pilqr::bench_figures()?,
        Stage::Detect => dreamitate_detect::bench::figures()?,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&figures)?);
    } else {
        println!(
            "{:<56} {:>12} {:>12} {:>12} {:>5}  unit",
            "figure", "median", "min", "max", "runs"
        );
        for f in &figures {
            println!(
                "{:<56} {:>12.3} {:>12.3} {:>12.3} {:>5}  {}",
                f.name, f.median, f.min, f.max, f.runs, f.unit
            );
        }
    }
    Ok(())
}

/// The render figures with the reference script measured in the same run, or without it (and a
/// warning) when it cannot be started.
fn render_figures(script: &std::path::Path) -> anyhow::Result<Vec<Figure>> {
    use std::io::{BufRead, Write};
    if !script.is_file() {
        eprintln!(
            "warning: no reference script at {}: render figures without it",
            script.display()
        );
        return Ok(dreamitate_sim::bench::figures(false, None)?);
    }
    let child = std::process::Command::new("python3")
        .arg(script)
        .arg("--serve")
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn();
    let mut child = match child {
        Ok(c) => c,
        Err(e) => {
            eprintln!(
                "warning: cannot start python3 for the reference ({e}): render figures without it"
            );
            return Ok(dreamitate_sim::bench::figures(false, None)?);
        }
    };
    let (Some(mut stdin), Some(stdout)) = (child.stdin.take(), child.stdout.take()) else {
        anyhow::bail!("the reference's pipes were not opened");
    };
    let mut stdout = std::io::BufReader::new(stdout);
    let mut reference = |w: u32, h: u32, frames: usize| -> Result<f64, String> {
        writeln!(stdin, "{w} {h} {frames}").map_err(|e| format!("writing to it: {e}"))?;
        let mut line = String::new();
        stdout
            .read_line(&mut line)
            .map_err(|e| format!("reading from it: {e}"))?;
        line.trim().parse::<f64>().map_err(|_| {
            format!(
                "it answered {:?} (is pybullet installed? `python3 {} --frames 2 --runs 1` shows why)",
                line.trim(),
                script.display()
            )
        })
    };
    let figures = dreamitate_sim::bench::figures(false, Some(&mut reference));
    // Closing its input ends the reference server; the kill is for one that hangs.
    drop(stdin);
    let _ = child.kill();
    let _ = child.wait();
    Ok(figures?)
}

/// The embed stage's figures, φ with the detector included: the detector crate's standard
/// network at 160×120 for two labels with untrained weights (inference costs the same
/// whatever the network has learnt, so the bench needs no model on disk).
fn embed_figures() -> anyhow::Result<Vec<Figure>> {
    use dreamitate_detect::model::Net;
    use dreamitate_detect::{Detector, ModelConfig};
    let config = ModelConfig::new(vec!["red".into(), "blue".into()], 160, 120);
    let net = Net::new(&config, 0, &dreamitate_detect::device());
    let detector = dreamitate_imitate::perceive::Detected(std::sync::Arc::new(Detector::from_net(
        config, &net,
    )));
    Ok(dreamitate_embed::bench::figures(Some(&detector))?)
}

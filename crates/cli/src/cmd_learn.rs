//! `dreamitate learn`: learn a controller for a task from one demonstration episode with PILQR
//! on the object-centric state, and write the run directory.

use crate::tracking_args::TrackingArgs;
use anyhow::Context;
use clap::Args;
use dreamitate_core::io;
use dreamitate_embed::centroid::CentroidConfig;
use dreamitate_embed::state::{BlockKind, StateConfig};
use dreamitate_imitate::agent::{HELD_OUT_BIT, Starts};
use dreamitate_imitate::learn::{IterationRecord, LearnConfig, learn};
use dreamitate_imitate::run::{PerceptionKind, RunSpec, save_run, setup, write_rendered_rollouts};
use dreamitate_imitate::wide::{LocalConfig, learn_wide, merged_records, save_wide};
use dreamitate_pilqr::Method;
use dreamitate_pilqr::algorithm::Schedule;
use dreamitate_sim::tasks::TaskKind;
use std::path::PathBuf;

/// Example: dreamitate learn --task block-on-block --demo runs/demo --perception gt
/// --iterations 3 --samples 15 --out runs/learn
#[derive(Debug, Args)]
pub struct LearnArgs {
    /// Task: block-on-block, block-in-bowl or ring-on-tower.
    #[arg(long)]
    task: TaskKind,
    /// Demonstration episode directory (recorded by `dreamitate sim demo`).
    #[arg(long)]
    demo: PathBuf,
    /// Where object masks come from: gt (simulator segmentation), blob or detector.
    #[arg(long, default_value = "gt")]
    perception: PerceptionKind,
    /// Measure φ through the demonstration's first N cameras (as recorded by `sim demo
    /// --cameras N`), each object fused from the views that see it, weighted by how much of
    /// it each sees, with the same perception in every view; the rollouts look through the
    /// same cameras.
    #[arg(long, default_value_t = 1, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=64))]
    cameras: u64,
    /// Detector model directory (for --perception detector).
    #[arg(long)]
    detector: Option<PathBuf>,
    /// Appearance embedding directory; without one φ is spatial only.
    #[arg(long)]
    embedding: Option<PathBuf>,
    /// Detections scoring below this count as missed, or, with the tracker's score floor,
    /// are weighed by score (only the detector's scores vary).
    #[arg(long, default_value_t = 0.5)]
    min_score: f32,
    #[command(flatten)]
    tracking: TrackingArgs,
    /// PILQR iterations.
    #[arg(long, default_value_t = 3)]
    iterations: usize,
    /// Rollouts per iteration.
    #[arg(long, default_value_t = 15)]
    samples: usize,
    /// Seed of starts, exploration noise and the dynamics prior.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Starts lie within this distance of the demonstration's (metres).
    #[arg(long, default_value_t = 0.10)]
    start_radius: f64,
    /// Learn from one start (drawn from --seed) instead of a new start for every rollout.
    /// One start is the paper's protocol, but from one start the tool's position and φ's
    /// spatial part move together in every rollout, so the learned gains cannot tell them
    /// apart and do not correct a held-out start's offsets.
    #[arg(long)]
    fixed_start: bool,
    /// Weight of the last 4 steps of the imitation cost relative to the others.
    #[arg(long, default_value_t = 1.0)]
    final_weight: f64,
    /// Stiffness of init_lqr's hold on the start pose.
    #[arg(long)]
    init_stiffness: Option<f64>,
    /// Initial exploration variance per action entry.
    #[arg(long)]
    init_var: Option<f64>,
    /// Eq. 1's weight of the squared distance (α).
    #[arg(long)]
    alpha: Option<f64>,
    /// Eq. 1's weight of the square-root term (β).
    #[arg(long)]
    beta: Option<f64>,
    /// Eq. 1's smoothing constant inside the square root (γ).
    #[arg(long)]
    gamma: Option<f64>,
    /// Weight of the action penalty ½‖u‖².
    #[arg(long)]
    action_penalty: Option<f64>,
    /// Weight of the appearance entries of φ in the cost (spatial entries weigh 1).
    #[arg(long)]
    appearance_weight: Option<f64>,
    /// Keep this many principal components of φ's appearance entries (fitted along the
    /// demonstration) instead of all of them.
    #[arg(long)]
    appearance_components: Option<usize>,
    /// Bring each side of a detection's amodal box in to its visible mask where the depth
    /// behind the mask's edge falls away by more than this (metres): nothing hides the object
    /// there, and a detector's boxes of unoccluded objects on a textured table come out a few
    /// pixels too large, which moves their centroids deeper (docs/DESIGN.md). `experiment` and
    /// the quickstart use 0.015 in a textured room. Default: the boxes as the detector gives
    /// them.
    #[arg(long, value_name = "METRES")]
    open_side_margin: Option<f64>,
    /// Trajectory optimiser: pilqr, lqr or pi2.
    #[arg(long, value_parser = parse_method)]
    method: Option<Method>,
    /// Per-step KL bound at the first and last step.
    #[arg(long, num_args = 2, value_names = ["START", "END"])]
    kl_step: Option<Vec<f64>>,
    /// Learn K local controllers, each on the starts within --local-radius of one of K cells
    /// of the --start-radius region (each with --iterations × --samples rollouts), and write
    /// the global policy distilled from them as the run's controller, each local as
    /// RUN/local-<i> and RUN/wide.json: one time-varying linear controller serves a wide
    /// region worse than several local ones, and the distilled policy is again one such
    /// controller (guided policy search's supervised step). Default: one controller.
    #[arg(long, value_name = "K")]
    local_controllers: Option<usize>,
    /// Radius (metres) of each local controller's starts around its cell's centre.
    #[arg(long, default_value_t = LocalConfig::default().radius, value_name = "METRES")]
    local_radius: f64,
    /// Held-out rollouts of the learned controller rendered into RUN/rollouts/ as contact
    /// sheets (one tile per step, the view the controller saw).
    #[arg(long, default_value_t = 2)]
    render: usize,
    /// Run directory to write (refused if it exists, or if another run is writing it). It
    /// appears only when complete.
    #[arg(long)]
    out: PathBuf,
    /// Replace an existing run directory at --out (only once the new one is complete).
    #[arg(long, visible_alias = "force")]
    overwrite: bool,
}

pub(crate) fn parse_method(s: &str) -> Result<Method, String> {
    match s {
        "pilqr" => Ok(Method::Pilqr),
        "lqr" => Ok(Method::Lqr),
        "pi2" => Ok(Method::Pi2),
        _ => Err(format!("unknown method '{s}' (pilqr, lqr, pi2)")),
    }
}

impl LearnArgs {
    fn spec(&self) -> anyhow::Result<RunSpec> {
        if let Some(m) = self.open_side_margin {
            anyhow::ensure!(
                m.is_finite() && m > 0.0,
                "--open-side-margin must be a distance > 0 in metres, got {m}"
            );
        }
        let mut learn = LearnConfig {
            iterations: self.iterations,
            samples: self.samples,
            seed: self.seed,
            ..LearnConfig::default()
        };
        learn.final_weight = self.final_weight;
        if let Some(v) = self.init_stiffness {
            learn.init.stiffness = v;
        }
        if let Some(v) = self.init_var {
            learn.init.init_var = v;
        }
        if let Some(v) = self.alpha {
            learn.reward.alpha = v;
        }
        if let Some(v) = self.beta {
            learn.reward.beta = v;
        }
        if let Some(v) = self.gamma {
            learn.reward.gamma = v;
        }
        if let Some(v) = self.action_penalty {
            learn.action_penalty = v;
        }
        if let Some(v) = self.appearance_weight {
            learn.reward.block_weights.insert(BlockKind::Appearance, v);
        }
        if let Some(m) = self.method {
            learn.hyper.method = m;
        }
        if let Some(k) = &self.kl_step {
            learn.hyper.kl_step = Schedule {
                start: k[0],
                end: k[1],
            };
        }
        Ok(RunSpec {
            task: self.task,
            demo: self.demo.clone(),
            view: 0,
            fused_views: (1..self.cameras as usize).collect(),
            perception: self.perception,
            detector: self.detector.clone(),
            embedding: self.embedding.clone(),
            state: StateConfig {
                appearance: self.embedding.is_some(),
                min_score: self.min_score,
                tracking: self.tracking.tracking(self.perception, self.min_score)?,
                centroid: CentroidConfig {
                    open_side_margin_m: self.open_side_margin,
                    ..CentroidConfig::default()
                },
                ..StateConfig::default()
            },
            start_radius: self.start_radius,
            starts: if self.fixed_start {
                Starts::Fixed(self.seed)
            } else {
                Starts::Random
            },
            learn,
            options: None,
            appearance_components: self.appearance_components,
            scene: None,
            start_xy: None,
            blob_colours: None,
        })
    }
}

pub fn run(args: LearnArgs) -> anyhow::Result<()> {
    let spec = args.spec()?;
    let mut inputs = vec![args.demo.as_path()];
    inputs.extend(args.detector.as_deref());
    inputs.extend(args.embedding.as_deref());
    io::check_output_apart(&args.out, &inputs)?;
    // Claimed before learning, so an existing or busy --out fails now rather than after it.
    let staged = io::StagedDir::create(&args.out, io::Existing::replace_if(args.overwrite))?;
    let mut s = setup(&spec).with_context(|| format!("setting up from {}", args.demo.display()))?;
    let cfg = &spec.learn;
    // init_lqr holds the tool where a start leaves it: take one start's state.
    let (cost, init) = s.problem(cfg, spec.learn.seed)?;
    eprintln!(
        "learning {} from {}: state {} dims (φ {}), horizon {}, {} rollouts x {} iterations",
        spec.task,
        args.demo.display(),
        s.layout.dim(),
        s.layout.phi_kinds.len(),
        s.horizon,
        cfg.samples,
        cfg.iterations
    );
    let bar = crate::progress::bar(cfg.iterations as u64, "learn");
    let (mut tried, mut passed) = (0usize, 0usize);
    let local = args.local_controllers.map(|controllers| LocalConfig {
        controllers,
        radius: args.local_radius,
        ..LocalConfig::default()
    });
    if let Some(local) = &local {
        local.validate()?;
        let w = learn_wide(&spec, local, &mut |i, r: &IterationRecord| {
            eprintln!(
                "local {i} iteration {}: mean cost {:.4} ± {:.4}, success {}/{}, {:.1} s",
                r.iteration, r.mean_cost, r.std_cost, r.successes, r.rollouts, r.seconds
            );
        })?;
        let records = merged_records(&w.locals);
        save_run(staged.path(), &spec, &w.global, &records)?;
        let summary = save_wide(staged.path(), &s.agent, &w, None)?;
        eprintln!(
            "{} local controllers, {} training rollouts; distilled policy's action gap on each \
             local's start (mean ‖Δu‖ / mean ‖u‖): {:?}",
            summary.controllers, summary.rollouts, summary.action_gap
        );
        staged.commit()?;
        println!("wrote {}", args.out.display());
        return Ok(());
    }
    let (controller, records) =
        learn(&s.agent, cost, init, cfg, &mut |r: &IterationRecord| {
            tried += r.rollouts;
            passed += r.successes;
            bar.suspend(|| {
            eprintln!(
            "iteration {}: mean cost {:.4} ± {:.4}, success {}/{} ({} of {} so far), {:.1} s",
            r.iteration, r.mean_cost, r.std_cost, r.successes, r.rollouts, passed, tried, r.seconds
        )
        });
            bar.inc(1);
        })?;
    bar.finish_and_clear();
    save_run(staged.path(), &spec, &controller, &records)?;
    dreamitate_imitate::run::save_demonstration_track(staged.path(), &s.demo)?;
    // Seed 1 is `evaluate`'s default, so the rendered starts are among the evaluated ones.
    let rendered = write_rendered_rollouts(staged.path(), &s.agent, &controller, args.render, 1)?;
    let staging = staged.path().to_owned();
    staged.commit()?;
    for (path, r) in rendered {
        let v = r.verdict.as_ref();
        let path = path
            .strip_prefix(&staging)
            .map_or(path.clone(), |p| args.out.join(p));
        eprintln!(
            "rendered held-out start {}: success {} → {}",
            r.start & !HELD_OUT_BIT,
            v.is_some_and(|v| v.success),
            path.display()
        );
    }
    println!("wrote {}", args.out.display());
    // The run's page (`dreamitate view RUN`); `evaluate` writes it again with its rollouts.
    println!("{}", dreamitate_report::run::write(&args.out)?.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(clap::Parser)]
    struct LearnCli {
        #[command(flatten)]
        args: LearnArgs,
    }

    #[test]
    fn the_open_side_margin_reaches_the_runs_centroids_and_must_be_positive() {
        let spec = |extra: &[&str]| {
            let mut argv = vec!["learn", "--task", "block-on-block", "--demo", "d"];
            argv.extend(["--out", "o"]);
            argv.extend(extra);
            let a = <LearnCli as clap::Parser>::try_parse_from(argv)
                .map_err(|e| e.to_string())?
                .args;
            a.spec()
                .map(|s| s.state.centroid.open_side_margin_m)
                .map_err(|e| e.to_string())
        };
        assert_eq!(spec(&[]), Ok(None));
        assert_eq!(spec(&["--open-side-margin", "0.015"]), Ok(Some(0.015)));
        for bad in ["0", "-0.01", "NaN", "far"] {
            assert!(spec(&["--open-side-margin", bad]).is_err(), "{bad}");
        }
    }
}

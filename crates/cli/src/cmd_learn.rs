//! `dreamitate learn`: learn a controller for a task from one demonstration episode with PILQR
//! on the object-centric state, and write the run directory.

use anyhow::Context;
use clap::{Args, ValueEnum};
use dreamitate_core::io;
use dreamitate_embed::state::{BlockKind, StateConfig};
use dreamitate_embed::track::{ScoreWeighting, TrackerConfig};
use dreamitate_imitate::agent::{HELD_OUT_BIT, Starts};
use dreamitate_imitate::learn::{IterationRecord, LearnConfig, learn};
use dreamitate_imitate::run::{
    PerceptionKind, RunSpec, save_run, setup, tracker_for, write_rendered_rollouts,
};
use dreamitate_imitate::state::Tracking;
use dreamitate_pilqr::Method;
use dreamitate_pilqr::algorithm::Schedule;
use dreamitate_sim::tasks::TaskKind;
use std::path::PathBuf;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum TrackingArg {
    /// Keep a missed object's last estimate (the paper).
    Hold,
    /// Constant-velocity Kalman filter through gaps.
    Kalman,
}

/// `--score-floor`: the lowest detection score the tracker weighs, or `off` for the hard
/// `--min-score` threshold alone.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoreFloor(Option<f32>);

impl std::str::FromStr for ScoreFloor {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "off" {
            return Ok(Self(None));
        }
        match s.parse::<f32>() {
            Ok(f) if f.is_finite() && f > 0.0 => Ok(Self(Some(f))),
            _ => Err(format!("'{s}' is neither 'off' nor a score > 0")),
        }
    }
}

/// `--carried-std`: how far a carried object may slip against the tool per step (metres), or
/// `off` for the constant-velocity track of every object.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CarriedStd(pub Option<f64>);

impl std::str::FromStr for CarriedStd {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "off" {
            return Ok(Self(None));
        }
        match s.parse::<f64>() {
            Ok(v) if v.is_finite() && v > 0.0 => Ok(Self(Some(v))),
            _ => Err(format!("'{s}' is neither 'off' nor metres > 0")),
        }
    }
}

/// The tracker's score weighting: detections from the floor (the flag's, else the
/// perception's default) up to `min_score` are weighed by score, fully trusted above. Only the
/// detector's scores vary; the segmentation and the blobs score every object 1.
pub fn score_weighting(
    perception: PerceptionKind,
    base: Option<ScoreWeighting>,
    floor: Option<ScoreFloor>,
    min_score: f32,
) -> anyhow::Result<Option<ScoreWeighting>> {
    if perception != PerceptionKind::Detector {
        return Ok(None);
    }
    let floor = match floor {
        Some(ScoreFloor(f)) => f,
        // The perception's default floor never outranks a lower --min-score the user chose.
        None => base.map(|w| w.floor.min(min_score)),
    };
    match floor {
        Some(f) if f > min_score => {
            anyhow::bail!("--score-floor {f} lies above --min-score {min_score}")
        }
        f => Ok(f.map(|floor| ScoreWeighting {
            floor,
            full: min_score,
        })),
    }
}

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
    /// Detector model directory (for --perception detector).
    #[arg(long)]
    detector: Option<PathBuf>,
    /// Appearance embedding directory; without one φ is spatial only.
    #[arg(long)]
    embedding: Option<PathBuf>,
    /// How a missed object is bridged.
    #[arg(long, value_enum, default_value = "kalman")]
    tracking: TrackingArg,
    /// Frames the Kalman filter extrapolates through a gap.
    #[arg(long, default_value_t = 5)]
    max_coast: usize,
    /// Kalman tracking gate in metres per frame since the last accepted measurement: a
    /// detection farther from the track is taken for a false one (0 accepts every detection).
    #[arg(long, default_value_t = 0.08)]
    gate: f64,
    /// Rejected detections in a row after which the Kalman track restarts at the latest one.
    #[arg(long, default_value_t = 3)]
    reacquire_after: usize,
    /// Detections scoring below this count as missed (--perception detector; see
    /// `experiment --help` for what it does per task).
    #[arg(long, default_value_t = 0.5)]
    min_score: f32,
    /// Detections from this score up to --min-score are measurements the Kalman tracker
    /// trusts less as the score falls (noisier, a tighter gate, never a restart) instead of
    /// misses; `off` keeps the hard threshold (default: the perception's, 0.2 for the
    /// detector; see `experiment --help`).
    #[arg(long, value_name = "SCORE|off")]
    score_floor: Option<ScoreFloor>,
    /// Standard deviation (metres) the Kalman tracker assumes for one centroid measurement
    /// (default: the perception's, 2 cm for the detector, 5 mm for the others).
    #[arg(long)]
    measurement_std: Option<f64>,
    /// Standard deviation (metres per step) of a carried object's motion beyond the tool's:
    /// the Kalman tracker moves the object the gripper holds with the tool instead of
    /// extrapolating its velocity; `off` tracks it at constant velocity (default: off; see
    /// `experiment --help`).
    #[arg(long, value_name = "METRES|off")]
    carried_std: Option<CarriedStd>,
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
    /// Trajectory optimiser: pilqr, lqr or pi2.
    #[arg(long, value_parser = parse_method)]
    method: Option<Method>,
    /// Per-step KL bound at the first and last step.
    #[arg(long, num_args = 2, value_names = ["START", "END"])]
    kl_step: Option<Vec<f64>>,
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

fn parse_method(s: &str) -> Result<Method, String> {
    match s {
        "pilqr" => Ok(Method::Pilqr),
        "lqr" => Ok(Method::Lqr),
        "pi2" => Ok(Method::Pi2),
        _ => Err(format!("unknown method '{s}' (pilqr, lqr, pi2)")),
    }
}

impl LearnArgs {
    fn spec(&self) -> anyhow::Result<RunSpec> {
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
            perception: self.perception,
            detector: self.detector.clone(),
            embedding: self.embedding.clone(),
            state: StateConfig {
                appearance: self.embedding.is_some(),
                min_score: self.min_score,
                ..StateConfig::default()
            },
            tracking: match self.tracking {
                TrackingArg::Hold => Tracking::HoldLast,
                TrackingArg::Kalman => {
                    let base = tracker_for(self.perception);
                    Tracking::Kalman(TrackerConfig {
                        max_coast: self.max_coast,
                        gate_m: (self.gate > 0.0).then_some(self.gate),
                        reacquire_after: self.reacquire_after,
                        measurement_std: self.measurement_std.unwrap_or(base.measurement_std),
                        carried_std: self.carried_std.map_or(base.carried_std, |c| c.0),
                        score_weighting: score_weighting(
                            self.perception,
                            base.score_weighting,
                            self.score_floor,
                            self.min_score,
                        )?,
                        ..base
                    })
                }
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
            start_xy: None,
            blob_colours: None,
        })
    }
}

pub fn run(args: LearnArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.gate.is_finite() && args.gate >= 0.0 && args.reacquire_after > 0,
        "--gate must be ≥ 0 metres and --reacquire-after at least 1"
    );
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
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn score_weighting_takes_the_flag_over_the_perceptions_default() {
        let base = Some(ScoreWeighting {
            floor: 0.2,
            full: 0.5,
        });
        let det = PerceptionKind::Detector;
        let w = |floor, min| score_weighting(det, base, floor, min).unwrap();
        assert_eq!(w(None, 0.5), base);
        assert_eq!(w(Some(ScoreFloor(None)), 0.5), None);
        assert_eq!(
            w(Some(ScoreFloor(Some(0.3))), 0.6),
            Some(ScoreWeighting {
                floor: 0.3,
                full: 0.6
            })
        );
        // The default floor gives way to a lower minimum score; an explicit one is refused.
        assert_eq!(
            w(None, 0.1),
            Some(ScoreWeighting {
                floor: 0.1,
                full: 0.1
            })
        );
        assert!(score_weighting(det, base, Some(ScoreFloor(Some(0.3))), 0.1).is_err());
        assert_eq!(
            score_weighting(PerceptionKind::Gt, base, None, 0.5).unwrap(),
            None
        );
    }

    #[test]
    fn carried_std_parses_metres_or_off() {
        assert_eq!("0.003".parse::<CarriedStd>(), Ok(CarriedStd(Some(0.003))));
        assert_eq!("off".parse::<CarriedStd>(), Ok(CarriedStd(None)));
        assert!("0".parse::<CarriedStd>().is_err());
        assert!("-1".parse::<CarriedStd>().is_err());
        assert!("nan".parse::<CarriedStd>().is_err());
    }
}

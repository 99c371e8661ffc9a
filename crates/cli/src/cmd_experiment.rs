//! `dreamitate experiment`: the paper's imitation experiments (IV.B) in simulation, as a list
//! of independent, deterministic jobs ([`dreamitate_experiment`]). Without a job flag the
//! command runs every job on this machine and merges their folders; `--list-jobs` prints the
//! jobs as JSON lines for a cluster to run (docs/sweep.md), `--job ID` runs one, `--merge`
//! builds the report from the jobs' folders. The report, tables and plots are the same either
//! way. Artefacts not given as paths (demonstration, detector, embeddings) are built from
//! nothing by the pipeline's stages ([`dreamitate_pipeline::artefacts`], the quickstart's,
//! which read no ground truth) into OUT/artefacts/, and kept for reruns.

use crate::tracking_args::TrackingArgs;
use anyhow::Context;
use clap::Args;
use dreamitate_detect::Budget;
use dreamitate_experiment::jobs::JobOutcome;
use dreamitate_experiment::{
    ExperimentConfig, Method, RunSettings, TrackingByPerception, jobs, merge, run_all, run_job,
};
use dreamitate_imitate::agent::Split;
use dreamitate_imitate::learn::LearnConfig;
use dreamitate_imitate::run::PerceptionKind;
use dreamitate_imitate::wide::LocalConfig;
use dreamitate_pilqr::algorithm::{Method as Optimizer, Schedule};
use dreamitate_pipeline::{TaskPlan, plan as recipe};
use dreamitate_sim::tasks::{BlackOutSetting, Occlusion, TaskKind};
use std::path::PathBuf;

/// Example: dreamitate experiment --task block-on-block --methods ours,tcn,blob --seeds 5
/// --iterations 3 --out runs/exp-bob (builds the demonstration, detector and embeddings into
/// runs/exp-bob/artefacts/; --demo, --detector, --embedding, --frame-embedding take given ones).
/// On a cluster: the same command with --list-jobs lists the jobs, each runs as the same
/// command with --job ID on a machine that shares OUT, and --merge writes the report
/// (docs/sweep.md).
#[derive(Debug, Args)]
pub struct ExperimentArgs {
    /// Task: block-on-block, block-in-bowl or ring-on-tower.
    #[arg(long)]
    task: TaskKind,
    /// Methods to compare: ours, ours-spatial, tcn, blob, truth. tcn is the frame-wide
    /// time-contrastive baseline: one network embeds the whole frame, letterboxed to a side at
    /// which the objects (the bank's median box) span as many pixels as in ours' object crops,
    /// through a strided stem; it is trained on 100 views of the demonstration (its cameras,
    /// each seen through seeded random zooms, turns and shifts), and its state is the
    /// embedding's leading --appearance-components along the demonstration, weighed by
    /// --frame-weight.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "ours,ours-spatial,tcn,blob"
    )]
    methods: Vec<Method>,
    /// Learning runs per method and detector (seeds 0..S: starts, exploration, dynamics
    /// prior).
    #[arg(long, default_value_t = 5)]
    seeds: u64,
    /// Detectors trained here per task (detector seeds 0..D: their own dreamed images and
    /// weights, and an object embedding on each one's tubes); a method that uses the detector
    /// runs every learning seed with each, so its figures include the spread one detector
    /// instance against another gives. A given --detector counts as one.
    #[arg(long, default_value_t = 3)]
    detector_seeds: u64,
    /// PILQR iterations per run.
    #[arg(long, default_value_t = 3)]
    iterations: usize,
    /// Rollouts per iteration.
    #[arg(long, default_value_t = 15)]
    samples: usize,
    /// Held-out starts the final controller of every run is evaluated on: the first of
    /// --split (the same starts for every method and seed).
    #[arg(long, default_value_t = 20)]
    eval_starts: usize,
    /// The held-out starts to evaluate on: `validation` (what any tuning looks at) or `test`
    /// (the starts reported figures come from). Both are disjoint from every training start.
    #[arg(long, value_enum, default_value = "validation")]
    split: SplitArg,
    /// Demonstration episode. Without one, a demonstration is recorded into
    /// OUT/artefacts/demo: the robot for block-on-block and block-in-bowl, the hand for
    /// ring-on-tower.
    #[arg(long)]
    demo: Option<PathBuf>,
    /// Black-out patches of a recorded demonstration (and so of the rollouts' frames) and of
    /// the detector's clutter demos, COUNT or COUNT,MAX_SIZE, or `none` (default for
    /// block-in-bowl: 4,16; none for the others). A given --demo keeps its own settings.
    #[arg(long, value_name = "COUNT[,MAX_SIZE]|none")]
    blackout: Option<BlackOutSetting>,
    /// Occlusion of a recorded demonstration and of the trials: `partial` (the recipe's
    /// default), `full` (a moving screen hides the carried object completely from the default
    /// camera for observations 4–10, mid-carry) or `full-late` (observations 14–20, the
    /// placement). A given --demo keeps its own setting.
    #[arg(long)]
    occlusion: Option<Occlusion>,
    /// Detector model (for ours); without one it is trained into OUT/artefacts/detector.
    #[arg(long)]
    detector: Option<PathBuf>,
    /// Object time-contrastive embedding (for ours); without one it is trained on the
    /// demonstration into OUT/artefacts/embedding.
    #[arg(long)]
    embedding: Option<PathBuf>,
    /// Frame-wide time-contrastive embedding (for tcn); without one it is trained on the
    /// demonstration into OUT/artefacts/frame-embedding.
    #[arg(long)]
    frame_embedding: Option<PathBuf>,
    /// Budget of a detector trained here, in wall-clock minutes (instead of steps: faster on
    /// a loaded machine, but the detector then depends on the load).
    #[arg(long, conflicts_with = "detector_steps")]
    detector_minutes: Option<f64>,
    /// Budget of a detector trained here, in optimizer steps (the quickstart's; past the
    /// plan's time cap training keeps its last checkpoint and the stage says it was cut short).
    #[arg(long, default_value_t = recipe::DETECTOR_STEPS)]
    detector_steps: u64,
    /// Wall-clock cap (minutes) on a detector trained here, past which it keeps its last
    /// checkpoint. Default none: an experiment's detector reaches its step budget however
    /// loaded the machine is, so its figures do not depend on the load (the quickstart's cap
    /// is there to keep it within its time).
    #[arg(long, value_parser = recipe::parse_cap)]
    detector_max_minutes: Option<f64>,
    /// Extra demonstrations, recorded camera-only and cut into clutter for the detector's
    /// dreaming like the demonstration (0: the demonstration alone, which is all the method
    /// has).
    #[arg(long, default_value_t = 0)]
    extra_demos: usize,
    /// Rounds of re-dreaming on the demonstration after each detector's training (0: none).
    #[arg(long, default_value_t = 0)]
    redream_rounds: usize,
    /// The clutter stage's rule for an object the effector never carries (a bowl, a tower) in
    /// a demonstration frame where the first-round detector loses it at its rest: `skip` the
    /// frame, or take the object to `stays` where it rests and cut the frame's scene and crops
    /// (docs/DESIGN.md, "A resting object lost under the arm"). Default: the task's recipe's.
    /// Artefacts already under OUT/artefacts are reused as they are: give another --out for
    /// another rule.
    #[arg(long, value_name = "skip|stays")]
    lost_rest: Option<dreamitate_pipeline::plan::LostRest>,
    /// The camera the recordings and the rollouts are seen through: ideal, realsense or
    /// kinect (the published error models, `sim demo --help`). Artefacts already under
    /// OUT/artefacts are reused as they are: give another --out for another sensor.
    #[arg(long, default_value = "ideal", value_name = "ideal|realsense|kinect")]
    sensor: dreamitate_core::SensorModel,
    /// The room the recordings and the rollouts are seen in: `flat` (the plain table) or
    /// `textured` (bundled photographs on the table and a back wall, and a light drawn from
    /// the plan's seed, 0): the demonstration,
    /// background, object frames, the truth method's copy, every run's training rollouts and
    /// its held-out starts all in that one room. A given --demo keeps its own room, and
    /// artefacts already under OUT/artefacts are reused as they are: give another --out for
    /// another scene.
    #[arg(long, default_value = "flat", value_name = "flat|textured")]
    scene: dreamitate_sim::surfaces::SceneStyle,
    /// How often the dreamed images of a detector trained here show the task's carried
    /// object held from above by the arm or the hand (default: the task's plan, 0.4; see
    /// `DreamConfig::held_probability`).
    #[arg(long)]
    held_probability: Option<f32>,
    /// Training steps of an embedding trained here.
    #[arg(long, default_value_t = recipe::EMBED_STEPS)]
    embed_steps: usize,
    #[command(flatten)]
    tracking: TrackingArgs,
    /// Fuse φ from the demonstration's first N cameras (1-3), each object from the views
    /// that see it, the same perception in every view; the rollouts look through the same
    /// cameras. Above 1 it needs a --demo recorded through the fixed rig (`sim demo
    /// --cameras N`).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=3))]
    cameras: u64,
    /// Starts, training and held-out, put every object within this distance (metres) of its
    /// place in the demonstration's start: the paper's 10 cm, or wider (up to 0.3), for which
    /// the simulator's own start distribution is widened to cover it.
    #[arg(long, default_value_t = 0.10, value_name = "METRES")]
    start_radius: f64,
    /// Learn K local controllers, each on the starts within --local-radius of one of K cells
    /// of the start region (each with --iterations × --samples rollouts), and evaluate the
    /// global policy distilled from them (guided policy search's supervised step); writes
    /// each run's locals, the nearest-local comparison and wide.json beside it. Default: one
    /// controller, as the paper.
    #[arg(long, value_name = "K")]
    local_controllers: Option<usize>,
    /// Radius (metres) of each local controller's starts around its cell's centre.
    #[arg(long, default_value_t = LocalConfig::default().radius, value_name = "METRES")]
    local_radius: f64,
    /// Weight of φ's appearance entries in the cost relative to the spatial ones (ours).
    #[arg(long, default_value_t = 0.01)]
    appearance_weight: f64,
    /// Principal components of φ's appearance entries kept in the state (ours; 0 keeps all
    /// 32 per object, the paper's state).
    #[arg(long, default_value_t = 2)]
    appearance_components: usize,
    /// Weight of the frame-wide embedding's entries in the cost of the method tcn (its
    /// leading --appearance-components, reduced as ours' appearance; its state has nothing
    /// else, so the weight sets imitation against the action cost).
    #[arg(long, default_value_t = 1.0)]
    frame_weight: f64,
    /// Detections scoring below this count as missed (ours), or, with the tracker's score
    /// floor, are weighed by score.
    #[arg(long, default_value_t = 0.5)]
    min_score: f32,
    /// Weight of the imitation cost's last 4 steps (the step before the release and the
    /// object's fall) relative to the others, GPS's final-step ramp.
    #[arg(long, default_value_t = LearnConfig::default().final_weight)]
    final_weight: f64,
    /// Trajectory optimiser of every run: pilqr (the default), lqr or pi2 (`learn --method`).
    #[arg(long, value_parser = crate::cmd_learn::parse_method)]
    optimizer: Option<Optimizer>,
    /// Per-step KL bound of every run at the first and last step (`learn --kl-step`; default
    /// the learner's, 100 50).
    #[arg(long, num_args = 2, value_names = ["START", "END"])]
    kl_step: Option<Vec<f64>>,
    /// Initial exploration variance per action entry of every run (`learn --init-var`).
    #[arg(long)]
    init_var: Option<f64>,
    /// Sets one field of every run's learner settings (as stored in a run's `run.json`
    /// under `learn`), by its dotted path and a JSON value, e.g.
    /// `hyper.dynamics.prior.strength=10`; repeat for several. Applied after the flags above;
    /// an unknown path or a value of the wrong type is an error.
    #[arg(long, value_name = "PATH=JSON")]
    learner_set: Vec<String>,
    /// Output folder: results.json, results.csv, success.png, cost.png, report.md, runs/,
    /// artefacts/, jobs/ (each job's completion marker). Shared by every job of a sweep.
    #[arg(long)]
    out: PathBuf,
    /// Print the jobs as JSON lines and exit, writing nothing: per job its id, phase (0
    /// shared artefacts, 1 detectors, 2 runs; a job needs only jobs of earlier phases), kind,
    /// the ids it needs, its cores (`cpus`), its folder, and its `command` (this command with
    /// --job ID); last the merge (phase 3). Jobs of one phase run in any order or at once.
    #[arg(long, conflicts_with_all = ["job", "merge"])]
    list_jobs: bool,
    /// Run only the job ID of the list (--list-jobs), into its folder under --out; refused
    /// until the jobs it needs have finished.
    #[arg(long, value_name = "ID", conflicts_with = "merge")]
    job: Option<String>,
    /// Build results.json, results.csv, the plots and report.md from the finished jobs'
    /// folders under --out (a run job without a record is reported as a run that did not
    /// finish).
    #[arg(long)]
    merge: bool,
}

/// `--split`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum SplitArg {
    Validation,
    Test,
}

impl From<SplitArg> for Split {
    fn from(s: SplitArg) -> Self {
        match s {
            SplitArg::Validation => Split::Validation,
            SplitArg::Test => Split::Test,
        }
    }
}

/// The task's plan with the command line's settings, checked before anything is written.
fn plan(a: &ExperimentArgs) -> anyhow::Result<TaskPlan> {
    let mut plan = TaskPlan::for_task(a.task, 0)?;
    if let Some(b) = a.blackout {
        plan.recipe.blackout = b.0;
    }
    if let Some(o) = a.occlusion {
        plan.recipe.occlusion = o;
    }
    plan.set_detector_steps(a.detector_steps)?;
    if let Some(m) = a.detector_minutes {
        plan.detector_budget = Budget::Minutes(m);
    }
    plan.embed_steps = a.embed_steps;
    plan.extra_demos = a.extra_demos;
    plan.redream_rounds = a.redream_rounds;
    if let Some(rule) = a.lost_rest {
        plan.recipe.lost_rest = rule;
    }
    plan.sensor.model = a.sensor;
    plan.scene = a.scene;
    plan.detector_max_minutes = a.detector_max_minutes;
    if let Some(p) = a.held_probability {
        plan.recipe.dream.held_probability = p;
        plan.recipe
            .dream
            .validate()
            .context("--held-probability must be a probability (0 to 1)")?;
    }
    Ok(plan)
}

/// The learner's settings the command line changes from the defaults.
fn learner(a: &ExperimentArgs) -> anyhow::Result<LearnConfig> {
    let mut learn = LearnConfig::default();
    if let Some(m) = a.optimizer {
        learn.hyper.method = m;
    }
    if let Some(k) = &a.kl_step {
        learn.hyper.kl_step = Schedule {
            start: k[0],
            end: k[1],
        };
    }
    if let Some(v) = a.init_var {
        learn.init.init_var = v;
    }
    if a.learner_set.is_empty() {
        return Ok(learn);
    }
    let mut value = serde_json::to_value(&learn)?;
    for set in &a.learner_set {
        set_field(&mut value, set).with_context(|| format!("--learner-set {set}"))?;
    }
    serde_json::from_value(value).context("--learner-set: the settings no longer parse")
}

/// Sets the field at `PATH` of `PATH=JSON` in `value` to the JSON value; the field must exist,
/// so a mistyped path is an error instead of a setting that silently does nothing.
fn set_field(value: &mut serde_json::Value, set: &str) -> anyhow::Result<()> {
    let (path, json) = set
        .split_once('=')
        .ok_or_else(|| anyhow::anyhow!("expected PATH=JSON"))?;
    let new: serde_json::Value =
        serde_json::from_str(json).with_context(|| format!("'{json}' is not JSON"))?;
    let mut at = value;
    for key in path.split('.') {
        at = at
            .as_object_mut()
            .and_then(|m| m.get_mut(key))
            .ok_or_else(|| anyhow::anyhow!("no field '{key}' in '{path}'"))?;
    }
    *at = new;
    Ok(())
}

/// The experiment the arguments describe, checked before anything is written.
fn config(a: &ExperimentArgs) -> anyhow::Result<ExperimentConfig> {
    if a.cameras > 1 && a.demo.is_none() {
        anyhow::bail!(
            "--cameras {} needs a --demo recorded with `sim demo --cameras {}`",
            a.cameras,
            a.cameras
        );
    }
    let plan = plan(a)?;
    let tracking = |p| a.tracking.tracking(p, a.min_score);
    let cfg = ExperimentConfig {
        task: a.task,
        methods: a.methods.clone(),
        seeds: a.seeds,
        detector_seeds: a.detector_seeds,
        iterations: a.iterations,
        samples: a.samples,
        eval_starts: a.eval_starts,
        split: a.split.into(),
        demo: a.demo.clone(),
        detector: a.detector.clone(),
        embedding: a.embedding.clone(),
        frame_embedding: a.frame_embedding.clone(),
        plan,
        runs: RunSettings {
            appearance_weight: a.appearance_weight,
            appearance_components: a.appearance_components,
            frame_weight: a.frame_weight,
            min_score: a.min_score,
            final_weight: a.final_weight,
            learn: learner(a)?,
            tracking: TrackingByPerception {
                detector: tracking(PerceptionKind::Detector)?,
                segmentation: tracking(PerceptionKind::Gt)?,
                blob: tracking(PerceptionKind::Blob)?,
            },
            fused_views: (1..a.cameras as usize).collect(),
            start_radius: a.start_radius,
            local: a.local_controllers.map(|controllers| LocalConfig {
                controllers,
                radius: a.local_radius,
                ..LocalConfig::default()
            }),
        },
        out: a.out.clone(),
    };
    cfg.validate()?;
    Ok(cfg)
}

/// This command line (the program as it was called first) without --list-jobs, with `extra`
/// appended: the command of one job, or of the merge.
fn command_with(extra: &[&str]) -> Vec<String> {
    let mut argv: Vec<String> = std::env::args().filter(|s| s != "--list-jobs").collect();
    argv.extend(extra.iter().map(|s| s.to_string()));
    argv
}

fn list_jobs(cfg: &ExperimentConfig) -> anyhow::Result<()> {
    let list = jobs(cfg)?;
    for job in &list {
        let mut line = serde_json::to_value(job)?;
        line["command"] = serde_json::json!(command_with(&["--job", &job.id]));
        println!("{}", serde_json::to_string(&line)?);
    }
    let merge = serde_json::json!({
        "id": "merge",
        "phase": 3,
        "kind": "merge",
        "needs": list.iter().map(|j| j.id.as_str()).collect::<Vec<_>>(),
        "cpus": 1,
        "out": cfg.out,
        "command": command_with(&["--merge"]),
    });
    println!("{}", serde_json::to_string(&merge)?);
    Ok(())
}

pub fn run(a: ExperimentArgs) -> anyhow::Result<()> {
    let cfg = config(&a)?;
    if a.list_jobs {
        return list_jobs(&cfg);
    }
    let bars = crate::progress::Bars::default();
    // A job creates the folders it writes, once its id and its needs are checked.
    if let Some(id) = &a.job {
        match run_job(&cfg, id, &bars)? {
            JobOutcome::Built => println!("{id}: done"),
            JobOutcome::Run(r) => match &r.error {
                None => println!(
                    "{id}: success per iteration {:?}, held-out {:.2}",
                    r.success, r.heldout_success
                ),
                Some(e) => println!("{id}: the run did not finish: {e}"),
            },
        }
        return Ok(());
    }
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let merged = if a.merge {
        merge(&cfg)?
    } else {
        run_all(&cfg, &bars)?
    };
    if !merged.missing.is_empty() {
        eprintln!(
            "warning: {} run job(s) left no record and are reported as not finished: {}",
            merged.missing.len(),
            merged.missing.join(", ")
        );
    }
    print!("{}", merged.table);
    println!("{}", merged.report.display());
    println!(
        "{}",
        dreamitate_report::experiment::write(&a.out)?.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The experiment's arguments as the binary parses them.
    #[derive(clap::Parser)]
    struct ExperimentCli {
        #[command(flatten)]
        args: ExperimentArgs,
    }

    #[test]
    fn probabilities_and_minutes_are_checked() {
        let parse = |args: &[&str]| {
            let mut argv = vec!["experiment", "--task", "block-on-block", "--out", "x"];
            argv.extend(args);
            <ExperimentCli as clap::Parser>::try_parse_from(argv).map(|c| c.args)
        };
        let held = |p: &str| {
            let a = parse(&["--held-probability", p]).map_err(|e| e.to_string())?;
            let plan = plan(&a).map_err(|e| e.to_string())?;
            Ok::<f32, String>(plan.recipe.dream.held_probability)
        };
        assert_eq!(held("0.4"), Ok(0.4));
        assert_eq!(held("0"), Ok(0.0));
        for bad in ["1.5", "-0.1", "NaN", "often"] {
            assert!(held(bad).is_err(), "{bad}");
        }
        assert_eq!(recipe::parse_cap("12"), Ok(12.0));
        for bad in ["0", "-3", "inf", "NaN", "soon"] {
            assert!(recipe::parse_cap(bad).is_err(), "{bad}");
            assert!(parse(&["--detector-max-minutes", bad]).is_err(), "{bad}");
        }
    }

    #[test]
    fn learner_flags_set_the_runs_learner() {
        let learn = |args: &[&str]| {
            let mut argv = vec!["experiment", "--task", "block-on-block", "--out", "x"];
            argv.extend(args);
            let a = <ExperimentCli as clap::Parser>::try_parse_from(argv)
                .map_err(|e| e.to_string())?
                .args;
            learner(&a).map_err(|e| e.to_string())
        };
        assert_eq!(learn(&[]), Ok(LearnConfig::default()));
        let l = learn(&[
            "--optimizer",
            "lqr",
            "--kl-step",
            "30",
            "15",
            "--init-var",
            "1e-4",
            "--learner-set",
            "hyper.dynamics.prior.strength=10",
            "--learner-set",
            "action_penalty=0.5",
        ])
        .unwrap();
        assert_eq!(l.hyper.method, Optimizer::Lqr);
        assert_eq!((l.hyper.kl_step.start, l.hyper.kl_step.end), (30.0, 15.0));
        assert_eq!(l.init.init_var, 1e-4);
        assert_eq!(
            l.hyper.dynamics.prior.as_ref().map(|p| p.strength),
            Some(10.0)
        );
        assert_eq!(l.action_penalty, 0.5);
        // Everything not named keeps its default.
        assert_eq!(l.reward, LearnConfig::default().reward);
        for bad in [
            "hyper.dynamics.prior.strenght=10",
            "hyper.dynamics.prior.strength",
            "hyper.dynamics.prior.strength=ten",
            "hyper.dynamics.prior.strength=\"ten\"",
        ] {
            assert!(learn(&["--learner-set", bad]).is_err(), "{bad}");
        }
    }
}

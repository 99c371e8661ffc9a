//! `dreamitate embed discriminate`: the paper's reward experiments (Fig. 3 and 4) on one task.
//!
//! Records a demonstration, a correct execution from another start and the task's scripted
//! mistakes from that same start (for ring-on-tower also a correct and wrong executions with a
//! ring of another colour and size), trains the object TCN (per perception source) and the
//! frame-wide TCN on the demonstration, and scores every execution against the demonstration
//! with each state: object-centric appearance only, spatial only, full φ at equal weights and
//! with weights balanced on the demonstration, the frame-wide TCN and the colour blobs.
//! Writes per-step reward plots (PNG), the curves (JSON) and the discrimination table
//! (markdown and JSON). Everything already in the output folder (episodes, models) is reused,
//! so a rerun only redoes what is missing.

use super::load_detector;
use crate::progress;
use anyhow::{Context, bail};
use dreamitate_core::{Episode, io};
use dreamitate_embed::blob::{BlobConfig, ColourBlobs, colours_from_meta};
use dreamitate_embed::discriminate::{Discrimination, balanced_part_weights, discrimination};
use dreamitate_embed::model::{Embedding, EmbeddingKind};
use dreamitate_embed::net::NetConfig;
use dreamitate_embed::perception::{GroundTruth, Perception};
use dreamitate_embed::pipeline::{collect_tubes, states_of_episode, step_rewards};
use dreamitate_embed::plot::{Series, reward_plot};
use dreamitate_embed::reward::RewardConfig;
use dreamitate_embed::state::{BlockKind, FrameState, StateConfig};
use dreamitate_embed::train::{TrainConfig, train};
use dreamitate_embed::tube::CropConfig;
use dreamitate_imitate::run::PerceptionKind;
use dreamitate_sim::demo::{Mistake, MistakePolicy};
use dreamitate_sim::env::{Env, EnvConfig};
use dreamitate_sim::record::{self, Policy, RecordConfig};
use dreamitate_sim::tasks::{ObjectOverride, TaskKind};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Example: dreamitate embed discriminate --task block-on-block --out runs/fig3
///          --detector runs/quickstart/detector/model
#[derive(Debug, clap::Args)]
pub struct DiscriminateArgs {
    /// Task: block-on-block, block-in-bowl or ring-on-tower.
    #[arg(long)]
    task: TaskKind,
    /// Output folder (episodes, models, plots, tables); what is already there is reused.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Seed of the demonstration; the executions start from seed + 1.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Also score every object-centric state with this detector's boxes and masks (and train
    /// an object TCN on its tubes), beside ground-truth masks.
    #[arg(long, value_name = "MODEL")]
    detector: Option<PathBuf>,
    /// Views of the demonstration the object TCN trains on.
    #[arg(long, default_value_t = 3)]
    object_views: usize,
    /// Views of the demonstration the frame-wide TCN trains on (the paper used 100).
    #[arg(long, default_value_t = 12)]
    frame_views: usize,
    /// Frames per simulated second of the demonstration video.
    #[arg(long, default_value_t = 4.0)]
    demo_fps: f64,
    /// Training steps of each TCN.
    #[arg(long, default_value_t = 600)]
    tcn_steps: usize,
    /// Colour (linear RGB) of the other ring for ring-on-tower's generalisation runs.
    #[arg(long, value_name = "R,G,B", default_value = "0.1,0.6,0.15")]
    other_ring_colour: String,
    /// Size factor of the other ring.
    #[arg(long, default_value_t = 1.2)]
    other_ring_scale: f64,
    /// Observations scoring below this count as missed.
    #[arg(long, default_value_t = 0.5)]
    min_score: f32,
    #[command(flatten)]
    tracking: crate::tracking_args::TrackingArgs,
}

/// One execution to record and score.
struct Execution {
    name: String,
    mistake: Option<Mistake>,
    other_ring: bool,
}

impl Execution {
    fn correct_name(&self) -> &'static str {
        if self.other_ring {
            "correct-other-ring"
        } else {
            "correct"
        }
    }
}

fn executions(task: TaskKind) -> Vec<Execution> {
    let rings = if task == TaskKind::RingOnTower {
        vec![false, true]
    } else {
        vec![false]
    };
    let mut out = Vec::new();
    for other_ring in rings {
        let suffix = if other_ring { "-other-ring" } else { "" };
        out.push(Execution {
            name: format!("correct{suffix}"),
            mistake: None,
            other_ring,
        });
        for m in Mistake::for_task(task) {
            out.push(Execution {
                name: format!("{m}{suffix}"),
                mistake: Some(m),
                other_ring,
            });
        }
    }
    out
}

/// One row of the discrimination table.
#[derive(Debug, Serialize)]
struct Row {
    task: String,
    perception: String,
    state: String,
    correct: String,
    wrong: String,
    /// The figures (`score` is the discrimination), absent where `note` says why.
    result: Option<Discrimination>,
    /// Why the row has no figures (an object never seen, …).
    note: Option<String>,
}

/// Where a variant's φ comes from: a perception's objects, or the frame-wide encoder's
/// embedding of the whole frame (no objects, no perception).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Source {
    Objects(PerceptionKind),
    WholeFrame,
}

impl Source {
    fn name(self) -> &'static str {
        match self {
            Source::Objects(p) => p.name(),
            Source::WholeFrame => "own",
        }
    }
}

/// A way of turning an episode into φ.
struct Variant<'a> {
    source: Source,
    name: &'static str,
    embedding: Option<&'a Embedding>,
    state: StateConfig,
    reward: RewardConfig,
}

pub fn run(a: DiscriminateArgs) -> anyhow::Result<()> {
    if a.object_views == 0 || a.frame_views < a.object_views {
        bail!("--object-views must be at least 1 and at most --frame-views");
    }
    let out = &a.out;
    std::fs::create_dir_all(out.join("episodes"))
        .with_context(|| format!("creating {}", out.display()))?;
    let demo = record_demo(&a)?;
    let runs = executions(a.task);
    let mut episodes = BTreeMap::new();
    for e in &runs {
        episodes.insert(e.name.clone(), record_execution(&a, e)?);
    }
    let labels = demo.meta().labels.clone();
    let object_tcn = |perception: PerceptionKind| -> anyhow::Result<Embedding> {
        let dir = out
            .join("models")
            .join(format!("tcn-{}", perception.name()));
        train_or_load(
            &a,
            &dir,
            &demo,
            EmbeddingKind::ObjectTubes,
            perception,
            &labels,
        )
    };
    let tcn_gt = object_tcn(PerceptionKind::Gt)?;
    let tcn_det = a
        .detector
        .as_ref()
        .map(|_| object_tcn(PerceptionKind::Detector))
        .transpose()?;
    let frame_wide = train_or_load(
        &a,
        &out.join("models").join("frame-wide"),
        &demo,
        EmbeddingKind::FrameWide,
        PerceptionKind::Gt,
        &labels,
    )?;

    let state = |appearance: bool, spatial: bool, perception| -> anyhow::Result<StateConfig> {
        Ok(StateConfig {
            appearance,
            spatial,
            min_score: a.min_score,
            tracking: a.tracking.tracking(perception, a.min_score)?,
            ..StateConfig::default()
        })
    };
    let mut variants: Vec<Variant> = Vec::new();
    for (perception, tcn) in [
        (PerceptionKind::Gt, Some(&tcn_gt)),
        (PerceptionKind::Detector, tcn_det.as_ref()),
    ] {
        let Some(tcn) = tcn else { continue };
        for (name, app, sp) in [
            ("appearance", true, false),
            ("spatial", false, true),
            ("full", true, true),
            ("full-balanced", true, true),
        ] {
            variants.push(Variant {
                source: Source::Objects(perception),
                name,
                embedding: app.then_some(tcn),
                state: state(app, sp, perception)?,
                reward: RewardConfig::default(),
            });
        }
    }
    variants.push(Variant {
        source: Source::WholeFrame,
        name: "frame-wide-tcn",
        embedding: Some(&frame_wide),
        state: state(true, false, PerceptionKind::Gt)?,
        reward: RewardConfig::default(),
    });
    variants.push(Variant {
        source: Source::Objects(PerceptionKind::Blob),
        name: "colour-blob",
        embedding: None,
        state: state(false, true, PerceptionKind::Blob)?,
        reward: RewardConfig::default(),
    });

    let plots = out.join("plots");
    std::fs::create_dir_all(&plots)?;
    let mut rows = Vec::new();
    let mut curves_json = serde_json::Map::new();
    let mut weights_json = serde_json::Map::new();
    let bar = progress::bar(variants.len() as u64, "scoring");
    for v in &mut variants {
        let key = format!("{}-{}", v.source.name(), v.name);
        // The frame-wide encoder asks for no objects; any perception serves.
        let perception = match v.source {
            Source::Objects(p) => p,
            Source::WholeFrame => PerceptionKind::Gt,
        };
        let perceive = |ep: &Episode| -> anyhow::Result<Box<dyn Perception>> {
            perception_for(perception, ep, &demo, &labels, a.detector.as_deref())
        };
        let states = |ep: &Episode, v: &Variant| -> anyhow::Result<Vec<FrameState>> {
            let mut p = perceive(ep)?;
            Ok(states_of_episode(
                v.embedding,
                &ep.recording(),
                0,
                &labels,
                &v.state,
                p.as_mut(),
            )?)
        };
        let demo_states = match states(&demo, v) {
            Ok(s) => s,
            Err(e) => {
                let note = format!("demonstration: {e:#}");
                tracing::warn!("{key}: {note}");
                for e in runs.iter().filter(|e| e.mistake.is_some()) {
                    rows.push(row(&a, v, e, None, Some(note.clone())));
                }
                bar.inc(1);
                continue;
            }
        };
        if v.name == "full-balanced" {
            let w = balanced_part_weights(&demo_states, BlockKind::Appearance)?;
            weights_json.insert(key.clone(), serde_json::to_value(&w)?);
            v.reward.block_weights = w;
        }
        let mut curves: BTreeMap<String, Result<Vec<f64>, String>> = BTreeMap::new();
        for e in &runs {
            let r = states(&episodes[&e.name], v)
                .and_then(|s| Ok(step_rewards(&v.reward, &labels, &demo_states, &s)?))
                .map(|steps| steps.iter().map(|s| s.reward).collect::<Vec<f64>>())
                .map_err(|err| format!("{}: {err:#}", e.name));
            curves.insert(e.name.clone(), r);
        }
        for e in runs.iter().filter(|e| e.mistake.is_some()) {
            let (c, w) = (&curves[e.correct_name()], &curves[&e.name]);
            let (result, note) = match (c, w) {
                (Ok(c), Ok(w)) => match discrimination(c, w) {
                    Ok(d) => (Some(d), None),
                    Err(err) => (None, Some(err.to_string())),
                },
                (Err(err), _) | (_, Err(err)) => (None, Some(err.clone())),
            };
            rows.push(row(&a, v, e, result, note));
        }
        let ok: Vec<(&String, &Vec<f64>)> = curves
            .iter()
            .filter_map(|(n, c)| c.as_ref().ok().map(|c| (n, c)))
            .collect();
        if !ok.is_empty() {
            let series: Vec<Series> = ok
                .iter()
                .map(|(n, c)| Series { name: n, values: c })
                .collect();
            reward_plot(
                &format!("{} / {} ({})", a.task, v.name, v.source.name()),
                "control step",
                "reward (Eq. 1)",
                &series,
            )
            .write_png(&plots.join(format!("{key}.png")))?;
        }
        curves_json.insert(
            key,
            serde_json::Value::Object(
                curves
                    .iter()
                    .map(|(n, c)| {
                        let v = match c {
                            Ok(c) => serde_json::json!(c),
                            Err(e) => serde_json::json!({ "error": e }),
                        };
                        (n.clone(), v)
                    })
                    .collect(),
            ),
        );
        bar.inc(1);
    }
    bar.finish_and_clear();
    io::write_json(
        &out.join("discrimination.json"),
        &serde_json::json!({
            "task": a.task.name(),
            "rows": rows,
            "balanced_weights": weights_json,
            "training": {
                "tcn-gt": tcn_gt.config.training,
                "tcn-detector": tcn_det.as_ref().map(|e| &e.config.training),
                "frame-wide": frame_wide.config.training,
            },
        }),
    )?;
    io::write_json(&out.join("curves.json"), &curves_json)?;
    let md = markdown(&rows);
    io::write_atomic(&out.join("discrimination.md"), md.as_bytes())?;
    print!("{md}");
    println!(
        "plots in {}, table in {}",
        plots.display(),
        out.join("discrimination.md").display()
    );
    Ok(())
}

fn row(
    a: &DiscriminateArgs,
    v: &Variant,
    e: &Execution,
    result: Option<Discrimination>,
    note: Option<String>,
) -> Row {
    Row {
        task: a.task.name().into(),
        perception: v.source.name().into(),
        state: v.name.into(),
        correct: e.correct_name().into(),
        wrong: e.name.clone(),
        result,
        note,
    }
}

fn markdown(rows: &[Row]) -> String {
    let mut s = String::from(
        "| task | perception | state | correct vs wrong | mean R correct | mean R wrong | gap | spread | discrimination |\n|---|---|---|---|---:|---:|---:|---:|---:|\n",
    );
    for r in rows {
        let figures = match &r.result {
            Some(d) => format!(
                "{:.4e} | {:.4e} | {:.4e} | {:.4e} | {:.2}",
                d.correct.mean, d.wrong.mean, d.gap, d.spread, d.score
            ),
            None => format!(
                "– | – | – | – | n/a ({})",
                r.note.as_deref().unwrap_or("no result")
            ),
        };
        s.push_str(&format!(
            "| {} | {} | {} | {} vs {} | {figures} |\n",
            r.task, r.perception, r.state, r.correct, r.wrong
        ));
    }
    s
}

/// Boxes and masks for one episode: ground truth, the detector, or colour blobs with the
/// demonstration's colours (the blob baseline knows only what the object bank showed it, so
/// a ring of another colour is not its ring).
fn perception_for(
    kind: PerceptionKind,
    ep: &Episode,
    demo: &Episode,
    labels: &[String],
    detector: Option<&Path>,
) -> anyhow::Result<Box<dyn Perception>> {
    Ok(match kind {
        PerceptionKind::Detector => Box::new(load_detector(
            detector.context("the detector variant needs --detector")?,
        )?),
        PerceptionKind::Blob => Box::new(ColourBlobs::new(
            colours_from_meta(demo.meta(), labels)?,
            BlobConfig::default(),
        )?),
        PerceptionKind::Gt => Box::new(GroundTruth::new(ep.clone())),
    })
}

fn env_config(a: &DiscriminateArgs, other_ring: bool) -> anyhow::Result<EnvConfig> {
    let mut cfg = EnvConfig::default();
    if other_ring {
        let parts: Vec<f32> = a
            .other_ring_colour
            .split(',')
            .map(|x| x.trim().parse::<f32>())
            .collect::<Result<_, _>>()
            .context("--other-ring-colour: R,G,B must be numbers")?;
        let [r, g, b] = parts[..] else {
            bail!("--other-ring-colour: expected three numbers R,G,B");
        };
        cfg.options.overrides.insert(
            "ring".into(),
            ObjectOverride {
                colour: Some([r, g, b]),
                scale: Some(a.other_ring_scale),
                texture: None,
            },
        );
    }
    Ok(cfg)
}

/// The episode in `dir`, recorded by `record` unless an earlier run left it there, once its
/// success test says `want`. A reused episode is checked as a new one is, so an episode that
/// failed the check once is refused again instead of being scored on the next run.
fn recorded(
    dir: &Path,
    want: bool,
    record: impl FnOnce() -> anyhow::Result<record::Summary>,
) -> anyhow::Result<Episode> {
    let summary = if dir.join("episode.json").exists() {
        record::Summary::of(Episode::open(dir)?.meta())
    } else {
        record()?
    };
    summary.expect_success(want)?;
    Ok(Episode::open(dir)?)
}

fn record_demo(a: &DiscriminateArgs) -> anyhow::Result<Episode> {
    let dir = a.out.join("episodes").join("demo");
    let rec = RecordConfig {
        views: a.frame_views,
        fps: Some(a.demo_fps),
        overwrite: true,
        ..RecordConfig::default()
    };
    recorded(&dir, true, || {
        let cfg = env_config(a, false)?;
        Ok(record::record_demo(
            a.task,
            &cfg,
            a.seed,
            &rec,
            &dir,
            &|_, _| {},
        )?)
    })
    .with_context(|| format!("the demonstration (seed {})", a.seed))
}

fn record_execution(a: &DiscriminateArgs, e: &Execution) -> anyhow::Result<Episode> {
    let dir = a.out.join("episodes").join(&e.name);
    let rec = RecordConfig {
        overwrite: true,
        ..RecordConfig::default()
    };
    let seed = a.seed + 1;
    recorded(&dir, e.mistake.is_none(), || {
        let cfg = env_config(a, e.other_ring)?;
        Ok(match e.mistake {
            None => record::record_demo(a.task, &cfg, seed, &rec, &dir, &|_, _| {})?,
            Some(m) => {
                let mut mistake = MistakePolicy::new(m, a.task)?;
                let name = mistake.name();
                let mut act = |env: &Env| mistake.action(env);
                let mut policy = Policy::new(name, &mut act);
                record::record_policy(a.task, &cfg, seed, &rec, &dir, &mut policy, &|_, _| {})?
            }
        })
    })
    .with_context(|| format!("execution {}", e.name))
}

/// Trains a TCN on the demonstration (object tubes from `perception` on the first
/// `--object-views` views, or whole frames of all `--frame-views`), or loads the one trained
/// before.
fn train_or_load(
    a: &DiscriminateArgs,
    dir: &Path,
    demo: &Episode,
    kind: EmbeddingKind,
    perception: PerceptionKind,
    labels: &[String],
) -> anyhow::Result<Embedding> {
    if dir.join("embedding.json").exists() {
        return Ok(Embedding::load(dir)?);
    }
    let crop = CropConfig::default();
    let object = kind == EmbeddingKind::ObjectTubes;
    let tubes = collect_tubes(
        &[demo.recording()],
        kind,
        if object { labels } else { &[] },
        &crop,
        a.min_score,
        &mut |_| {
            perception_for(perception, demo, demo, labels, a.detector.as_deref())
                .map_err(|e| dreamitate_embed::EmbedError::Config(format!("{e:#}")))
        },
    )?;
    let views = if object {
        a.object_views
    } else {
        a.frame_views
    };
    let tubes: Vec<_> = tubes.into_iter().filter(|t| t.view < views).collect();
    let config = TrainConfig {
        steps: a.tcn_steps,
        seed: a.seed,
        ..TrainConfig::default()
    };
    let what = if object {
        "object TCN"
    } else {
        "frame-wide TCN"
    };
    let bar = progress::TrainingBar::new(what);
    let trained = train(
        &tubes,
        &[],
        kind,
        if object { labels.to_vec() } else { Vec::new() },
        NetConfig::default(),
        crop,
        &config,
        perception.name(),
        &mut |step, loss| {
            bar.step(step as u64 + 1, Some(a.tcn_steps as u64), f64::from(loss));
            std::ops::ControlFlow::Continue(())
        },
    )?;
    bar.finish();
    trained.embedding.save(dir)?;
    let s = &trained.embedding.config.training;
    tracing::info!(
        "{what} ({}): {} steps on {} tubes in {:.1} s, loss {:.3} → {:.3}, time-order accuracy {:.3}",
        perception.name(),
        s.steps,
        s.tubes,
        s.seconds,
        s.first_loss,
        s.final_loss,
        s.train_order_accuracy
    );
    Ok(trained.embedding)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_episode_that_failed_its_check_is_refused_again_when_reused() {
        let tmp = std::env::temp_dir().join(format!("discriminate-reuse-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        let dir = tmp.join("beside");
        let rec = RecordConfig {
            width: 64,
            height: 48,
            ..RecordConfig::default()
        };
        let task = TaskKind::BlockOnBlock;
        let record_mistake = || -> anyhow::Result<record::Summary> {
            let mut mistake = MistakePolicy::new(Mistake::Beside, task)?;
            let mut act = |env: &Env| mistake.action(env);
            let mut policy = Policy::new("mistake-beside", &mut act);
            let cfg = EnvConfig::default();
            Ok(record::record_policy(
                task,
                &cfg,
                4,
                &rec,
                &dir,
                &mut policy,
                &|_, _| {},
            )?)
        };
        // Taken for a correct execution, the mistake is refused, but its episode stays.
        let first = recorded(&dir, true, record_mistake)
            .unwrap_err()
            .to_string();
        assert!(first.contains("says failure, expected success"), "{first}");
        assert!(dir.join("episode.json").exists());
        // The next run reuses it without recording and refuses it the same way.
        let again = recorded(&dir, true, || {
            panic!("a reused episode is not recorded again")
        })
        .unwrap_err()
        .to_string();
        assert_eq!(again, first);
        let ep = recorded(&dir, false, || panic!("not recorded again")).unwrap();
        assert_eq!(ep.meta().success, Some(false));
        std::fs::remove_dir_all(&tmp).unwrap();
    }
}

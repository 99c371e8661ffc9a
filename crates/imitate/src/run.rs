//! A learning run as files: what it was set up with (`run.json`), the learned controller
//! (`controller.json`), per-iteration statistics (`iterations.json`, `iterations.csv`) and
//! held-out evaluations (`evaluation.json`); and the wiring from those settings to a simulated
//! robot, a perception source, φ and the PILQR agent.

use crate::agent::{
    HELD_OUT_BIT, ImitationAgent, RobotFactory, RolloutRecord, Starts, held_out_start,
    run_mean_rendered,
};
use crate::demo::Demonstration;
use crate::error::{ImitateError, Result};
use crate::learn::{IterationRecord, LearnConfig, imitation_cost, initial_controller};
use crate::perceive::{Detected, ObjectSource, SegmentationTruth};
use crate::reduce::PhiReduction;
use crate::robot::{Robot, SimRobot, StartRegion};
use crate::sheet::contact_sheet;
use crate::state::{PhiConfig, PhiModel, StateLayout};
use dreamitate_core::{Episode, RgbImage, io};
use dreamitate_detect::Detector;
use dreamitate_embed::blob::{BlobColour, BlobConfig, ColourBlobs, colours_from_meta};
use dreamitate_embed::model::{Embedding, EmbeddingKind};
use dreamitate_embed::state::StateConfig;
use dreamitate_embed::track::{ScoreWeighting, TrackerConfig};
use dreamitate_pilqr::LinearGaussianController;
use dreamitate_pilqr::cost::SumCost;
use dreamitate_sim::env::{Env, EnvConfig};
use dreamitate_sim::surfaces::SceneStyle;
use dreamitate_sim::tasks::{TaskKind, TaskOptions};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Where object observations come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PerceptionKind {
    /// The sensor's instance segmentation (simulation ground truth).
    Gt,
    /// Colour thresholding with the demonstration's recorded object colours.
    Blob,
    /// The trained detector.
    Detector,
}

impl PerceptionKind {
    /// The name the command line and reports use.
    pub fn name(self) -> &'static str {
        match self {
            Self::Gt => "gt",
            Self::Blob => "blob",
            Self::Detector => "detector",
        }
    }
}

impl std::fmt::Display for PerceptionKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for PerceptionKind {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "gt" => Ok(Self::Gt),
            "blob" => Ok(Self::Blob),
            "detector" => Ok(Self::Detector),
            _ => Err(format!("unknown perception '{s}' (gt, blob, detector)")),
        }
    }
}

/// Lowest detection score the detector's tracker weighs (see [`tracker_for`]).
pub const DETECTOR_SCORE_FLOOR: f32 = 0.2;

/// How far (metres per step) the detector's tracker lets a carried object slip against the
/// tool (see [`tracker_for`] and `TrackerConfig::carried_std`).
pub const DETECTOR_CARRIED_STD_M: f64 = 0.003;

/// The tracker for a perception: its measurement noise is the perception's. The sensor's
/// segmentation gives centroids good to a few millimetres (the tracker's default); the
/// detector's boxes are coarser (φ's spatial part along Block-on-Block's demonstration lies a
/// median 23–25 mm from the segmentation's), and a filter that trusts them as if they were
/// exact passes their jitter into the state and the demonstration's targets. Measured on
/// Block-on-Block (ours, the same detector and embedding, 3 updates, 5 seeds, 20 held-out
/// starts): measurement std 5 mm → 34 ± 8 % held-out, 10 mm → 50 ± 26 %, 20 mm → 64 ± 36 %,
/// 40 mm → 63 ± 22 %.
///
/// The detector's detections from a score of 0.2 up to the minimum score are weighed by score
/// rather than dropped. In the 30° view with the pipeline's 2,400-step detectors (5 seeds, 3
/// updates, 20 held-out starts, the same artefacts) the hard threshold → weighting gave
/// Block-in-Bowl 85 ± 11 → 93 ± 4 % and Block-on-Block 73 ± 14 → 68 ± 27 %; with 1,500-step
/// detectors Block-in-Bowl 62 ± 21 → 86 ± 10 %, Ring-on-Tower 88 ± 17 → 93 ± 7 %,
/// Block-on-Block 80 ± 24 → 73 ± 22 %. The Block-on-Block losses lie within its seed spread;
/// the Block-in-Bowl gains do not.
///
/// The object the gripper holds moves with the tool ([`DETECTOR_CARRIED_STD_M`]): with the
/// detector a constant-velocity track lags every start and overshoots every stop of the arm
/// (Block-on-Block's held red cube: tracked error sd 7, 7, 6 mm per axis against 4, 5, 3 mm
/// raw, 2, 5, 2 mm following the tool). 30° view, the pipeline's 2,400-step artefacts, 10 seeds,
/// 3 updates, 20 held-out starts, φ without appearance (the default of `experiment`), constant
/// velocity → carried: Block-on-Block 74 ± 23 → 86 ± 21 %; with appearance Block-on-Block
/// 68 ± 29 → 68 ± 34 %, Block-in-Bowl 90 ± 8 → 90 ± 8 %, Ring-on-Tower 90 ± 14 → 96 ± 9 %,
/// and the dynamics' one-step error on φ's spatial part (median over seeds) 0.47 → 0.33,
/// 0.80 → 0.57 and 0.27 → 0.15.
pub fn tracker_for(perception: PerceptionKind) -> TrackerConfig {
    match perception {
        PerceptionKind::Detector => TrackerConfig {
            measurement_std: 0.02,
            carried_std: Some(DETECTOR_CARRIED_STD_M),
            score_weighting: Some(ScoreWeighting {
                floor: DETECTOR_SCORE_FLOOR,
                full: StateConfig::default().min_score,
            }),
            ..TrackerConfig::default()
        },
        PerceptionKind::Gt | PerceptionKind::Blob => TrackerConfig::default(),
    }
}

/// Everything a run was set up with (`run.json`).
///
/// φ's tracking setting is `state.tracking`. A `run.json` written before that was the one
/// setting also has a `tracking` beside `state`, the setting the run's φ was measured with
/// (`state.tracking` was then unused): reading such a file takes it (see the `Deserialize`
/// impl).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(remote = "Self")]
pub struct RunSpec {
    pub task: TaskKind,
    pub demo: PathBuf,
    /// View of the demonstration that φ is measured in.
    pub view: usize,
    /// Other views of the demonstration fused with `view`'s per object (a fixed rig of
    /// several cameras, see `dreamitate_embed::fuse`); the rollouts look through the same
    /// cameras. Empty: one camera.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub fused_views: Vec<usize>,
    pub perception: PerceptionKind,
    pub detector: Option<PathBuf>,
    /// Appearance embedding; without one φ is spatial only.
    pub embedding: Option<PathBuf>,
    pub state: StateConfig,
    /// Starts lie within this radius of the demonstration's (metres).
    pub start_radius: f64,
    /// Learn from one start (the paper's protocol) or from a new start per rollout.
    pub starts: Starts,
    pub learn: LearnConfig,
    /// The simulated scene's options (distractors, occluders, black-out); `None` takes the
    /// demonstration's, so rollouts see the scene the demonstration was recorded in.
    #[serde(default)]
    pub options: Option<TaskOptions>,
    /// Reference (x, y) of each task object around which simulated starts are drawn (within
    /// `start_radius`); `None` takes the demonstration's object records where it has them (a
    /// simulated episode with ground truth). The pipeline gives the position the simulator
    /// set the demonstration's objects at, as a person would set up the scene again.
    #[serde(default)]
    pub start_xy: Option<Vec<[f64; 2]>>,
    /// The blob baseline's reference colour per label (what the object bank showed it);
    /// `None` takes a simulated episode's record of its objects' colours.
    #[serde(default)]
    pub blob_colours: Option<Vec<BlobColour>>,
    /// Keep only this many principal components of φ's appearance entries (see
    /// [`crate::reduce`]), or of the frame-wide baseline's frame embedding; `None` keeps them
    /// all (the paper's state).
    #[serde(default)]
    pub appearance_components: Option<usize>,
    /// The room the rollouts are seen in; `None` takes the demonstration's record of it
    /// ([`scene_of`]), which a camera-only recording does not keep (it reads as flat): a
    /// pipeline that recorded a textured demonstration camera-only names its room here, so
    /// trials are set up in the room the demonstration was recorded in. Left out of `run.json`
    /// when `None`, as every run written before the field was.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene: Option<Room>,
}

/// A simulated room: the scene style and the seed its photographs and light are drawn from
/// (`dreamitate_sim::surfaces`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Room {
    pub style: SceneStyle,
    pub seed: u64,
}

impl Serialize for RunSpec {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        RunSpec::serialize(self, s)
    }
}

impl<'de> Deserialize<'de> for RunSpec {
    /// The derived reading, after a top-level `tracking` of an earlier build (the setting
    /// its φ used) has replaced `state.tracking`.
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        use serde::de::Error;
        let mut v = serde_json::Value::deserialize(d)?;
        if let Some(map) = v.as_object_mut()
            && let Some(tracking) = map.remove("tracking")
        {
            let state = map
                .get_mut("state")
                .and_then(serde_json::Value::as_object_mut)
                .ok_or_else(|| D::Error::missing_field("state"))?;
            state.insert("tracking".into(), tracking);
        }
        RunSpec::deserialize(v).map_err(D::Error::custom)
    }
}

/// The scene options a simulated episode was recorded with (`episode.json`'s `extra`), the
/// defaults for what it does not record.
pub fn task_options_of(episode: &Episode) -> TaskOptions {
    let extra = &episode.meta().extra;
    let mut o = TaskOptions::default();
    if let Some(n) = extra.get("distractors").and_then(|v| v.as_u64()) {
        o.distractors = n as usize;
    }
    if let Some(b) = extra.get("occluders").and_then(|v| v.as_bool()) {
        o.occluders = Some(b);
    }
    if let Some(occlusion) = extra
        .get("occlusion")
        .and_then(|v| v.as_str())
        .and_then(|v| v.parse().ok())
    {
        o.occlusion = occlusion;
    }
    if let Some(b) = extra
        .get("blackout")
        .and_then(|v| serde_json::from_value(v.clone()).ok())
    {
        o.blackout = b;
    }
    o
}

/// The scene a simulated episode was recorded in (`episode.json`'s `extra.scene`, flat where
/// absent) and the seed its photographs and light were drawn from (`extra.scene_seed` where
/// it was recorded in another episode's room, else its own seed).
pub fn scene_of(episode: &Episode) -> (SceneStyle, u64) {
    let meta = episode.meta();
    let style = meta
        .extra
        .get("scene")
        .and_then(|v| v.as_str())
        .and_then(|v| v.parse().ok())
        .unwrap_or(SceneStyle::Flat);
    let seed = meta.extra.get("scene_seed").and_then(|v| v.as_u64());
    (style, seed.or(meta.seed).unwrap_or(0))
}

/// A ready-to-run imitation problem.
pub struct Setup {
    pub agent: ImitationAgent,
    pub demo: Demonstration,
    pub layout: StateLayout,
    /// Learner steps: the episode's control steps plus the final state.
    pub horizon: usize,
}

impl Setup {
    /// The imitation cost against the demonstration and the initial controller holding the
    /// tool where `start` leaves it: what every learning run derives from a setup, in one
    /// place so `learn` and the quickstart cannot drift apart.
    pub fn problem(
        &mut self,
        cfg: &LearnConfig,
        start: u64,
    ) -> Result<(SumCost, LinearGaussianController)> {
        let cost = imitation_cost(
            &self.layout,
            &self.demo.aligned_phi(self.horizon),
            &cfg.reward,
            cfg.action_penalty,
            (cfg.final_weight, cfg.final_steps),
        )?;
        let x0 = self.agent.reset_to(start)?;
        let init = initial_controller(&cfg.init, &x0, self.horizon)?;
        Ok((cost, init))
    }
}

fn source_of(spec: &RunSpec, episode: &Episode) -> Result<Box<dyn ObjectSource>> {
    Ok(match spec.perception {
        PerceptionKind::Gt => Box::new(SegmentationTruth),
        PerceptionKind::Blob => {
            let colours = match &spec.blob_colours {
                Some(c) => c.clone(),
                None => colours_from_meta(episode.meta(), &episode.meta().labels)?,
            };
            Box::new(ColourBlobs::new(colours, BlobConfig::default())?)
        }
        PerceptionKind::Detector => {
            let dir = spec.detector.as_ref().ok_or_else(|| {
                ImitateError::Config("detector perception needs --detector MODEL".into())
            })?;
            Box::new(Detected(Arc::new(Detector::load(dir)?)))
        }
    })
}

/// Per step of `spec`'s demonstration, how far φ's spatial part measured with `spec`'s
/// perception lies from the one the episode's segmentation gives (metres; see
/// [`crate::diagnose::demonstration_spatial_error`]).
pub fn demonstration_perception_error(spec: &RunSpec) -> Result<Vec<f64>> {
    let episode = Episode::open(&spec.demo)?;
    let source = source_of(spec, &episode)?;
    crate::diagnose::demonstration_spatial_error(
        &spec.demo,
        &spec.views(),
        &episode.meta().labels,
        &spec.state,
        source.as_ref(),
    )
}

impl RunSpec {
    /// The demonstration's views φ is measured in: `view`, then the fused ones.
    pub fn views(&self) -> Vec<usize> {
        std::iter::once(self.view)
            .chain(self.fused_views.iter().copied())
            .collect()
    }

    /// The input paths the run reads: demonstration, detector, embedding.
    fn paths_mut(&mut self) -> impl Iterator<Item = &mut PathBuf> {
        std::iter::once(&mut self.demo)
            .chain(self.detector.as_mut())
            .chain(self.embedding.as_mut())
    }

    /// Fails on a path that is not text: `run.json` keeps paths as JSON strings, and a run
    /// that could not record its inputs should fail before it trains, not after.
    pub fn check_paths(&self) -> Result<()> {
        self.clone()
            .paths_mut()
            .try_for_each(|p| absolute_text_path(p).map(|_| ()))
    }

    /// The spec as `run.json` in `dir` stores it: each input path relative to `dir`, so a run
    /// folder moved or copied together with its inputs (a results tree, another machine)
    /// still names them. A path with no relative form (another drive) stays absolute.
    fn relative_to(&self, dir: &Path) -> Result<RunSpec> {
        let base = absolute_text_path(dir)?;
        let mut spec = self.clone();
        for p in spec.paths_mut() {
            let abs = absolute_text_path(p)?;
            *p = pathdiff::diff_paths(&abs, &base).unwrap_or(abs);
        }
        Ok(spec)
    }

    /// The inverse of [`Self::relative_to`]: relative paths resolved against `dir`; absolute
    /// ones (runs written before paths were relative) kept.
    fn resolved_in(mut self, dir: &Path) -> RunSpec {
        for p in self.paths_mut() {
            if p.is_relative() {
                *p = lexically_normal(&dir.join(&*p));
            }
        }
        self
    }
}

/// `p` with each `dir/..` pair removed, as [`RunSpec::relative_to`] wrote it (its `..` steps
/// are lexical, so they are undone lexically rather than through links on disk).
fn lexically_normal(p: &Path) -> PathBuf {
    use std::path::Component;
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            Component::ParentDir
                if matches!(out.components().next_back(), Some(Component::Normal(_))) =>
            {
                out.pop();
            }
            Component::CurDir => {}
            c => out.push(c),
        }
    }
    out
}

/// `p` made absolute against the working folder; an error for a path that is not text
/// (`run.json` keeps paths as JSON strings).
fn absolute_text_path(p: &Path) -> Result<PathBuf> {
    let bad = |message: String| ImitateError::Run {
        path: p.to_owned(),
        message,
    };
    if p.to_str().is_none() {
        return Err(bad(
            "the path is not valid UTF-8, so run.json cannot record it; rename it".into(),
        ));
    }
    std::path::absolute(p).map_err(|e| bad(e.to_string()))
}

/// Builds demonstration, perception, φ and agent for `spec`, on the simulated robot.
pub fn setup(spec: &RunSpec) -> Result<Setup> {
    setup_with_robots(spec, |sim| sim)
}

/// [`setup`] with the rollouts' robots chosen by `robots`, which receives the factory of the
/// simulated robot the spec describes and returns the factory the agent uses: that one, one
/// wrapped (a stop flag checked before each rollout starts), or another robot altogether (an
/// arm driven from Python), so every robot runs the same loop.
pub fn setup_with_robots(
    spec: &RunSpec,
    robots: impl FnOnce(Box<RobotFactory>) -> Box<RobotFactory>,
) -> Result<Setup> {
    spec.check_paths()?;
    let episode = Episode::open(&spec.demo)?;
    let labels = episode.meta().labels.clone();
    let encoder = spec
        .embedding
        .as_ref()
        .map(|p| Embedding::load(p).map(Arc::new))
        .transpose()?;
    let frame_wide = encoder
        .as_ref()
        .is_some_and(|e| e.config.kind == EmbeddingKind::FrameWide);
    let state = StateConfig {
        appearance: spec.state.appearance && encoder.is_some(),
        ..spec.state.clone()
    };
    let phi = PhiModel::new(
        PhiConfig {
            labels,
            state,
            frame_wide,
        },
        encoder,
    )?;
    let mut env_config = EnvConfig {
        options: spec
            .options
            .clone()
            .unwrap_or_else(|| task_options_of(&episode)),
        ..EnvConfig::default()
    };
    let source = source_of(spec, &episode)?;
    let mut demo = Demonstration::load(&spec.demo, &spec.views(), &phi, source.as_ref())?;
    let reduction = spec
        .appearance_components
        .filter(|_| crate::reduce::embedding_kind(&demo.phi_kinds).is_some())
        .map(|k| PhiReduction::fit(&demo.phi, &demo.phi_kinds, k))
        .transpose()?;
    if let Some(r) = &reduction {
        demo.phi = r.apply_rows(&demo.phi);
        demo.phi_kinds = r.kinds().to_vec();
    }
    if demo.task != spec.task.name() {
        return Err(ImitateError::Demo {
            path: spec.demo.clone(),
            message: format!("is a {} demonstration, not {}", demo.task, spec.task),
        });
    }
    let region = spec
        .start_xy
        .clone()
        .or_else(|| demo.start_xy.clone())
        .map(|centres| StartRegion {
            centres,
            radius: spec.start_radius,
        });
    if let Some(r) = &region {
        crate::wide::widen_task_starts(spec.task, r, &mut env_config.options)?;
    }
    let cameras = demo.cameras.clone();
    let sensor = demo.sensor;
    let (scene, scene_seed) = spec
        .scene
        .map_or_else(|| scene_of(&episode), |r| (r.style, r.seed));
    let kind = spec.task;
    let visible = crate::wide::needs_visible_starts(&env_config.options)
        .then(|| episode.meta().labels.clone());
    let sim = move || -> Result<Box<dyn Robot>> {
        let robot = SimRobot::new(kind, env_config.clone(), cameras.clone(), region.clone())?
            .with_scene(scene, scene_seed);
        let robot: Box<dyn Robot> = Box::new(match sensor {
            Some(s) => robot.with_sensor(s)?,
            None => robot,
        });
        Ok(match &visible {
            Some(labels) => Box::new(crate::wide::VisibleStarts::new(robot, labels.clone())),
            None => robot,
        })
    };
    let factory = robots(Box::new(sim));
    let probe = Env::new(kind, EnvConfig::default())?;
    let horizon = probe.task().steps + 1;
    let n_joints = factory_joints(&*factory)?;
    let layout = StateLayout {
        n_joints,
        phi_kinds: demo.phi_kinds.clone(),
    };
    let mut agent = ImitationAgent::new(
        factory,
        source,
        phi,
        layout.clone(),
        demo.release_step,
        match spec.starts {
            Starts::Fixed(s) => Starts::Fixed(s & !HELD_OUT_BIT),
            Starts::Random => Starts::Random,
        },
    );
    if let Some(r) = reduction {
        agent = agent.with_reduction(r)?;
    }
    Ok(Setup {
        agent,
        demo,
        layout,
        horizon,
    })
}

/// Number of joints the robot reports (one probe episode).
fn factory_joints(factory: &dyn Fn() -> Result<Box<dyn Robot>>) -> Result<usize> {
    let mut r = factory()?;
    r.reset(0)?;
    Ok(r.observe()?.arm.joints.len())
}

pub const SPEC_FILE: &str = "run.json";
pub const CONTROLLER_FILE: &str = "controller.json";
pub const ITERATIONS_FILE: &str = "iterations.json";
pub const ITERATIONS_CSV: &str = "iterations.csv";
pub const EVALUATION_FILE: &str = "evaluation.json";

/// Writes the spec, the controller and the iteration statistics of a run, each atomically.
pub fn save_run(
    dir: &Path,
    spec: &RunSpec,
    controller: &LinearGaussianController,
    iterations: &[IterationRecord],
) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| ImitateError::Run {
        path: dir.to_owned(),
        message: e.to_string(),
    })?;
    io::write_json(&dir.join(SPEC_FILE), &spec.relative_to(dir)?)?;
    io::write_json(&dir.join(CONTROLLER_FILE), controller)?;
    io::write_json(&dir.join(ITERATIONS_FILE), &iterations)?;
    let mut csv = String::from(IterationRecord::CSV_HEADER);
    csv.push('\n');
    for r in iterations {
        csv.push_str(&r.csv_row());
        csv.push('\n');
    }
    io::write_atomic(&dir.join(ITERATIONS_CSV), csv.as_bytes())?;
    Ok(())
}

/// Folder of a run's rendered rollouts.
pub const ROLLOUTS_DIR: &str = "rollouts";
/// The demonstration's tracked state in a run folder ([`save_demonstration_track`]).
pub const DEMO_TRACK_FILE: &str = "demonstration-track.json";
/// Columns of a rendered rollout's contact sheet.
pub const SHEET_COLUMNS: usize = 7;

/// The tracked file of rendered rollout `i` under [`ROLLOUTS_DIR`]: its record with the
/// tracked state of every step, beside its sheet [`rendered_sheet_file`].
pub fn rendered_record_file(i: usize) -> String {
    format!("heldout-{i}.json")
}

/// The contact sheet of rendered rollout `i` under [`ROLLOUTS_DIR`]: one tile per step,
/// [`SHEET_COLUMNS`] to a row, for a person to look at.
pub fn rendered_sheet_file(i: usize) -> String {
    format!("heldout-{i}.png")
}

/// The frames of rendered rollout `i` under [`ROLLOUTS_DIR`], one per step as the sheet shows
/// them, as an animated PNG: what a page animates (with the track of
/// [`rendered_record_file`] drawn over them), so it reads the frames instead of cutting the
/// sheet back into them.
pub fn rendered_frames_file(i: usize) -> String {
    format!("heldout-{i}.apng")
}

/// Writes rendered rollout `i` of a run folder `dir` as [`write_rendered_rollouts`] does: its
/// contact sheet, its frames and its record. Returns the sheet's path.
pub fn save_rendered_rollout(
    dir: &Path,
    i: usize,
    frames: &[RgbImage],
    record: &RolloutRecord,
) -> Result<PathBuf> {
    let out = dir.join(ROLLOUTS_DIR);
    let sheet = contact_sheet(frames, SHEET_COLUMNS).ok_or_else(|| ImitateError::Run {
        path: out.clone(),
        message: "a rollout recorded no frames of one size".into(),
    })?;
    let path = out.join(rendered_sheet_file(i));
    io::write_rgb_png(&path, &sheet)?;
    // Each frame one control step of the simulated robot; a page times them itself.
    let step_ms = (1e3 / EnvConfig::default().physics.control_hz).round() as u16;
    io::write_apng(&out.join(rendered_frames_file(i)), frames, step_ms)?;
    io::write_json(&out.join(rendered_record_file(i)), record)?;
    Ok(path)
}

/// Writes what φ's tracker made of the demonstration (its centroids and their status per
/// step frame) as [`DEMO_TRACK_FILE`] in a run folder, so a page draws it without measuring
/// the demonstration again.
pub fn save_demonstration_track(dir: &Path, demo: &Demonstration) -> Result<()> {
    demo.track.save(&dir.join(DEMO_TRACK_FILE))
}

/// Runs `ctrl`'s mean from `count` held-out starts of evaluation seed `seed` with the first
/// view recorded, and writes each ([`save_rendered_rollout`]) as a contact sheet
/// `rollouts/heldout-<i>.png` (one tile per step, what the controller saw, [`SHEET_COLUMNS`]
/// to a row), its frames ([`rendered_frames_file`]) and its record, the tracked state
/// included, as [`rendered_record_file`]. Returns the sheets written and the rollouts'
/// records.
pub fn write_rendered_rollouts(
    dir: &Path,
    agent: &ImitationAgent,
    ctrl: &LinearGaussianController,
    count: usize,
    seed: u64,
) -> Result<Vec<(PathBuf, RolloutRecord)>> {
    let mut written = Vec::with_capacity(count);
    for i in 0..count {
        let (record, frames) = run_mean_rendered(agent, ctrl, held_out_start(seed, i as u64))?;
        let path = save_rendered_rollout(dir, i, &frames, &record)?;
        written.push((path, record));
    }
    Ok(written)
}

/// Reads a run's spec and controller; a controller file with wrong shapes, non-finite values
/// or a covariance that is not positive definite is an error naming the file.
pub fn load_run(dir: &Path) -> Result<(RunSpec, LinearGaussianController)> {
    for f in [SPEC_FILE, CONTROLLER_FILE] {
        if !dir.join(f).exists() {
            return Err(ImitateError::Run {
                path: dir.to_owned(),
                message: format!("no {f}: not a learning run"),
            });
        }
    }
    let spec: RunSpec = io::read_json(&dir.join(SPEC_FILE))?;
    Ok((
        spec.resolved_in(dir),
        io::read_json(&dir.join(CONTROLLER_FILE))?,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use dreamitate_embed::track::Tracking;
    use nalgebra::{DMatrix, DVector};

    fn spec() -> RunSpec {
        RunSpec {
            task: TaskKind::BlockOnBlock,
            demo: PathBuf::from("demo"),
            view: 0,
            fused_views: Vec::new(),
            perception: PerceptionKind::Gt,
            detector: None,
            embedding: None,
            state: StateConfig {
                tracking: Tracking::HoldLast,
                ..StateConfig::default()
            },
            start_radius: 0.1,
            starts: Starts::Random,
            learn: LearnConfig::default(),
            options: None,
            appearance_components: None,
            scene: None,
            start_xy: None,
            blob_colours: None,
        }
    }

    #[test]
    fn only_the_detector_is_tracked_as_a_noisy_sensor() {
        let exact = TrackerConfig::default();
        assert_eq!(tracker_for(PerceptionKind::Gt), exact);
        assert_eq!(tracker_for(PerceptionKind::Blob), exact);
        let d = tracker_for(PerceptionKind::Detector);
        assert_eq!(d.measurement_std, 0.02);
        assert_eq!((d.gate_m, d.max_coast), (exact.gate_m, exact.max_coast));
        let w = d
            .score_weighting
            .expect("the detector's scores are weighed");
        assert_eq!(
            (w.floor, w.full),
            (DETECTOR_SCORE_FLOOR, StateConfig::default().min_score)
        );
        assert!(exact.score_weighting.is_none());
        assert_eq!(d.carried_std, Some(DETECTOR_CARRIED_STD_M));
        assert!(exact.carried_std.is_none());
        d.validate().unwrap();
    }

    #[test]
    fn a_saved_run_loads_back_and_a_corrupt_controller_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("run");
        let c = LinearGaussianController::new(
            vec![DMatrix::from_row_slice(1, 2, &[1.0, 2.0]); 3],
            vec![DVector::from_element(1, 0.5); 3],
            vec![DMatrix::identity(1, 1) * 0.1; 3],
        )
        .unwrap();
        // Inputs beside the run folder, as the quickstart and experiment lay them out.
        let inputs = dir.path().join("artefacts");
        let spec = RunSpec {
            demo: inputs.join("demo"),
            detector: Some(inputs.join("detector")),
            ..spec()
        };
        save_run(&run, &spec, &c, &[]).unwrap();
        // Stored relative to the folder that holds run.json ...
        let stored: RunSpec = io::read_json(&run.join(SPEC_FILE)).unwrap();
        assert_eq!(stored.demo, Path::new("../artefacts/demo"));
        assert_eq!(
            stored.detector.as_deref(),
            Some(Path::new("../artefacts/detector"))
        );
        // ... so the run and its inputs moved together still name each other.
        let moved = tempfile::tempdir().unwrap();
        let moved_run = moved.path().join("elsewhere").join("run");
        std::fs::create_dir_all(moved_run.parent().unwrap()).unwrap();
        std::fs::rename(&run, &moved_run).unwrap();
        let (back_spec, back) = load_run(&moved_run).unwrap();
        let moved_inputs = moved.path().join("elsewhere").join("artefacts");
        assert_eq!(back_spec.demo, moved_inputs.join("demo"));
        assert_eq!(back_spec.detector, Some(moved_inputs.join("detector")));
        assert_eq!(
            RunSpec {
                demo: spec.demo.clone(),
                detector: spec.detector.clone(),
                ..back_spec
            },
            spec
        );
        std::fs::rename(&moved_run, &run).unwrap();
        assert_eq!(
            (back.gain(2), back.bias(1), back.cov(0)),
            (c.gain(2), c.bias(1), c.cov(0))
        );
        // A covariance edited to be indefinite is refused on load, naming the file.
        let path = run.join(CONTROLLER_FILE);
        let text = std::fs::read_to_string(&path).unwrap();
        let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
        json["cov"][1][0] = serde_json::json!(-1.0);
        std::fs::write(&path, json.to_string()).unwrap();
        let e = load_run(&run).unwrap_err().to_string();
        assert!(e.contains(CONTROLLER_FILE), "{e}");
        let missing = load_run(dir.path()).unwrap_err().to_string();
        assert!(missing.contains("not a learning run"), "{missing}");
    }

    /// A `run.json` of an experiment written when the tracking setting was held twice (a
    /// `tracking` beside `state`, and an unused `state.tracking` with other values) loads
    /// with the setting its φ was measured with, and is written back with one.
    #[test]
    fn a_run_with_two_tracking_settings_loads_the_one_its_phi_used() {
        let old = include_str!("../tests/data/run-before-one-tracking-setting.json");
        let spec: RunSpec = serde_json::from_str(old).unwrap();
        assert_eq!(
            spec.state.tracking,
            Tracking::Kalman(tracker_for(PerceptionKind::Detector))
        );
        assert_eq!(spec.perception, PerceptionKind::Detector);
        let json = serde_json::to_value(&spec).unwrap();
        assert!(json.get("tracking").is_none(), "{json}");
        assert_eq!(json["state"]["tracking"]["kind"], "kalman");
        assert_eq!(serde_json::from_value::<RunSpec>(json).unwrap(), spec);
        // The old field without a `state` to put it in is an error naming what is missing.
        let e = serde_json::from_str::<RunSpec>(r#"{"tracking":{"kind":"hold_last"}}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing field `state`"), "{e}");
    }

    /// A `run.json` written before runs named their room loads without one (the
    /// demonstration's record, flat for a camera-only one), and a run without a room writes
    /// no `scene` key, so its file is the one an earlier build wrote; a named room reads back.
    #[test]
    fn a_run_without_a_room_takes_the_demonstrations_and_a_named_one_reads_back() {
        let old = include_str!("../tests/data/run-before-one-tracking-setting.json");
        assert!(!old.contains("\"scene\""));
        let spec: RunSpec = serde_json::from_str(old).unwrap();
        assert_eq!(spec.scene, None);
        let json = serde_json::to_value(&spec).unwrap();
        assert!(json.get("scene").is_none(), "{json}");
        let textured = RunSpec {
            scene: Some(Room {
                style: SceneStyle::Textured,
                seed: 7,
            }),
            ..spec
        };
        let json = serde_json::to_value(&textured).unwrap();
        assert_eq!(
            json["scene"],
            serde_json::json!({"style": "textured", "seed": 7})
        );
        assert_eq!(serde_json::from_value::<RunSpec>(json).unwrap(), textured);
        let bad = serde_json::json!({"style": "shiny", "seed": 7});
        let e = serde_json::from_value::<Room>(bad).unwrap_err().to_string();
        assert!(e.contains("shiny"), "{e}");
    }

    #[cfg(unix)]
    #[test]
    fn a_path_that_is_not_text_is_refused_before_anything_runs() {
        use std::os::unix::ffi::OsStrExt;
        let bad = PathBuf::from(std::ffi::OsStr::from_bytes(b"bad\xffname/ep"));
        let spec = RunSpec {
            demo: bad,
            ..spec()
        };
        let e = spec.check_paths().unwrap_err().to_string();
        assert!(e.contains("not valid UTF-8"), "{e}");
        let e = setup(&spec).map(|_| ()).unwrap_err().to_string();
        assert!(e.contains("not valid UTF-8"), "{e}");
    }
}

//! Recording episodes in the shared format: demonstrations and background episodes.
//!
//! A demonstration episode starts once the grasp primitive holds the object. By default it
//! has one frame per control step (the state each action is applied to) plus a last frame
//! after the release has settled; with `fps` it has frames every `1/fps` simulated seconds
//! instead (plus the same last frame). Every frame of every view has RGB, depth and instance
//! ids; `episode.json` has per-step robot state and actions, per-frame ground-truth poses and
//! amodal boxes of every object, the instance map (table, robot or hand, objects, distractors,
//! occluders) and the success test's outcome. Everything is a function of the seed, so two
//! recordings with one seed are byte-identical.

use crate::demo;
use crate::env::{Env, EnvConfig};
use crate::objects::Role;
use crate::render::{Renderer, black_out_patches};
use crate::sensor::{Sensor, SensorError, SensorInfo, SensorModel};
use crate::surfaces::SceneStyle;
use crate::tasks::{Task, TaskKind};
use crate::views::{MAX_FIXED_VIEWS, ViewLayout, default_view, fixed_views, random_views};
use crate::world::{EffectorKind, SimError, World};
use dreamitate_core::{
    Camera, CoreError, EpisodeMeta, EpisodeWriter, FrameRecord, ObjectRecord, Pose, StepRecord,
    ViewMeta,
};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;

/// What can go wrong while recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Core(#[from] CoreError),
    #[error(transparent)]
    Sensor(#[from] SensorError),
    #[error("{0}")]
    Config(String),
    /// The episode was recorded, but its success test did not give the outcome asked for
    /// (a demonstration that failed, a scripted mistake that succeeded).
    #[error(
        "the episode's success test says {}, expected {}{}",
        outcome_name(*.got),
        outcome_name(Some(*.want)),
        .detail.as_deref().map(|d| format!(": {d}")).unwrap_or_default()
    )]
    Outcome {
        want: bool,
        got: Option<bool>,
        detail: Option<String>,
    },
}

fn outcome_name(success: Option<bool>) -> &'static str {
    match success {
        Some(true) => "success",
        Some(false) => "failure",
        None => "nothing (no success test)",
    }
}

/// Most frames of the empty scene a background episode may start with.
pub const MAX_EMPTY_FRAMES: usize = 1000;

/// Camera and frame settings of a recording.
#[derive(Debug, Clone)]
pub struct RecordConfig {
    /// Number of views: the default view, then random views around it (or fixed side views,
    /// see `layout`).
    pub views: usize,
    /// Where the views after the default one stand.
    pub layout: ViewLayout,
    pub width: u32,
    pub height: u32,
    /// Frames per simulated second; `None` records one frame per control step.
    pub fps: Option<f64>,
    pub renderer: Renderer,
    /// Replace an existing episode directory.
    pub overwrite: bool,
    /// Write only what a real RGB-D camera and robot give (colour, depth, cameras, the robot's
    /// log): no instance images and no ground truth in `episode.json`
    /// ([`EpisodeMeta::camera_only`]). The [`Summary`] still carries what the simulator knows.
    pub camera_only: bool,
    /// The sensor every view's images pass through after rendering ([`crate::sensor`]),
    /// recorded in each view's camera record.
    pub sensor: SensorModel,
    /// Store the colour as JPEG of this quality (1..=100) decoded again, as a recorder of
    /// `sensor_msgs/CompressedImage` does; `None` keeps it lossless.
    pub jpeg_quality: Option<u8>,
    /// Frames of the empty scene a background episode starts with (at least 1), each with the
    /// sensor's own noise: background subtraction takes their per-pixel median and spread, as
    /// one would record a second of the empty table with a real camera. Only
    /// [`record_background`] reads it.
    pub empty_frames: usize,
    /// The table, wall and light ([`crate::surfaces`]), drawn from the episode's seed: a
    /// background episode and a demonstration of one seed show the same scene.
    pub scene: SceneStyle,
    /// Draw the table, wall and light from this seed instead of the episode's: recordings of
    /// other seeds (a trial, another demonstration) in the room of one, as a person records
    /// every episode of a session at one table under one lamp. Recorded in `episode.json`'s
    /// `extra.scene_seed` beside a textured scene, so the rollouts can set the room up again.
    pub scene_seed: Option<u64>,
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            views: 1,
            layout: ViewLayout::Random,
            width: 160,
            height: 120,
            fps: None,
            renderer: Renderer::default(),
            overwrite: false,
            camera_only: false,
            sensor: SensorModel::Ideal,
            jpeg_quality: None,
            empty_frames: 1,
            scene: SceneStyle::Flat,
            scene_seed: None,
        }
    }
}

impl RecordConfig {
    /// The renderer dressed in the scene of an episode of `seed` ([`Self::scene_seed`]'s room
    /// where one is given).
    fn room(&self, seed: u64) -> Renderer {
        self.renderer
            .styled(self.scene, self.scene_seed.unwrap_or(seed))
    }

    fn check(&self) -> Result<(), RecordError> {
        if self.views == 0 || self.views > 64 {
            return Err(RecordError::Config(format!(
                "views must be within 1..=64, got {}",
                self.views
            )));
        }
        if self.layout == ViewLayout::Fixed && self.views > MAX_FIXED_VIEWS {
            return Err(RecordError::Config(format!(
                "the fixed rig has at most {MAX_FIXED_VIEWS} views, got {}",
                self.views
            )));
        }
        if !(8..=4096).contains(&self.width) || !(8..=4096).contains(&self.height) {
            return Err(RecordError::Config(format!(
                "image size {}x{} must be within 8..=4096 on each side",
                self.width, self.height
            )));
        }
        if let Some(f) = self.fps
            && !(f.is_finite() && f > 0.0 && f <= 240.0)
        {
            return Err(RecordError::Config(format!(
                "fps must be within (0, 240], got {f}"
            )));
        }
        if let Some(q) = self.jpeg_quality
            && !(1..=100).contains(&q)
        {
            return Err(SensorError::JpegQuality(q).into());
        }
        if !(1..=MAX_EMPTY_FRAMES).contains(&self.empty_frames) {
            return Err(RecordError::Config(format!(
                "empty frames must be within 1..={MAX_EMPTY_FRAMES}, got {}",
                self.empty_frames
            )));
        }
        Ok(())
    }

    /// The sensor of every view, as the camera records name it.
    pub fn sensor_info(&self) -> SensorInfo {
        SensorInfo {
            model: self.sensor,
            jpeg_quality: self.jpeg_quality,
        }
    }

    /// One [`Sensor`] per view of an episode recorded with `seed`.
    fn sensors(&self, seed: u64) -> Result<Vec<Sensor>, RecordError> {
        (0..self.views)
            .map(|v| Ok(Sensor::new(self.sensor_info(), seed, v)?))
            .collect()
    }

    /// The default view and `views - 1` random views around it (seeded), or the fixed rig's
    /// side views.
    pub fn cameras(&self, seed: u64) -> Vec<ViewMeta> {
        let main = default_view(self.width, self.height);
        let sensor = Some(self.sensor_info());
        let mut views = vec![ViewMeta {
            name: "default".into(),
            camera: main,
            sensor,
        }];
        let (others, name) = match self.layout {
            ViewLayout::Random => (random_views(&main, self.views - 1, seed), "random"),
            // `check` keeps the count within the rig; an unchecked one gets the whole rig.
            ViewLayout::Fixed => (
                fixed_views(self.width, self.height, self.views.min(MAX_FIXED_VIEWS))
                    .map(|v| v[1..].to_vec())
                    .unwrap_or_default(),
                "side",
            ),
        };
        for (k, c) in others.into_iter().enumerate() {
            views.push(ViewMeta {
                name: format!("{name}-{}", k + 1),
                camera: c,
                sensor,
            });
        }
        views
    }
}

/// What a recording produced.
#[derive(Debug, Clone)]
pub struct Summary {
    pub frames: usize,
    pub views: usize,
    pub success: Option<bool>,
    pub detail: Option<String>,
    /// Per frame, per task object (task order): the world-frame centre of its bounding volume.
    /// The simulator's knowledge, returned even for a camera-only recording so a pipeline can
    /// stand in for a user who clicks on each object (a click is an input the method has).
    pub object_centres: Vec<Vec<[f64; 3]>>,
}

impl Summary {
    /// The summary of an episode recorded earlier, from its `episode.json`: what a recording
    /// returns, for a pipeline that reuses the episode instead of recording it again.
    pub fn of(meta: &EpisodeMeta) -> Self {
        Self {
            frames: meta.frames.len(),
            views: meta.views.len(),
            success: meta.success,
            detail: meta
                .extra
                .get("success_detail")
                .and_then(|d| d.as_str())
                .map(String::from),
            object_centres: meta
                .extra
                .get("volume_centre")
                .and_then(|v| serde_json::from_value(v.clone()).ok())
                .unwrap_or_default(),
        }
    }

    /// The summary when the episode's success test gave `want`, else
    /// [`RecordError::Outcome`] with the test's detail. Pipelines learn from a demonstration
    /// and compare against a scripted mistake, so one that did not do what it was recorded for
    /// must stop them rather than be learned from.
    pub fn expect_success(self, want: bool) -> Result<Self, RecordError> {
        if self.success == Some(want) {
            return Ok(self);
        }
        Err(RecordError::Outcome {
            want,
            got: self.success,
            detail: self.detail,
        })
    }
}

fn pose(iso: &Isometry3<f64>) -> Pose {
    Pose::from_isometry(iso)
}

/// Renders every view of the world's current state, writes the images and returns the frame's
/// ground truth.
struct FrameSink<'a> {
    writer: &'a EpisodeWriter,
    /// Leave the instance images out ([`RecordConfig::camera_only`]).
    camera_only: bool,
    cameras: Vec<Camera>,
    renderer: &'a Renderer,
    /// One per camera, applied to each rendered frame before the black-out (a disturbance of
    /// the stored colour image, so it comes last).
    sensors: Vec<Sensor>,
    blackout: Option<crate::tasks::BlackOut>,
    rng: ChaCha8Rng,
    frames: Vec<FrameRecord>,
    /// Per frame, per task object (task order), per view: pixels of the object's whole
    /// silhouette, as if nothing stood in front of it ([`crate::render::Silhouette`]): divided
    /// into the visible mask's area it gives the visible fraction, which the episode format has
    /// no field for, so recordings put it in `episode.json`'s extras as `amodal_mask_area`.
    amodal_areas: Vec<Vec<Vec<u32>>>,
    /// Per frame, per task object (task order): the world-frame centre of the object's
    /// bounding volume ([`crate::objects::ObjectShape::volume_centre`] through its pose). The
    /// pose origin of a bowl or a tower is at its base, so a centroid measured against the
    /// origin would count half the object's height as error; recordings store the centre in
    /// `episode.json`'s extras as `volume_centre`.
    volume_centres: Vec<Vec<[f64; 3]>>,
    error: Option<RecordError>,
}

impl FrameSink<'_> {
    /// Puts the per-frame ground truth the episode format has no field for into
    /// `episode.json`'s extras (`amodal_mask_area`, `volume_centre`).
    fn write_extras(&self, extra: &mut std::collections::BTreeMap<String, serde_json::Value>) {
        extra.insert(
            "amodal_mask_area".into(),
            serde_json::json!(self.amodal_areas),
        );
        extra.insert(
            "volume_centre".into(),
            serde_json::json!(self.volume_centres),
        );
    }

    fn capture(&mut self, world: &World, time: f64, step: usize) {
        if self.error.is_some() {
            return;
        }
        let index = self.frames.len();
        let ids: Vec<u16> = world.objects().iter().map(|o| o.instance_id).collect();
        // Per view, per object.
        let mut whole = Vec::with_capacity(self.cameras.len());
        for (v, cam) in self.cameras.iter().enumerate() {
            let mut r = world.render(self.renderer, cam);
            if let Err(e) = self.sensors[v].apply(cam, &mut r.frame, index as u64) {
                self.error = Some(e.into());
                return;
            }
            if let Some(b) = self.blackout {
                black_out_patches(&mut r.frame, b.count, b.max_size, &mut self.rng);
            }
            if let Err(e) = self.writer.write_frame(
                v,
                index,
                &r.frame,
                (!self.camera_only).then_some(&r.instance),
            ) {
                self.error = Some(e.into());
                return;
            }
            whole.push(world.silhouettes(self.renderer, cam, &ids));
        }
        let areas = world
            .objects()
            .iter()
            .enumerate()
            .filter(|(_, o)| o.spec.role == Role::Task)
            .map(|(i, _)| {
                whole
                    .iter()
                    .map(|view| view[i].map_or(0, |s| s.pixels))
                    .collect()
            })
            .collect();
        self.amodal_areas.push(areas);
        let centres = world
            .objects()
            .iter()
            .enumerate()
            .filter(|(_, o)| o.spec.role == Role::Task)
            .map(|(i, o)| {
                let c = o.spec.shape.volume_centre();
                let p = world.object_pose(i) * Point3::new(c[0], c[1], c[2]);
                [p.x, p.y, p.z]
            })
            .collect();
        self.volume_centres.push(centres);
        let objects = world
            .objects()
            .iter()
            .enumerate()
            .map(|(i, o)| ObjectRecord {
                label: o.spec.label.clone(),
                instance_id: o.instance_id,
                pose: pose(&world.object_pose(i)),
                amodal_bbox: whole.iter().map(|view| view[i].map(|s| s.bbox)).collect(),
            })
            .collect();
        self.frames.push(FrameRecord {
            time,
            step,
            objects,
        });
    }
}

fn step_record(env: &Env, action: Option<[f64; 4]>) -> StepRecord {
    let s = env.robot_state();
    StepRecord {
        time: env.episode_time(),
        joints: s.joints,
        ee_pose: pose(&s.ee_pose),
        gripper: s.gripper,
        holding: s.holding,
        grasping: None,
        action,
    }
}

/// Records the scripted demonstrator (arm or hand, per `config.effector`) on one seed: the
/// policy-driven recorder with [`demo::scripted_action`] as the policy.
pub fn record_demo(
    kind: TaskKind,
    config: &EnvConfig,
    seed: u64,
    rec: &RecordConfig,
    out: &Path,
    progress: &dyn Fn(u64, u64),
) -> Result<Summary, RecordError> {
    let mut policy = demo::scripted_action;
    record_policy(
        kind,
        config,
        seed,
        rec,
        out,
        &mut Policy::new(demo::SCRIPTED_POLICY, &mut policy),
        progress,
    )
}

/// A policy to record: its name (written to `episode.json` as `policy`) and the function from
/// the environment's current state to the next action `[dx, dy, dz, dyaw]` (clipped by the
/// environment).
pub struct Policy<'a> {
    pub name: String,
    pub act: &'a mut dyn FnMut(&Env) -> [f64; 4],
}

impl<'a> Policy<'a> {
    pub fn new(name: impl Into<String>, act: &'a mut dyn FnMut(&Env) -> [f64; 4]) -> Self {
        Self {
            name: name.into(),
            act,
        }
    }
}

/// Records one episode of `kind` on `seed` while `policy` drives the arm (or hand): every view,
/// ground truth and the shared episode format, exactly as a demonstration (see the module
/// documentation). This is the one recording loop: demonstrations, scripted mistakes and
/// learned controllers all go through it, so their episodes are directly comparable.
pub fn record_policy(
    kind: TaskKind,
    config: &EnvConfig,
    seed: u64,
    rec: &RecordConfig,
    out: &Path,
    policy: &mut Policy<'_>,
    progress: &dyn Fn(u64, u64),
) -> Result<Summary, RecordError> {
    rec.check()?;
    let views = rec.cameras(seed);
    let cameras: Vec<Camera> = views.iter().map(|v| v.camera).collect();
    let writer = EpisodeWriter::create(out, views, rec.overwrite)?;
    let mut env = Env::new(kind, config.clone())?;
    env.reset(seed)?;
    let task = env.task().clone();
    let control_hz = config.physics.control_hz;
    let frame_rate = rec.fps.unwrap_or(control_hz);
    let t0 = env.episode_start_time();
    let total = task.steps as f64 / control_hz;
    let n_timed = (total * frame_rate + 1e-9).floor() as usize; // frames at 0..n_timed-1 periods
    let renderer = rec.room(seed);
    let mut sink = FrameSink {
        writer: &writer,
        camera_only: rec.camera_only,
        cameras,
        renderer: &renderer,
        sensors: rec.sensors(seed)?,
        blackout: task.blackout,
        rng: ChaCha8Rng::seed_from_u64(seed ^ 0x000B_1AC0_u64),
        frames: Vec::new(),
        amodal_areas: Vec::new(),
        volume_centres: Vec::new(),
        error: None,
    };
    let step_of = |t: f64| ((t * control_hz + 1e-6).floor() as usize).min(task.steps);
    sink.capture(env.world(), 0.0, 0);
    let mut next = 1usize;
    let mut steps = Vec::with_capacity(task.steps + 1);
    let dt = env.world().dt();
    let progress_total = task.steps as u64 + 1;
    while !env.done() {
        let action = (policy.act)(&env);
        let k = env.steps_done();
        let before = step_record(&env, None);
        let mut observer = |w: &World| {
            let t = w.time() - t0;
            if next < n_timed && t + dt / 2.0 >= next as f64 / frame_rate {
                let ft = next as f64 / frame_rate;
                sink.capture(w, ft, step_of(ft));
                next += 1;
            }
        };
        let r = env.step_observed(action, &mut observer)?;
        steps.push(StepRecord {
            action: Some(r.action),
            ..before
        });
        progress(k as u64 + 1, progress_total);
    }
    let outcome = env.outcome().cloned();
    steps.push(step_record(&env, None));
    sink.capture(env.world(), env.episode_time(), task.steps);
    if let Some(e) = sink.error.take() {
        return Err(e);
    }
    progress(progress_total, progress_total);
    let mut meta = EpisodeMeta::new(kind.name(), task.labels(), Vec::new());
    meta.instances = env.world().instances().clone();
    meta.control_rate_hz = control_hz;
    meta.frame_rate_hz = frame_rate;
    meta.steps = steps;
    meta.frames = std::mem::take(&mut sink.frames);
    meta.success = outcome.as_ref().map(|o| o.success);
    meta.seed = Some(seed);
    meta.extra = extras(&task, config, rec);
    sink.write_extras(&mut meta.extra);
    meta.extra.insert(
        "policy".into(),
        serde_json::Value::String(policy.name.clone()),
    );
    if let Some(o) = &outcome {
        meta.extra.insert(
            "success_detail".into(),
            serde_json::Value::String(o.detail.clone()),
        );
    }
    let n = meta.frames.len();
    let object_centres = std::mem::take(&mut sink.volume_centres);
    finish(writer, meta, rec)?;
    Ok(Summary {
        frames: n,
        views: rec.views,
        success: outcome.as_ref().map(|o| o.success),
        detail: outcome.map(|o| o.detail),
        object_centres,
    })
}

/// Writes `meta` (camera-only where `rec` says so) and moves the episode into place.
fn finish(writer: EpisodeWriter, meta: EpisodeMeta, rec: &RecordConfig) -> Result<(), RecordError> {
    writer.finish(if rec.camera_only {
        meta.camera_only()
    } else {
        meta
    })?;
    Ok(())
}

fn extras(
    task: &Task,
    config: &EnvConfig,
    rec: &RecordConfig,
) -> std::collections::BTreeMap<String, serde_json::Value> {
    let mut m = std::collections::BTreeMap::new();
    let demonstrator = match config.effector {
        EffectorKind::Robot => "robot",
        EffectorKind::Hand => "hand",
    };
    m.insert("demonstrator".into(), demonstrator.into());
    m.insert("physics_hz".into(), config.physics.physics_hz.into());
    m.insert("episode_steps".into(), (task.steps as u64).into());
    m.insert("release_step".into(), (task.release_step() as u64).into());
    m.insert("settle_time".into(), task.settle_time.into());
    m.insert("occluders".into(), task.occluders.into());
    m.insert(
        "blackout".into(),
        serde_json::to_value(task.blackout).unwrap_or(serde_json::Value::Null),
    );
    m.insert("distractors".into(), (task.distractors as u64).into());
    if !task.occlusion.is_partial() {
        m.insert("occlusion".into(), task.occlusion.name().into());
    }
    m.insert(
        "objects".into(),
        serde_json::to_value(&task.objects).unwrap_or(serde_json::Value::Null),
    );
    m.insert("views".into(), (rec.views as u64).into());
    // Absent: the flat scene, as in every episode recorded before scenes had a style.
    if rec.scene != SceneStyle::Flat {
        m.insert("scene".into(), rec.scene.to_string().into());
        if let Some(seed) = rec.scene_seed {
            m.insert("scene_seed".into(), seed.into());
        }
    }
    m
}

/// Records a background episode: frames `0..E` show the empty scene (table and arm; E =
/// [`RecordConfig::empty_frames`], 1 by default), frames `E..E + placements` the task's objects
/// placed apart and unoccluded at seeded positions (no distractors or occluders), for
/// background subtraction. Several empty frames let it model the sensor's noise per pixel.
pub fn record_background(
    kind: TaskKind,
    config: &EnvConfig,
    seed: u64,
    placements: usize,
    rec: &RecordConfig,
    out: &Path,
    progress: &dyn Fn(u64, u64),
) -> Result<Summary, RecordError> {
    rec.check()?;
    if placements == 0 {
        return Err(RecordError::Config(
            "a background episode needs at least one placement of the objects".into(),
        ));
    }
    let task = Task::new(kind, &config.options).map_err(RecordError::Config)?;
    let views = rec.cameras(seed);
    let cameras: Vec<Camera> = views.iter().map(|v| v.camera).collect();
    let writer = EpisodeWriter::create(out, views, rec.overwrite)?;
    let renderer = rec.room(seed);
    let mut sink = FrameSink {
        writer: &writer,
        camera_only: rec.camera_only,
        cameras,
        renderer: &renderer,
        sensors: rec.sensors(seed)?,
        blackout: None,
        rng: ChaCha8Rng::seed_from_u64(seed),
        frames: Vec::new(),
        amodal_areas: Vec::new(),
        volume_centres: Vec::new(),
        error: None,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xBAC6_0000);
    let mut steps = Vec::new();
    let mut instances = std::collections::BTreeMap::new();
    let empty = World::new(config.effector, config.physics)?;
    let state_record = |w: &World, t: f64| {
        let s = w.robot_state();
        StepRecord {
            time: t,
            joints: s.joints,
            ee_pose: pose(&s.ee_pose),
            gripper: s.gripper,
            holding: None,
            grasping: None,
            action: None,
        }
    };
    let e = rec.empty_frames;
    let total = (e + placements) as u64;
    // The empty frames are one step each, a second apart: a still scene seen again, whose
    // only change from frame to frame is the sensor's noise.
    for k in 0..e {
        steps.push(state_record(&empty, k as f64));
        sink.capture(&empty, k as f64, k);
        progress(k as u64 + 1, total);
    }
    instances.extend(empty.instances().clone());
    for p in 1..=placements {
        let k = e - 1 + p;
        let mut w = World::new(config.effector, config.physics)?;
        let xy = apart_positions(&task, &mut rng);
        for (spec, p) in task.objects.iter().zip(&xy) {
            let yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            let iso = Isometry3::from_parts(
                Translation3::new(p[0], p[1], spec.shape.rest_height()),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
            );
            w.add_object(spec.clone(), &iso);
        }
        w.wait(0.3, &mut |_| {});
        let t = k as f64;
        steps.push(state_record(&w, t));
        sink.capture(&w, t, k);
        instances.extend(w.instances().clone());
        progress(k as u64 + 1, total);
    }
    if let Some(e) = sink.error.take() {
        return Err(e);
    }
    let mut meta = EpisodeMeta::new(kind.name(), task.labels(), Vec::new());
    meta.instances = instances;
    meta.control_rate_hz = 1.0;
    meta.frame_rate_hz = 1.0;
    meta.steps = steps;
    meta.frames = std::mem::take(&mut sink.frames);
    sink.write_extras(&mut meta.extra);
    meta.seed = Some(seed);
    meta.extra.insert("background".into(), true.into());
    meta.extra.insert(
        "objects".into(),
        serde_json::to_value(&task.objects).unwrap_or(serde_json::Value::Null),
    );
    let n = meta.frames.len();
    let object_centres = std::mem::take(&mut sink.volume_centres);
    finish(writer, meta, rec)?;
    Ok(Summary {
        frames: n,
        views: rec.views,
        success: None,
        detail: None,
        object_centres,
    })
}

/// Seeded positions for the task objects, well apart and in front of the arm, where the default
/// camera sees each of them whole.
fn apart_positions(task: &Task, rng: &mut ChaCha8Rng) -> Vec<[f64; 2]> {
    let n = task.objects.len();
    let mut out: Vec<[f64; 2]> = Vec::with_capacity(n);
    for i in 0..n {
        let r_i = task.objects[i].shape.footprint_radius();
        let mut p = [0.0, 0.0];
        for _ in 0..10_000 {
            p = [rng.random_range(-0.05..0.2), rng.random_range(-0.2..0.2)];
            let free = out.iter().enumerate().all(|(j, q)| {
                (p[0] - q[0]).hypot(p[1] - q[1])
                    > r_i + task.objects[j].shape.footprint_radius() + 0.08
            });
            if free {
                break;
            }
        }
        out.push(p);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use dreamitate_core::Episode;
    use std::collections::BTreeMap;

    fn small(views: usize) -> RecordConfig {
        RecordConfig {
            views,
            width: 64,
            height: 48,
            ..RecordConfig::default()
        }
    }

    #[test]
    fn the_fixed_layout_records_the_rig_and_refuses_more_views_than_it_has() {
        let rig = RecordConfig {
            layout: ViewLayout::Fixed,
            ..small(3)
        };
        assert!(rig.check().is_ok());
        let views = rig.cameras(7);
        let names: Vec<&str> = views.iter().map(|v| v.name.as_str()).collect();
        assert_eq!(names, ["default", "side-1", "side-2"]);
        let cameras: Vec<Camera> = views.iter().map(|v| v.camera).collect();
        assert_eq!(cameras, fixed_views(64, 48, 3).unwrap());
        // The rig does not depend on the episode's seed; random views do.
        assert_eq!(rig.cameras(8), views);
        assert_ne!(small(3).cameras(7)[1].camera, views[1].camera);
        assert!(
            RecordConfig {
                layout: ViewLayout::Fixed,
                ..small(MAX_FIXED_VIEWS + 1)
            }
            .check()
            .is_err()
        );
    }

    fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
        let mut out = BTreeMap::new();
        let mut stack = vec![dir.to_owned()];
        while let Some(d) = stack.pop() {
            for e in std::fs::read_dir(&d).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    stack.push(p);
                } else {
                    let rel = p.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
                    out.insert(rel, std::fs::read(&p).unwrap());
                }
            }
        }
        out
    }

    #[test]
    fn one_seed_gives_byte_identical_episodes() {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = EnvConfig::default();
        let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
        let s = record_demo(TaskKind::BlockInBowl, &cfg, 5, &small(2), &a, &|_, _| {}).unwrap();
        record_demo(TaskKind::BlockInBowl, &cfg, 5, &small(2), &b, &|_, _| {}).unwrap();
        assert_eq!(s.success, Some(true), "{:?}", s.detail);
        let (fa, fb) = (files(&a), files(&b));
        assert_eq!(fa.len(), 1 + 2 * 3 * 21);
        assert_eq!(fa, fb);
        // Another seed differs.
        let c = tmp.path().join("c");
        record_demo(TaskKind::BlockInBowl, &cfg, 6, &small(2), &c, &|_, _| {}).unwrap();
        assert_ne!(fa["episode.json"], files(&c)["episode.json"]);
    }

    #[test]
    fn a_camera_only_demo_is_the_same_video_without_ground_truth() {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = EnvConfig::default();
        let (full, cam) = (tmp.path().join("full"), tmp.path().join("cam"));
        let only = RecordConfig {
            camera_only: true,
            ..small(1)
        };
        let a = record_demo(
            TaskKind::BlockOnBlock,
            &cfg,
            3,
            &small(1),
            &full,
            &|_, _| {},
        );
        let b = record_demo(TaskKind::BlockOnBlock, &cfg, 3, &only, &cam, &|_, _| {}).unwrap();
        let a = a.unwrap();
        assert_eq!(
            b.success, a.success,
            "the simulator still knows the outcome"
        );
        assert_eq!(b.object_centres, a.object_centres);
        let (fa, fb) = (files(&full), files(&cam));
        assert!(
            fb.keys().all(|k| !k.contains("instance")),
            "{:?}",
            fb.keys()
        );
        for (k, v) in fb.iter().filter(|(k, _)| k.ends_with(".png")) {
            assert_eq!(&fa[k], v, "{k}: the same pixels");
        }
        let (e, r) = (Episode::open(&full).unwrap(), Episode::open(&cam).unwrap());
        assert_eq!(e.recording().meta(), r.recording().meta());
        assert!(r.meta().instances.is_empty() && r.meta().success.is_none());
        assert!(r.meta().frames.iter().all(|f| f.objects.is_empty()));
        assert!(r.meta().steps.iter().any(|s| s.is_grasping()));
        // A camera-only background episode likewise.
        let bg = tmp.path().join("bg");
        let s =
            record_background(TaskKind::BlockOnBlock, &cfg, 3, 2, &only, &bg, &|_, _| {}).unwrap();
        assert_eq!(s.object_centres.len(), 3);
        assert!(
            Episode::open(&bg)
                .unwrap()
                .instance(0, 1)
                .unwrap()
                .is_none()
        );
    }

    #[test]
    fn demo_episode_has_ground_truth_and_denser_video() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("ep");
        let rec = RecordConfig {
            fps: Some(4.0),
            ..small(1)
        };
        let cfg = EnvConfig::default();
        record_demo(TaskKind::BlockOnBlock, &cfg, 2, &rec, &dir, &|_, _| {}).unwrap();
        let ep = Episode::open(&dir).unwrap();
        let m = ep.meta();
        assert_eq!(m.labels, vec!["blue_cube", "red_cube"]);
        assert_eq!(m.frames.len(), 41);
        assert_eq!(m.steps.len(), 21);
        assert_eq!(m.frames[3].step, 1);
        assert_eq!(m.success, Some(true));
        for name in ["table", "robot", "blue_cube", "red_cube", "distractor_0"] {
            assert!(
                m.instance_id(name).is_some(),
                "{name} missing from {:?}",
                m.instances
            );
        }
        assert_eq!(m.steps[0].holding.as_deref(), Some("red_cube"));
        assert!(m.steps[20].holding.is_none());
        assert_eq!(m.steps[0].joints.len(), 7);
        // The carried cube is seen, and its visible mask lies inside its amodal box.
        let red = m.instance_id("red_cube").unwrap();
        let inst = ep.instance(0, 0).unwrap().unwrap();
        let mask = inst.mask_of(red);
        let rec0 = m.frames[0]
            .objects
            .iter()
            .find(|o| o.label == "red_cube")
            .unwrap();
        let amodal = rec0.amodal_bbox[0].expect("red cube in view");
        let visible = mask.bbox().expect("red cube visible");
        assert!(visible.x >= amodal.x && visible.x1() <= amodal.x1() + 1e-3);
        assert!(visible.y >= amodal.y && visible.y1() <= amodal.y1() + 1e-3);
        // The whole silhouette covers at least the visible mask, and the gripper hides part
        // of the carried cube.
        let areas = &m.extra["amodal_mask_area"];
        for f in 0..m.frames.len() {
            let inst = ep.instance(0, f).unwrap().unwrap();
            for (k, label) in m.labels.iter().enumerate() {
                let whole = areas[f][k][0].as_u64().unwrap() as usize;
                let seen = inst.mask_of(m.instance_id(label).unwrap()).area();
                assert!(whole >= seen, "frame {f} {label}: {whole} < {seen}");
            }
        }
        let whole = areas[0][1][0].as_u64().unwrap() as usize;
        assert!(whole > mask.area(), "{whole} vs {}", mask.area());
        // Refuses to overwrite.
        let err = record_demo(TaskKind::BlockOnBlock, &cfg, 2, &rec, &dir, &|_, _| {}).unwrap_err();
        assert!(err.to_string().contains("exists"), "{err}");
    }

    #[test]
    fn policy_recorder_records_a_scripted_mistake_as_a_failed_episode() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("wrong");
        let cfg = EnvConfig::default();
        let kind = TaskKind::BlockOnBlock;
        let mut mistake = demo::MistakePolicy::new(demo::Mistake::Beside, kind).unwrap();
        let mut act = |env: &Env| mistake.action(env);
        let mut policy = Policy::new("mistake-beside", &mut act);
        let s = record_policy(kind, &cfg, 4, &small(2), &dir, &mut policy, &|_, _| {}).unwrap();
        assert_eq!(s.success, Some(false), "{:?}", s.detail);
        // Asked to succeed, the mistake is refused with the success test's detail.
        let err = s.clone().expect_success(true).unwrap_err().to_string();
        let detail = s.detail.clone().unwrap();
        assert!(!detail.is_empty());
        assert_eq!(
            err,
            format!("the episode's success test says failure, expected success: {detail}")
        );
        assert_eq!(s.clone().expect_success(false).unwrap().frames, s.frames);
        // Read back from the episode, the summary is the same.
        let again = Summary::of(Episode::open(&dir).unwrap().meta());
        assert_eq!(
            (again.frames, again.views, again.success, again.detail),
            (s.frames, s.views, s.success, s.detail.clone())
        );
        let ep = Episode::open(&dir).unwrap();
        let m = ep.meta();
        assert_eq!((m.frames.len(), m.steps.len()), (21, 21));
        assert_eq!(m.success, Some(false));
        assert_eq!(m.extra["policy"], "mistake-beside");
        // The carried cube ends on the table, not on the anchor cube.
        let last = m.frames.last().unwrap();
        let z_of = |l: &str| last.objects.iter().find(|o| o.label == l).unwrap().pose;
        let (red, blue) = (z_of("red_cube"), z_of("blue_cube"));
        assert!(
            (red.translation[2] - blue.translation[2]).abs() < 0.01,
            "{red:?} {blue:?}"
        );
    }

    #[test]
    fn an_episode_without_a_success_test_meets_no_expectation() {
        let s = Summary {
            frames: 5,
            views: 1,
            success: None,
            detail: None,
            object_centres: Vec::new(),
        };
        for want in [true, false] {
            let err = s.clone().expect_success(want).unwrap_err().to_string();
            assert!(err.contains("says nothing (no success test)"), "{err}");
        }
    }

    #[test]
    fn hand_demo_has_no_joints_and_names_the_hand() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("hand");
        let cfg = EnvConfig {
            effector: EffectorKind::Hand,
            ..EnvConfig::default()
        };
        let s = record_demo(TaskKind::RingOnTower, &cfg, 1, &small(1), &dir, &|_, _| {}).unwrap();
        assert_eq!(s.success, Some(true), "{:?}", s.detail);
        let ep = Episode::open(&dir).unwrap();
        assert!(ep.meta().instance_id("hand").is_some());
        assert!(ep.meta().instance_id("robot").is_none());
        assert!(ep.meta().steps.iter().all(|s| s.joints.is_empty()));
        // Every frame stores each task object's volume centre: the tower's is half its height
        // above its base origin, the ring's is its origin; both follow the recorded pose.
        let task = Task::new(TaskKind::RingOnTower, &cfg.options).unwrap();
        let m = ep.meta();
        let centres = &m.extra["volume_centre"];
        assert_eq!(centres.as_array().unwrap().len(), m.frames.len());
        for (f, frame) in m.frames.iter().enumerate() {
            for (k, label) in m.labels.iter().enumerate() {
                let spec = task.objects.iter().find(|o| &o.label == label).unwrap();
                let pose = frame
                    .objects
                    .iter()
                    .find(|o| &o.label == label)
                    .unwrap()
                    .pose;
                let expected = pose.transform_point(spec.shape.volume_centre());
                for a in 0..3 {
                    let got = centres[f][k][a].as_f64().unwrap();
                    assert!((got - expected[a]).abs() < 1e-5, "frame {f} {label}");
                }
            }
        }
        let tower = task.objects.iter().find(|o| o.label == "tower").unwrap();
        let k = m.labels.iter().position(|l| l == "tower").unwrap();
        let base = m.frames[0]
            .objects
            .iter()
            .find(|o| o.label == "tower")
            .unwrap();
        let lift = centres[0][k][2].as_f64().unwrap() - base.pose.translation[2];
        assert!((lift - tower.shape.height() / 2.0).abs() < 1e-3, "{lift}");
    }

    #[test]
    fn background_placements_show_every_object_whole_in_the_default_view() {
        // The object bank is cut from these frames: an object clipped by the image border or
        // hidden behind another would give a partial crop. A closer default view must keep
        // the placements' area in frame.
        let tmp = tempfile::tempdir().unwrap();
        let cfg = EnvConfig::default();
        let rec = RecordConfig {
            overwrite: true,
            ..RecordConfig::default()
        };
        let (w, h) = (rec.width as f32, rec.height as f32);
        for kind in [
            TaskKind::BlockOnBlock,
            TaskKind::BlockInBowl,
            TaskKind::RingOnTower,
        ] {
            for seed in 0..6 {
                let dir = tmp.path().join(format!("{kind}-{seed}"));
                record_background(kind, &cfg, seed, 4, &rec, &dir, &|_, _| {}).unwrap();
                let ep = Episode::open(&dir).unwrap();
                let m = ep.meta();
                for f in 1..ep.num_frames() {
                    let inst = ep.instance(0, f).unwrap().unwrap();
                    for (k, label) in m.labels.iter().enumerate() {
                        let at = format!("{kind} seed {seed} frame {f} {label}");
                        let id = m.instance_id(label).unwrap();
                        let rec_f = m.frames[f].objects.iter().find(|o| o.instance_id == id);
                        let b = rec_f.unwrap().amodal_bbox[0].unwrap_or_else(|| panic!("{at}"));
                        assert!(
                            b.x >= 1.0 && b.y >= 1.0 && b.x1() <= w - 1.0 && b.y1() <= h - 1.0,
                            "{at}: {b:?} touches the border"
                        );
                        let whole = m.extra["amodal_mask_area"][f][k][0].as_u64().unwrap();
                        let seen = inst.mask_of(id).area() as u64;
                        // Not exactly equal: a resting object's base sinks into the table,
                        // which then hides a row end or two (the bowl rests 2.4 mm deep and
                        // loses up to 9 of 273 px; a cube 0.07 mm, at most 1 px).
                        assert!(
                            seen as f64 >= 0.95 * whole as f64,
                            "{at}: {seen} of {whole} px visible"
                        );
                    }
                }
            }
        }
    }

    /// `scene: Textured` changes the colour images (photographs, light) but not the ground
    /// truth, is drawn from the seed (two recordings of one seed match), and the demonstration
    /// names it in its extras.
    #[test]
    fn a_textured_scene_changes_the_colour_only() {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = EnvConfig::default();
        let record = |name: &str, scene| {
            let dir = tmp.path().join(name);
            let rec = RecordConfig { scene, ..small(1) };
            record_background(TaskKind::BlockOnBlock, &cfg, 5, 1, &rec, &dir, &|_, _| {}).unwrap();
            Episode::open(&dir).unwrap()
        };
        let flat = record("flat", SceneStyle::Flat);
        let tex = record("tex", SceneStyle::Textured);
        let again = record("again", SceneStyle::Textured);
        for f in 0..flat.num_frames() {
            assert_eq!(flat.instance(0, f).unwrap(), tex.instance(0, f).unwrap());
            assert_ne!(
                flat.frame(0, f).unwrap().rgb(),
                tex.frame(0, f).unwrap().rgb()
            );
            assert_eq!(tex.frame(0, f).unwrap(), again.frame(0, f).unwrap());
        }
        let dir = tmp.path().join("demo");
        let rec = RecordConfig {
            scene: SceneStyle::Textured,
            ..small(1)
        };
        record_demo(TaskKind::BlockOnBlock, &cfg, 5, &rec, &dir, &|_, _| {}).unwrap();
        let demo = Episode::open(&dir).unwrap();
        assert_eq!(demo.meta().extra["scene"], "textured");
        assert!(!flat.meta().extra.contains_key("scene"));
    }

    #[test]
    fn background_episode_starts_empty_then_shows_each_object() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("bg");
        let cfg = EnvConfig::default();
        let rec = RecordConfig {
            width: 160,
            height: 120,
            ..small(1)
        };
        record_background(TaskKind::RingOnTower, &cfg, 3, 3, &rec, &dir, &|_, _| {}).unwrap();
        let ep = Episode::open(&dir).unwrap();
        assert_eq!(ep.num_frames(), 4);
        let ids: Vec<u16> = ["tower", "ring"]
            .iter()
            .map(|l| ep.meta().instance_id(l).unwrap())
            .collect();
        let empty = ep.instance(0, 0).unwrap().unwrap();
        assert!(ids.iter().all(|&id| empty.mask_of(id).area() == 0));
        assert!(empty.mask_of(crate::world::TABLE_ID).area() > 0);
        for f in 1..4 {
            let inst = ep.instance(0, f).unwrap().unwrap();
            for &id in &ids {
                let visible = inst.mask_of(id).area();
                let rec = ep.meta().frames[f]
                    .objects
                    .iter()
                    .find(|o| o.instance_id == id)
                    .unwrap();
                let amodal = rec.amodal_bbox[0].unwrap();
                assert!(visible > 20, "frame {f}: id {id} shows {visible} px");
                // Unoccluded: the whole silhouette is the visible mask, but for a pixel or two
                // where the resting base, sunk a fraction of a millimetre into the table top,
                // meets it at a grazing angle (2 of 421 px of the tower in the default view).
                let k = ids.iter().position(|&i| i == id).unwrap();
                let whole = ep.meta().extra["amodal_mask_area"][f][k][0]
                    .as_u64()
                    .unwrap() as usize;
                assert!(
                    visible <= whole && whole - visible <= whole / 100,
                    "frame {f}: id {id}: {visible} of {whole} px visible"
                );
                // Unoccluded: the visible mask fills its amodal box.
                let vb = inst.mask_of(id).bbox().unwrap();
                assert!(
                    vb.iou(&amodal) > 0.9,
                    "frame {f}: id {id} {vb:?} vs {amodal:?}"
                );
            }
        }
    }

    /// The sensor named in the config passes every frame through the sensor model and is
    /// written into each view's record; a JPEG quality out of range is refused before
    /// anything is written.
    #[test]
    fn a_sensor_model_changes_the_frames_and_is_recorded() {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = EnvConfig::default();
        let record = |name: &str, sensor, jpeg_quality| {
            let dir = tmp.path().join(name);
            let rec = RecordConfig {
                sensor,
                jpeg_quality,
                ..small(1)
            };
            record_background(TaskKind::BlockOnBlock, &cfg, 2, 1, &rec, &dir, &|_, _| {})
                .map(|_| Episode::open(&dir).unwrap())
        };
        let ideal = record("ideal", SensorModel::Ideal, None).unwrap();
        let real = record("real", SensorModel::RealSense, Some(90)).unwrap();
        assert_eq!(
            ideal.meta().views[0].sensor,
            Some(SensorInfo {
                model: SensorModel::Ideal,
                jpeg_quality: None
            })
        );
        assert_eq!(
            real.meta().views[0].sensor,
            Some(SensorInfo {
                model: SensorModel::RealSense,
                jpeg_quality: Some(90)
            })
        );
        let (a, b) = (ideal.frame(0, 1).unwrap(), real.frame(0, 1).unwrap());
        assert_ne!(a.rgb().as_raw(), b.rgb().as_raw());
        let changed = a
            .depth()
            .as_raw()
            .iter()
            .zip(b.depth().as_raw())
            .filter(|(x, y)| x != y)
            .count();
        assert!(changed > 64 * 48 / 4, "{changed} depths changed");
        let e = record("bad", SensorModel::Ideal, Some(0)).unwrap_err();
        assert!(e.to_string().contains("1..=100"), "{e}");
        assert!(!tmp.path().join("bad").exists());
    }

    #[test]
    fn several_empty_frames_differ_only_by_the_sensors_noise() {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = EnvConfig::default();
        let record = |name: &str, sensor, empty_frames| {
            let rec = RecordConfig {
                sensor,
                empty_frames,
                ..small(1)
            };
            let dir = tmp.path().join(name);
            record_background(TaskKind::BlockOnBlock, &cfg, 2, 2, &rec, &dir, &|_, _| {})
                .map(|s| (s, Episode::open(&dir).unwrap()))
        };
        let (s, ep) = record("ideal", SensorModel::Ideal, 3).unwrap();
        assert_eq!((s.frames, ep.num_frames()), (5, 5));
        let (one_s, one) = record("one", SensorModel::Ideal, 1).unwrap();
        // The same empty scene three times, then the placements of a one-frame episode.
        for f in 0..3 {
            assert_eq!(ep.frame(0, f).unwrap(), one.frame(0, 0).unwrap());
            assert!(
                ep.meta().frames[f]
                    .objects
                    .iter()
                    .all(|o| o.label != "red_cube")
            );
        }
        assert_eq!(ep.frame(0, 3).unwrap(), one.frame(0, 1).unwrap());
        assert_eq!(s.object_centres[3], one_s.object_centres[1]);
        // Through a RealSense the empty frames differ, by noise alone.
        let (_, real) = record("real", SensorModel::RealSense, 3).unwrap();
        let (a, b) = (real.frame(0, 0).unwrap(), real.frame(0, 1).unwrap());
        assert_ne!(a.depth().as_raw(), b.depth().as_raw());
        let e = record("none", SensorModel::Ideal, 0).unwrap_err();
        assert!(e.to_string().contains("empty frames"), "{e}");
    }
}

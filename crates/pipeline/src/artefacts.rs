//! The artefacts one task's imitation is learned from, built from what the method gets and
//! nothing else: the demonstration and the background episode (recorded camera-only), the
//! object bank (background subtraction, named by a click per object), the detector (trained
//! on dreamed images in two rounds: on the bank alone, then with the clutter the demonstration
//! itself shows), and the object and frame-wide time-contrastive embeddings.
//!
//! Every stage reads its episodes as [`Recording`]s, the type without ground truth, and the
//! recordings it makes are camera-only: no instance images or object records exist on disk for
//! a stage to reach. `quickstart` and `experiment` both build through here, so every stage
//! exists once.

use crate::bank::{self, BankSpec};
use crate::error::{PipelineError, Result};
use crate::figures::{
    BackgroundFigures, BankFigures, ClutterFigures, DemoFigures, DetectorFigures, EmbeddingFigures,
    RedreamFigures,
};
use crate::plan::{DEMO_FPS, DEMO_VIEWS, EXTRA_DEMO_SEED, LostRest, TaskPlan, check_cap};
use crate::stages::Stages;
use dreamitate_core::{BBox, Mask, Recording, io};
use dreamitate_detect::refine::{RefineConfig, refine};
use dreamitate_detect::{
    Budget, Detection, Detector, DreamSource, ModelConfig, Progress, SampleSource, Start,
    TrainConfig, TrainReport,
};
use dreamitate_dream::segment::components;
use dreamitate_dream::{
    CropSource, DreamConfig, Dreamer, LabelSpec, ObjectBank, SegmentConfig, background_of, dilate,
    load_backgrounds, paint_out,
};
use dreamitate_embed::blob::BlobColour;
use dreamitate_embed::frame::{FRAME_VIEWS, FrameInput, frame_input_side, median_object_side};
use dreamitate_embed::model::{Embedding, EmbeddingKind};
use dreamitate_embed::net::{NetConfig, Stem};
use dreamitate_embed::perception::Perception;
use dreamitate_embed::pipeline::collect_tubes;
use dreamitate_embed::tube::CropConfig;
use dreamitate_imitate::perceive::Detected;
use dreamitate_sim::env::EnvConfig;
use dreamitate_sim::record::{self, RecordConfig};
use dreamitate_sim::world::EffectorKind;
use serde::{Deserialize, Serialize};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Stage names.
pub mod stage {
    pub const DEMO: &str = "demo";
    pub const BACKGROUND: &str = "background";
    pub const BANK: &str = "bank";
    pub const FIRST_DETECTOR: &str = "detector-bank";
    pub const CLUTTER: &str = "clutter";
    pub const DETECTOR: &str = "detector";
    pub const REDREAM: &str = "redream";
    pub const EMBEDDING: &str = "embedding";
    pub const FRAME_EMBEDDING: &str = "frame-embedding";
}

/// A user's click on an object in the first object frame of the background episode (view 0):
/// the input that names it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Click {
    pub label: String,
    pub x: u32,
    pub y: u32,
}

/// The clicks, in the background stage's folder.
pub const CLICKS: &str = "clicks.json";
/// Placements of the objects in the background episode (frames 1..).
const PLACEMENTS: usize = 4;
/// Frames of the empty scene the background episode starts with, as one records a few seconds
/// of the empty table with a real camera: background subtraction takes their per-pixel median
/// and spread, which a noisy depth sensor needs (one frame of a RealSense carries its own
/// noise and holes into every comparison); with the ideal sensor they are one image five
/// times, so the masks are those of one frame.
pub const EMPTY_FRAMES: usize = 5;
/// A detection counts as explaining its object in a demonstration frame from this score up;
/// a frame where a task object has no such detection gives no clutter (its object could be
/// cut out as a distractor and taught as "not an object").
pub const CLUTTER_MIN_SCORE: f32 = 0.5;
/// Detections per label the clutter stage weighs in each frame (the strongest peak and the
/// next ones, see `Detector::candidates`).
const CLUTTER_CANDIDATES: usize = 3;
/// A detection of an object the effector never carries is that object where its box's centre
/// lies within this share of the larger box's width (and height) of the centre of the object's
/// rest box (the camera is fixed, so a resting object keeps its place in the image): a
/// detection elsewhere is something else. On Block-in-Bowl the bank-only detector scored the
/// white arm as the bowl (0.6-0.9, 20-90 px from the bowl) in most demonstration frames, and
/// the bowl itself, left unexplained, was cut out as clutter and taught as "not an object"
/// (the second round then found the bowl in 0-25 of 81 frames). The bowl's own boxes vary in
/// size with its partial masks (18-38 px wide) but their centres by 4 px. Centroids would not
/// do: the bank-only masks bleed onto the panel in front of the bowl, which moves the bowl's
/// centroid onto the panel (13 cm) in some frames and not others. A place, not an overlap: the
/// boxes of an arm moving a few pixels a frame overlap each other's widely.
const REST_MAX_SHIFT: f32 = 0.25;
/// A detection of a resting object at its rest counts from this score up (elsewhere the
/// clutter stage's [`CLUTTER_MIN_SCORE`] holds): where the object stands is known, so a weaker
/// detection there is still it. The bank-only detectors score the bowl 0.37-0.45 at its rest
/// once the arm reaches over it (and the arm 0.6-0.8 above it); their weakest peaks elsewhere
/// are 0.2-0.3.
const REST_MIN_SCORE: f32 = 0.35;
/// Explained objects are grown by this many pixels before the rest of the foreground is cut,
/// so their anti-aliased rims stay with them.
const EXPLAINED_MARGIN: u8 = 2;
/// Foreground pieces smaller than this are noise, not clutter.
const MIN_CLUTTER_PIXELS: usize = 30;
/// Distractor crops are cut from every 4th demonstration frame, scenes painted from every 2nd.
const CROP_EVERY: usize = 4;
const SCENE_EVERY: usize = 2;
/// Name of a distractor piece that touched a task object: the arm or hand holding or reaching
/// for it (the recipes' dream `holders`).
pub const HOLDER: &str = "holder";
/// Name of every other unexplained piece of foreground.
pub const CLUTTER: &str = "clutter";
/// Checkpoint interval of a capped run: a cut-short run keeps its last checkpoint, and one
/// costs about 1 MB and a few milliseconds, so a short interval loses few steps.
const CAPPED_CHECKPOINT_EVERY: u64 = 50;

fn episode_dir(stages: &Stages, name: &str) -> PathBuf {
    stages.dir(name).join("episode")
}

/// The model folder a detector or embedding stage writes.
pub fn model_dir(stages: &Stages, name: &str) -> PathBuf {
    stages.dir(name).join("model")
}

/// What a real camera and robot give, through the plan's sensor model, in the plan's room.
fn camera_only(plan: &TaskPlan, views: usize, fps: Option<f64>) -> RecordConfig {
    plan.in_room(RecordConfig {
        views,
        fps,
        overwrite: true,
        camera_only: true,
        sensor: plan.sensor.model,
        jpeg_quality: plan.sensor.jpeg_quality,
        ..RecordConfig::default()
    })
}

/// Records the demonstration camera-only (several views, dense frames) and opens it.
pub fn demo(stages: &mut Stages, plan: &TaskPlan) -> Result<Recording> {
    let out = episode_dir(stages, stage::DEMO);
    stages.run(stage::DEMO, "record the demonstration", |_| {
        let s = record::record_demo(
            plan.task(),
            &plan.scene(plan.recipe.demonstrator),
            plan.seed,
            &camera_only(plan, DEMO_VIEWS, Some(DEMO_FPS)),
            &out,
            &|_, _| {},
        )?
        .expect_success(true)?;
        let start_xy: Option<Vec<[f64; 2]>> = s
            .object_centres
            .first()
            .map(|c| c.iter().map(|p| [p[0], p[1]]).collect());
        Ok(DemoFigures {
            frames: s.frames,
            views: s.views,
            success: s.success,
            demonstrator: plan.recipe.demonstrator,
            blackout: plan.recipe.blackout,
            start_xy,
        })
    })?;
    Ok(Recording::open(&out)?)
}

/// Where the simulator set the demonstration's objects at its start, (x, y) per task object:
/// the scene a learner's simulated trials are set up around, as a person would set up the
/// table again for a real robot's trials. Not an input of any stage.
pub fn demo_start_xy(stages: &Stages) -> Result<Option<Vec<[f64; 2]>>> {
    Ok(stages
        .figures::<DemoFigures>(stage::DEMO)?
        .and_then(|f| f.start_xy))
}

/// Records the background episode camera-only (frames `0..EMPTY_FRAMES` the empty scene, the
/// rest the objects apart; no black-out: background subtraction needs clean frames) and the
/// clicks that name its objects, and opens it.
///
/// The clicks stand in for a user's: the simulator's object centres in the first object frame
/// projected through the camera, where a person would click, never the instance images.
pub fn background(stages: &mut Stages, plan: &TaskPlan) -> Result<Recording> {
    let out = episode_dir(stages, stage::BACKGROUND);
    stages.run(stage::BACKGROUND, "record the background episode", |dir| {
        let s = record::record_background(
            plan.task(),
            &EnvConfig::default(),
            plan.seed,
            PLACEMENTS,
            &RecordConfig {
                empty_frames: EMPTY_FRAMES,
                ..camera_only(plan, 1, None)
            },
            &out,
            &|_, _| {},
        )?;
        let rec = Recording::open(&out)?;
        let camera = *rec.camera(0)?;
        let centres = s.object_centres.get(EMPTY_FRAMES).ok_or_else(|| {
            PipelineError::Invalid("the background episode has no object frame".into())
        })?;
        let clicks = rec
            .labels()
            .iter()
            .zip(centres)
            .map(|(label, &c)| {
                let [x, y] = camera.project_world(c).ok_or_else(|| {
                    PipelineError::Invalid(format!("'{label}' is behind the camera"))
                })?;
                Ok(Click {
                    label: label.clone(),
                    x: x.round().max(0.0) as u32,
                    y: y.round().max(0.0) as u32,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        io::write_json(&dir.join(CLICKS), &clicks)?;
        Ok(BackgroundFigures {
            frames: s.frames,
            views: s.views,
            clicks,
        })
    })?;
    Ok(Recording::open(&out)?)
}

/// The clicks the background stage wrote.
pub fn clicks(stages: &Stages) -> Result<Vec<Click>> {
    Ok(io::read_json(&stages.dir(stage::BACKGROUND).join(CLICKS))?)
}

/// The background episode's frames of the empty scene: all but its last `PLACEMENTS` (the
/// first [`EMPTY_FRAMES`]; frame 0 alone in a folder recorded before the empty scene was
/// recorded several times).
pub fn empty_frames(bg: &Recording) -> Vec<usize> {
    (0..bg.num_frames().saturating_sub(PLACEMENTS).max(1)).collect()
}

/// How the bank stage cuts the objects out of the background episode: against its empty
/// frames, in every other frame, named by the clicks, with the default thresholds. The
/// quickstart's evaluation of the bank builds the same.
pub fn bank_spec(bg: &Recording, clicks: &[Click]) -> BankSpec {
    let empty = empty_frames(bg);
    BankSpec {
        view: 0,
        frames: (empty.len()..bg.num_frames()).collect(),
        background_frames: empty,
        names: LabelSpec::Seeds(clicks.iter().map(|c| (c.label.clone(), c.x, c.y)).collect()),
        segment: SegmentConfig::default(),
        allow_border: false,
    }
}

/// Cuts the objects out of the background episode by background subtraction, named by the
/// clicks, and returns the bank's folder (with its naming overlay).
pub fn bank(stages: &mut Stages, plan: &TaskPlan) -> Result<PathBuf> {
    let bg = background(stages, plan)?;
    let named = clicks(stages)?;
    let out = stages.dir(stage::BANK).join("bank");
    stages.run(stage::BANK, "object bank (background subtraction)", |_| {
        let built = bank::build(&bg, &bank_spec(&bg, &named), &out)?;
        Ok(BankFigures {
            crops: built.bank.crops().len(),
            labels: built.bank.labels().to_vec(),
            overlay: out.join(bank::NAMING_OVERLAY),
        })
    })?;
    Ok(out)
}

/// The colour-blob baseline's reference colour of each label: the per-channel median of the
/// bank's crops of it, the colours the object bank showed it (shaded as the camera sees them).
pub fn blob_colours(bank: &ObjectBank) -> Result<Vec<BlobColour>> {
    bank.labels()
        .iter()
        .map(|label| {
            let mut channels: [Vec<u8>; 3] = Default::default();
            for c in bank.crops_of(label).filter(|c| !c.distractor) {
                for p in c.rgba.pixels().filter(|p| p.0[3] > 127) {
                    for (k, v) in channels.iter_mut().enumerate() {
                        v.push(p.0[k]);
                    }
                }
            }
            let median = |v: &mut Vec<u8>| -> Option<u8> {
                v.sort_unstable();
                v.get(v.len() / 2).copied()
            };
            let [r, g, b] = &mut channels;
            match (median(r), median(g), median(b)) {
                (Some(r), Some(g), Some(b)) => Ok(BlobColour {
                    label: label.clone(),
                    rgb: [r, g, b],
                }),
                _ => Err(PipelineError::Invalid(format!(
                    "the bank has no crop of '{label}' to take its colour from"
                ))),
            }
        })
        .collect()
}

/// The minutes of the cap a round has left after `spent_s` seconds of earlier rounds.
fn remaining_cap(plan: &TaskPlan, spent_s: f64) -> Result<Option<f64>> {
    match plan.detector_max_minutes {
        None => Ok(None),
        Some(m) => {
            let left = m - spent_s / 60.0;
            if left <= 0.0 {
                return Err(PipelineError::Invalid(format!(
                    "the detector's {m}-minute cap was spent by its first round"
                )));
            }
            Ok(Some(left))
        }
    }
}

/// A round's figures; the second round adds its own.
fn detector_figures(run: &DetectorRun, cap: Option<f64>, backgrounds: usize) -> DetectorFigures {
    DetectorFigures {
        steps: run.kept_step,
        planned_steps: run.planned_steps,
        reached_steps: run.report.steps,
        cut_short: run.cut_short,
        max_minutes: cap,
        train_seconds: run.report.elapsed_s,
        first_loss: run.report.first_loss,
        last_loss: run.report.last_loss,
        backgrounds,
        first_round_steps: None,
        first_round_seconds: None,
        held_probability: None,
        held_labels: None,
        holder_crops: None,
    }
}

/// What the detector's rounds are made from, every input named, so that the pipeline's stages
/// (which record them under the same root) and a caller with its own recordings (the Python
/// module) run the same rounds on them.
#[derive(Clone, Copy)]
pub struct DetectorInputs<'a> {
    /// The demonstration; its view 0 must be the background episode's camera.
    pub demo: &'a Recording,
    /// The background episode: the empty scene, then the objects apart (the last
    /// `PLACEMENTS` frames, as [`background`] records it).
    pub background: &'a Recording,
    /// The object bank's folder (the [`bank`] stage's).
    pub bank: &'a Path,
    /// Set from another thread to stop the rounds at their next training step or frame (the
    /// Python module's Ctrl-C), failing with [`PipelineError::Stopped`]; the re-dreaming
    /// round sees it only once its fine-tuning ends. The command line passes none.
    pub stop: Option<&'a AtomicBool>,
}

/// What [`detector_rounds`] made: each round's model folder and figures (its `stage.json`'s).
#[derive(Debug, Clone)]
pub struct DetectorRounds {
    pub first: PathBuf,
    pub first_figures: DetectorFigures,
    /// The bank with the demonstration's distractors, and the painted-out scenes.
    pub clutter_bank: PathBuf,
    pub scenes: PathBuf,
    pub clutter_figures: ClutterFigures,
    pub second: PathBuf,
    pub second_figures: DetectorFigures,
    /// The re-dreaming round's model and figures, where the plan asks for rounds.
    pub redream: Option<(PathBuf, RedreamFigures)>,
}

impl DetectorRounds {
    /// The detector the rounds end with: the re-dreamed one where it ran, else the second
    /// round's.
    pub fn model(&self) -> &Path {
        self.redream
            .as_ref()
            .map_or(&self.second, |(model, _)| model)
    }
}

fn stopped(stop: Option<&AtomicBool>) -> bool {
    stop.is_some_and(|s| s.load(Ordering::SeqCst))
}

/// The detector's rounds, from the bank to the refined detector: the first round on the bank
/// alone ([`first_round`]), the clutter cut from the demonstration ([`clutter_round`]), the
/// second round with it ([`second_round`]) and, where `plan.redream_rounds` asks for it, the
/// re-dreaming loop ([`redream_round`]), each a stage under `stages`' root (its folder, its
/// `stage.json`; complete ones are kept). The one implementation of the detector stages:
/// [`refined_detector`] calls it on the pipeline's recordings, the Python module on a user's.
pub fn detector_rounds(
    stages: &mut Stages,
    plan: &TaskPlan,
    inputs: &DetectorInputs,
) -> Result<DetectorRounds> {
    let first = first_round(stages, plan, inputs.background, inputs.bank, inputs.stop)?;
    let (clutter_bank, scenes) = clutter_round(stages, plan, inputs, &first)?;
    let second = second_round(
        stages,
        plan,
        inputs.background,
        &first,
        &clutter_bank,
        &scenes,
        inputs.stop,
    )?;
    let redream = if plan.redream_rounds == 0 {
        None
    } else {
        let out = redream_round(stages, plan, inputs, &second, &clutter_bank, &scenes)?;
        Some((out, figures_of(stages, stage::REDREAM)?))
    };
    Ok(DetectorRounds {
        first_figures: figures_of(stages, stage::FIRST_DETECTOR)?,
        clutter_figures: figures_of(stages, stage::CLUTTER)?,
        second_figures: figures_of(stages, stage::DETECTOR)?,
        first,
        clutter_bank,
        scenes,
        second,
        redream,
    })
}

/// The figures of stage `name`, which ran or was found complete.
fn figures_of<F: serde::de::DeserializeOwned>(stages: &Stages, name: &str) -> Result<F> {
    stages.figures(name)?.ok_or_else(|| PipelineError::Figures {
        stage: name.to_string(),
        reason: "the stage has not run".into(),
    })
}

/// The detector's first round on the pipeline's own background and bank ([`first_round`]).
pub fn first_detector(stages: &mut Stages, plan: &TaskPlan) -> Result<PathBuf> {
    let bg = background(stages, plan)?;
    let bank_dir = bank(stages, plan)?;
    first_round(stages, plan, &bg, &bank_dir, None)
}

/// The detector's first round: dreamed from the bank alone over the empty scene (nothing is
/// held: there are no holder crops yet). Returns its model folder.
pub fn first_round(
    stages: &mut Stages,
    plan: &TaskPlan,
    bg: &Recording,
    bank_dir: &Path,
    stop: Option<&AtomicBool>,
) -> Result<PathBuf> {
    let out = model_dir(stages, stage::FIRST_DETECTOR);
    let progress = stages.progress();
    stages.run(
        stage::FIRST_DETECTOR,
        "train the detector on the bank alone",
        |_| {
            let backgrounds = load_backgrounds(&[bg.dir().to_owned()], &[0], 0, true)?;
            let config = DreamConfig {
                held_probability: 0.0,
                ..plan.recipe.dream.clone()
            };
            let cap = remaining_cap(plan, 0.0)?;
            let run = train_round(
                plan,
                ObjectBank::load(bank_dir)?,
                backgrounds,
                config,
                Budget::Steps(plan.first_round_steps),
                None,
                &out,
                cap,
                progress,
                stop,
            )?;
            Ok(detector_figures(&run, cap, 1))
        },
    )?;
    Ok(out)
}

/// Clutter for the second round, from the demonstration itself (and the plan's extra
/// demonstrations, recorded camera-only): in each frame, the foreground against the empty
/// scene that the first-round detector does not explain as a task object is the arm, the hand
/// or clutter. It is cut into the bank as unlabelled distractors ([`HOLDER`] where it touched
/// an object, [`CLUTTER`] elsewhere), and the frame with the detected objects painted out by
/// the empty scene becomes a cluttered background. Frames where a task object is not found
/// confidently give nothing. Returns the bank with distractors and the folder of scenes.
pub fn clutter(stages: &mut Stages, plan: &TaskPlan) -> Result<(PathBuf, PathBuf)> {
    let demo = demo(stages, plan)?;
    let bg = background(stages, plan)?;
    let bank_dir = bank(stages, plan)?;
    let first = first_detector(stages, plan)?;
    let inputs = DetectorInputs {
        demo: &demo,
        background: &bg,
        bank: &bank_dir,
        stop: None,
    };
    clutter_round(stages, plan, &inputs, &first)
}

/// The clutter stage ([`clutter`]) on `inputs`, cut with the first round's detector `first`.
pub fn clutter_round(
    stages: &mut Stages,
    plan: &TaskPlan,
    inputs: &DetectorInputs,
    first: &Path,
) -> Result<(PathBuf, PathBuf)> {
    let DetectorInputs {
        demo,
        background: bg,
        bank: bank_dir,
        stop,
    } = *inputs;
    let out_bank = stages.dir(stage::CLUTTER).join("bank");
    let out_scenes = stages.dir(stage::CLUTTER).join("scenes");
    let progress = stages.progress();
    stages.run(
        stage::CLUTTER,
        "distractors and scenes from the demonstration",
        |dir| {
            let detector = Detected(Arc::new(Detector::load(first)?));
            let mut bank = ObjectBank::load(bank_dir)?;
            let empty = bg.frame(0, 0)?;
            // The foreground is found against the model of all empty frames (noise-aware);
            // painting out takes one real frame of the empty scene.
            let empty_model = background_of(bg, 0, &empty_frames(bg))?;
            let mut recordings = vec![demo.clone()];
            for k in 0..plan.extra_demos {
                let effector = if k % 2 == 0 {
                    EffectorKind::Robot
                } else {
                    EffectorKind::Hand
                };
                if stopped(stop) {
                    return Err(PipelineError::Stopped);
                }
                let ep_dir = dir.join(format!("extra-{k}"));
                record::record_demo(
                    plan.task(),
                    &plan.scene(effector),
                    EXTRA_DEMO_SEED + plan.seed * 100 + k as u64,
                    &camera_only(plan, 1, None),
                    &ep_dir,
                    &|_, _| {},
                )?;
                recordings.push(Recording::open(&ep_dir)?);
            }
            std::fs::create_dir_all(&out_scenes)
                .map_err(|e| PipelineError::Invalid(format!("{}: {e}", out_scenes.display())))?;
            let mut cut = CutCounts::default();
            let total: usize = recordings.iter().map(|r| r.num_frames()).sum();
            let carried = &plan.recipe.dream.held_labels;
            for (k, rec) in recordings.iter().enumerate() {
                if rec.camera(0)? != bg.camera(0)? {
                    return Err(PipelineError::Invalid(format!(
                        "{}: view 0 is not the camera of the background episode; cutting clutter \
                     needs the same fixed view",
                        rec.dir().display()
                    )));
                }
                let rests = rest_boxes(&detector, rec, carried)?;
                for f in (0..rec.num_frames()).step_by(SCENE_EVERY) {
                    if stopped(stop) {
                        return Err(PipelineError::Stopped);
                    }
                    let frame = rec.frame(0, f)?;
                    let labels = rec.labels();
                    let found = explained_objects(
                        &detector,
                        &frame,
                        labels,
                        &rests,
                        plan.recipe.lost_rest,
                    )?;
                    let Some((explained, elsewhere)) = found else {
                        cut.skipped_frames += 1;
                        continue;
                    };
                    cut.elsewhere += elsewhere;
                    cut.frames += 1;
                    let painted = paint_out(&frame, &empty, &explained)?;
                    io::write_rgb_png(
                        &out_scenes.join(format!("demo{k}_{f:06}.png")),
                        painted.rgb(),
                    )?;
                    cut.scenes += 1;
                    if f % CROP_EVERY == 0 {
                        for c in components(&empty_model, &frame, &SegmentConfig::default())? {
                            let rest = c.mask.subtract(&explained)?;
                            if rest.area() < MIN_CLUTTER_PIXELS {
                                continue;
                            }
                            let touched = c.mask.intersection_area(&explained)? > 0;
                            let name = if touched { HOLDER } else { CLUTTER };
                            let source = CropSource::episode_frame(rec.dir(), 0, f);
                            bank.add_distractor(name, &frame, &rest, source)?;
                            if touched {
                                cut.holders += 1;
                            } else {
                                cut.clutter += 1;
                            }
                        }
                    }
                    progress.update("clutter", (f + 1) as u64, Some(total as u64), None);
                }
            }
            progress.finish("clutter");
            bank.save(&out_bank)?;
            Ok(ClutterFigures {
                extra_demos: plan.extra_demos,
                frames: cut.frames,
                skipped_frames: cut.skipped_frames,
                holders: cut.holders,
                clutter: cut.clutter,
                distractors: cut.holders + cut.clutter,
                scenes: cut.scenes,
                elsewhere: Some(cut.elsewhere),
            })
        },
    )?;
    Ok((out_bank, out_scenes))
}

#[derive(Debug, Default)]
struct CutCounts {
    frames: usize,
    skipped_frames: usize,
    holders: usize,
    clutter: usize,
    scenes: usize,
    elsewhere: usize,
}

/// Where each task object that the effector never carries (not among `carried`) rests in
/// `rec`'s image. Such an object stands where it stood at the start, so its rest is one of the
/// places of its candidate detections (scoring at least [`REST_MIN_SCORE`]) in the first
/// frame: the one with the most evidence over the frames the clutter stage reads (the sum over
/// frames of the best score of a candidate at that place, [`same_place`]), with the union of
/// those candidates' boxes (the image region the object takes up). Evidence from the first
/// frame on matters: on Block-in-Bowl the arm, taken for the bowl, waits above the bowl for
/// longer than one bank-only detector sees the bowl confidently. An object without a
/// candidate in the first frame has no rest, and every frame then counts it as not found.
fn rest_boxes(
    detector: &Detected,
    rec: &Recording,
    carried: &[String],
) -> Result<Vec<(String, Rest)>> {
    let labels = detector.0.labels().to_vec();
    let resting: Vec<usize> = (0..labels.len())
        .filter(|&l| rec.labels().contains(&labels[l]) && !carried.contains(&labels[l]))
        .collect();
    // Per resting label: (frame, box, score) of every candidate that may be it.
    let mut seen: Vec<Vec<(usize, BBox, f32)>> = vec![Vec::new(); labels.len()];
    if !resting.is_empty() {
        for f in (0..rec.num_frames()).step_by(SCENE_EVERY) {
            let candidates = detector.0.candidates(&rec.frame(0, f)?, CLUTTER_CANDIDATES);
            for &l in &resting {
                seen[l].extend(
                    candidates[l]
                        .iter()
                        .filter(|d| d.score >= REST_MIN_SCORE && d.bbox.has_area())
                        .map(|d| (f, d.bbox, d.score)),
                );
            }
        }
    }
    Ok(resting
        .into_iter()
        .filter_map(|l| Some((labels[l].clone(), densest(&seen[l], 0)?)))
        .collect())
}

/// A resting object's place in the image (see [`rest_boxes`]).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Rest {
    /// The box of the first frame that the evidence agrees with.
    at: BBox,
    /// The union of the boxes at that place.
    region: BBox,
}

/// Of the boxes of frame `first` among `seen` (frame, box, score), the one with the most
/// evidence: the sum over frames of the best score of a box at the same place
/// ([`same_place`]), ties broken by the earlier entry, with the union of those boxes; `None`
/// where frame `first` has no box.
fn densest(seen: &[(usize, BBox, f32)], first: usize) -> Option<Rest> {
    let mut best: Option<(Rest, f64)> = None;
    for (_, b, _) in seen.iter().filter(|s| s.0 == first) {
        let members: Vec<&(usize, BBox, f32)> =
            seen.iter().filter(|(_, o, _)| same_place(b, o)).collect();
        let mut per_frame: Vec<(usize, f32)> = members.iter().map(|m| (m.0, m.2)).collect();
        // Highest score first within a frame, so that dedup keeps each frame's best.
        per_frame.sort_by(|x, y| x.0.cmp(&y.0).then(y.1.total_cmp(&x.1)));
        per_frame.dedup_by_key(|m| m.0);
        let evidence: f64 = per_frame.iter().map(|m| f64::from(m.1)).sum();
        let region = members.iter().fold(*b, |u, m| u.union(&m.1));
        if best.is_none_or(|(_, e)| evidence > e) {
            best = Some((Rest { at: *b, region }, evidence));
        }
    }
    best.map(|(r, _)| r)
}

/// Whether two boxes' centres lie within [`REST_MAX_SHIFT`] of the larger one's size of each
/// other, along both image axes.
fn same_place(a: &BBox, b: &BBox) -> bool {
    let ([ax, ay], [bx, by]) = (a.centre(), b.centre());
    (ax - bx).abs() <= REST_MAX_SHIFT * a.w.max(b.w)
        && (ay - by).abs() <= REST_MAX_SHIFT * a.h.max(b.h)
}

/// The pixels of `b` in a `width` × `height` frame.
fn box_mask(b: &BBox, width: u32, height: u32) -> Mask {
    let (x0, y0, x1, y1) = (b.x.floor(), b.y.floor(), b.x1().ceil(), b.y1().ceil());
    Mask::from_fn(width, height, |x, y| {
        let (x, y) = (x as f32, y as f32);
        x >= x0 && x < x1 && y >= y0 && y < y1
    })
}

/// What explains the task objects in `frame`: the union of their chosen detections' masks,
/// each grown by a small margin, and boxes (a resting object's whole rest region), with how
/// many confident detections of a resting object lay away from its rest (`rests`) and were
/// left to be cut as distractors; `None` where some task object has no confident detection
/// (a resting object: none at its rest scoring [`REST_MIN_SCORE`], unless `lost_rest` says it
/// stays there, when its rest region alone explains it). The boxes join the masks because a
/// bank-only mask covers only part of a partly hidden object, and the rest of it would
/// otherwise be cut as "not an object".
fn explained_objects(
    detector: &Detected,
    frame: &dreamitate_core::Frame,
    labels: &[String],
    rests: &[(String, Rest)],
    lost_rest: LostRest,
) -> Result<Option<(Mask, usize)>> {
    let candidates = detector.0.candidates(frame, CLUTTER_CANDIDATES);
    let (w, h) = (frame.width(), frame.height());
    let mut explained = Mask::new(w, h);
    let mut elsewhere = 0;
    for label in labels {
        let Some(l) = detector.0.labels().iter().position(|x| x == label) else {
            return Ok(None);
        };
        let rest = rests.iter().find(|(r, _)| r == label).map(|(_, rest)| rest);
        let Some(Explanation {
            detection,
            region,
            away,
        }) = explain_label(&candidates[l], rest, lost_rest)
        else {
            return Ok(None);
        };
        elsewhere += away;
        let region = box_mask(&region, w, h);
        let with_mask = match detection {
            Some(o) => dilate(&o.mask, EXPLAINED_MARGIN).union(&region),
            None => Ok(region),
        };
        explained = with_mask
            .and_then(|m| explained.union(&m))
            .map_err(|e| PipelineError::Invalid(format!("explained objects: {e}")))?;
    }
    Ok(Some((explained, elsewhere)))
}

/// What explains one task object in a frame ([`explain_label`]).
#[derive(Debug)]
struct Explanation<'a> {
    /// The detection whose mask it takes; `None` for a resting object that stays at its rest
    /// undetected ([`LostRest::Stays`]).
    detection: Option<&'a Detection>,
    /// The image region taken as the object's: the detection's box, or a resting object's
    /// whole rest region.
    region: BBox,
    /// Confident candidates of a resting object away from its rest (left to be cut).
    away: usize,
}

/// The object of one label among its `candidates` (best first): a carried object's best
/// candidate scoring [`CLUTTER_MIN_SCORE`]; a resting object's best candidate at its `rest`
/// scoring [`REST_MIN_SCORE`], or with none, the rest region alone where `lost_rest` says the
/// object stays. `None`: the object is not found and the frame gives nothing.
fn explain_label<'a>(
    candidates: &'a [Detection],
    rest: Option<&Rest>,
    lost_rest: LostRest,
) -> Option<Explanation<'a>> {
    let with_area = candidates.iter().filter(|d| d.bbox.has_area());
    match rest {
        Some(rest) => {
            let (at, away): (Vec<_>, Vec<_>) =
                with_area.partition(|d| same_place(&d.bbox, &rest.at));
            let away = away.iter().filter(|d| d.score >= CLUTTER_MIN_SCORE).count();
            let detection = at.into_iter().find(|d| d.score >= REST_MIN_SCORE);
            (detection.is_some() || lost_rest == LostRest::Stays).then_some(Explanation {
                detection,
                region: rest.region,
                away,
            })
        }
        None => with_area
            .into_iter()
            .find(|d| d.score >= CLUTTER_MIN_SCORE)
            .map(|d| Explanation {
                detection: Some(d),
                region: d.bbox,
                away: 0,
            }),
    }
}

/// Where the second round's backgrounds come from: the empty scene and the clutter stage's
/// painted-out scenes (none where the first round found the objects nowhere).
fn second_round_backgrounds(
    stages: &Stages,
    bg: &Recording,
    scenes: &Path,
) -> Result<Vec<PathBuf>> {
    let painted = stages
        .figures::<ClutterFigures>(stage::CLUTTER)?
        .map_or(0, |f| f.scenes);
    let mut sources = vec![bg.dir().to_owned()];
    if painted > 0 {
        sources.push(scenes.to_owned());
    }
    Ok(sources)
}

/// The detector's second round: fine-tuned from the first on images dreamed from the bank with
/// the demonstration's distractors, over the empty scene and the painted-out demonstration
/// frames, with the recipe's held objects. An interrupted training continues from its last
/// checkpoint. Returns the model folder.
pub fn detector(stages: &mut Stages, plan: &TaskPlan) -> Result<PathBuf> {
    let bg = background(stages, plan)?;
    let first = first_detector(stages, plan)?;
    let (bank_dir, scenes) = clutter(stages, plan)?;
    second_round(stages, plan, &bg, &first, &bank_dir, &scenes, None)
}

/// The detector's second round ([`detector`]): fine-tuned from `first` on the bank with
/// distractors `bank_dir`, over `bg`'s empty scene and the painted-out `scenes`.
pub fn second_round(
    stages: &mut Stages,
    plan: &TaskPlan,
    bg: &Recording,
    first: &Path,
    bank_dir: &Path,
    scenes: &Path,
    stop: Option<&AtomicBool>,
) -> Result<PathBuf> {
    let spent = stages
        .figures::<DetectorFigures>(stage::FIRST_DETECTOR)?
        .map_or(0.0, |f| f.train_seconds);
    let sources = second_round_backgrounds(stages, bg, scenes)?;
    let out = model_dir(stages, stage::DETECTOR);
    let progress = stages.progress();
    stages.run(
        stage::DETECTOR,
        "train the detector on dreamed images with the demonstration's clutter",
        |_| {
            let backgrounds = load_backgrounds(&sources, &[0], 0, true)?;
            let n_backgrounds = backgrounds.len();
            let cap = remaining_cap(plan, spent)?;
            let bank = ObjectBank::load(bank_dir)?;
            let holders = bank.distractors().filter(|c| c.label == HOLDER).count();
            let run = train_round(
                plan,
                bank,
                backgrounds,
                plan.recipe.dream.clone(),
                plan.detector_budget,
                Some(first),
                &out,
                cap,
                progress,
                stop,
            )?;
            Detector::load(&out)?;
            Ok(DetectorFigures {
                first_round_steps: Some(plan.first_round_steps),
                first_round_seconds: Some(spent),
                held_probability: Some(plan.recipe.dream.held_probability),
                held_labels: Some(plan.recipe.dream.held_labels.clone()),
                holder_crops: Some(holders),
                ..detector_figures(&run, cap, n_backgrounds)
            })
        },
    )?;
    Ok(out)
}

/// The detector after the paper's re-dreaming loop on the demonstration: wherever a task object
/// is missed along view 0 after a confident detection, the mask of that last confident
/// detection is cut into the bank, images are dreamed with it and the detector is fine-tuned
/// (`plan.redream_rounds` rounds of `plan.redream_steps` steps at most; the loop stops early
/// once every frame is covered). The loop reads the recording alone, no ground truth. With no
/// rounds it is [`detector`] itself. `demo` is the demonstration the clutter and the
/// re-dreaming read: the plan's own ([`demo`]) or one a user gave. Returns the model folder.
pub fn refined_detector(stages: &mut Stages, plan: &TaskPlan, demo: &Recording) -> Result<PathBuf> {
    let bg = background(stages, plan)?;
    let bank_dir = bank(stages, plan)?;
    let inputs = DetectorInputs {
        demo,
        background: &bg,
        bank: &bank_dir,
        stop: None,
    };
    Ok(detector_rounds(stages, plan, &inputs)?
        .model()
        .to_path_buf())
}

/// The re-dreaming loop's settings in the pipeline: the clutter stage's score threshold,
/// `plan.redream_rounds` rounds of `plan.redream_steps` steps at a quarter of the training's
/// learning rate, the recipe's dreaming, the detector's seed. One definition, so that the
/// stage and its out-of-sample check (`detector redream-check`) run the same loop.
pub fn redream_config(plan: &TaskPlan) -> RefineConfig {
    let defaults = TrainConfig::default();
    RefineConfig {
        threshold: CLUTTER_MIN_SCORE,
        rounds: plan.redream_rounds,
        crops_per_label: 2,
        view: 0,
        train: TrainConfig {
            budget: Budget::Steps(plan.redream_steps),
            warmup_steps: 20,
            learning_rate: defaults.learning_rate / 4.0,
            seed: plan.detector_seed,
            ..defaults
        },
        dream: plan.recipe.dream.clone(),
        seed: plan.detector_seed,
    }
}

/// The re-dreaming stage ([`refined_detector`]) on `inputs`' demonstration, from the second
/// round's `model`, the bank with distractors `bank_dir` and the painted-out `scenes`.
pub fn redream_round(
    stages: &mut Stages,
    plan: &TaskPlan,
    inputs: &DetectorInputs,
    model: &Path,
    bank_dir: &Path,
    scenes: &Path,
) -> Result<PathBuf> {
    let sources = second_round_backgrounds(stages, inputs.background, scenes)?;
    let out = model_dir(stages, stage::REDREAM);
    let progress = stages.progress();
    stages.run(
        stage::REDREAM,
        "re-dream where the detector loses an object",
        |_| {
            let config = redream_config(plan);
            if stopped(inputs.stop) {
                return Err(PipelineError::Stopped);
            }
            let report = refine(
                model,
                inputs.demo,
                None,
                ObjectBank::load(bank_dir)?,
                load_backgrounds(&sources, &[0], 0, true)?,
                &config,
                &out,
                &mut |_, p| {
                    progress.update(
                        stage::REDREAM,
                        p.step,
                        p.total_steps,
                        Some(f64::from(p.loss)),
                    );
                },
            )?;
            progress.finish(stage::REDREAM);
            if stopped(inputs.stop) {
                return Err(PipelineError::Stopped);
            }
            io::write_json(&out.join("redream.json"), &report)?;
            let confident = |cov: &[dreamitate_detect::refine::Coverage]| {
                cov.iter()
                    .map(|c| (c.label.clone(), c.confident_frames))
                    .collect()
            };
            Ok(RedreamFigures {
                rounds: report.rounds.len(),
                crops: report.rounds.iter().map(|r| r.crops.len()).sum(),
                confident_frames_before: report.rounds.first().map(|r| confident(&r.coverage)),
                confident_frames_after: confident(&report.final_coverage),
                frames: report.final_coverage.first().map(|c| c.frames),
            })
        },
    )?;
    Ok(out)
}

/// One round of detector training on images dreamed on the fly.
#[allow(clippy::too_many_arguments)]
fn train_round(
    plan: &TaskPlan,
    bank: ObjectBank,
    backgrounds: Vec<dreamitate_core::Frame>,
    config: DreamConfig,
    budget: Budget,
    fine_tune: Option<&Path>,
    out: &Path,
    max_minutes: Option<f64>,
    progress: &dyn crate::progress::Progress,
    stop: Option<&AtomicBool>,
) -> Result<DetectorRun> {
    let (w, h) = ModelConfig::stride_size(backgrounds[0].width(), backgrounds[0].height());
    let dreamer = Dreamer::new(bank, backgrounds, config, plan.detector_seed)?;
    let source = DreamSource::new(dreamer);
    let model = ModelConfig::new(SampleSource::labels(&source).to_vec(), w, h);
    let defaults = TrainConfig::default();
    let cfg = TrainConfig {
        budget,
        seed: plan.detector_seed,
        checkpoint_every: match max_minutes {
            Some(_) => CAPPED_CHECKPOINT_EVERY,
            None => defaults.checkpoint_every,
        },
        ..defaults
    };
    let name = out
        .parent()
        .and_then(|p| p.file_name())
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "detector".into());
    let run = train_detector(
        &source,
        model,
        cfg,
        out,
        fine_tune,
        max_minutes,
        stop,
        &mut |p| {
            progress.update(&name, p.step, p.total_steps, Some(f64::from(p.loss)));
        },
    )?;
    progress.finish(&name);
    if run.cut_short {
        tracing::warn!(
            "the detector's time cap stopped its training: the model is the checkpoint at step \
             {} of {}",
            run.kept_step,
            run.planned_steps
        );
    }
    Ok(run)
}

/// How a detector run under a wall-clock cap ended.
#[derive(Debug)]
pub(crate) struct DetectorRun {
    report: TrainReport,
    /// The step of the checkpoint the model folder holds: the last planned step, or, when the
    /// cap stopped the run, its last checkpoint before that.
    kept_step: u64,
    /// The steps the run was to take (a step budget's, or a time budget's estimate).
    planned_steps: u64,
    /// The cap stopped the run before its planned steps.
    cut_short: bool,
}

/// Trains into `out` (continuing the checkpoint there, if any; else fresh or from
/// `fine_tune`'s weights), stopping the run at its last checkpoint once its training time, over
/// every session of the run, passes `max_minutes`. The detector crate's step budget has no
/// deadline, and its time budget would make the step count depend on the machine's load,
/// which a step budget exists to avoid. A set `stop` ends the run at its next step with
/// [`PipelineError::Stopped`].
#[allow(clippy::too_many_arguments)]
pub(crate) fn train_detector(
    source: &dyn SampleSource,
    model: ModelConfig,
    cfg: TrainConfig,
    out: &Path,
    fine_tune: Option<&Path>,
    max_minutes: Option<f64>,
    stop: Option<&AtomicBool>,
    on_step: &mut dyn FnMut(&Progress),
) -> Result<DetectorRun> {
    if let Some(m) = max_minutes {
        check_cap(m).map_err(PipelineError::Invalid)?;
    }
    let start = if out.join("train.json").exists() {
        tracing::info!("continuing the detector checkpoint in {}", out.display());
        Start::Resume
    } else if let Some(from) = fine_tune {
        Start::FineTune(from)
    } else {
        Start::Fresh
    };
    let mut stopped_at = None;
    let mut halted = false;
    let report = dreamitate_detect::train(source, model, cfg, out, start, &mut |p| {
        on_step(p);
        if stopped(stop) {
            halted = true;
            return ControlFlow::Break(());
        }
        // Not at the planned last step: its checkpoint is written after this call.
        let over = max_minutes.is_some_and(|m| p.elapsed_s >= m * 60.0);
        if over && p.total_steps != Some(p.step) {
            stopped_at = Some(p.step);
            return ControlFlow::Break(());
        }
        ControlFlow::Continue(())
    })?;
    if halted {
        return Err(PipelineError::Stopped);
    }
    if !out.join("train.json").exists() {
        return Err(PipelineError::Invalid(format!(
            "the detector's {}-minute cap stopped its training at step {} before its first \
             checkpoint",
            max_minutes.unwrap_or_default(),
            stopped_at.unwrap_or(report.steps)
        )));
    }
    let (_, state) = dreamitate_detect::store::read_train_state(out)?;
    Ok(DetectorRun {
        report,
        kept_step: state.step,
        planned_steps: state.total_steps.unwrap_or(state.step),
        cut_short: stopped_at.is_some(),
    })
}

/// Trains a time-contrastive network on `demo` (object tubes from the detector's boxes along
/// the demonstration, as in the paper, or whole frames at `frame` for the frame-wide
/// baseline), holding out the last view to measure time ordering on a view it never saw;
/// returns the model folder.
fn tcn(
    stages: &mut Stages,
    plan: &TaskPlan,
    demo: &Recording,
    detector: Option<&Path>,
    kind: EmbeddingKind,
    frame: Option<FrameInput>,
) -> Result<PathBuf> {
    let (name, title) = match kind {
        EmbeddingKind::ObjectTubes => (stage::EMBEDDING, "train the object embedding"),
        EmbeddingKind::FrameWide => (stage::FRAME_EMBEDDING, "train the frame-wide embedding"),
    };
    let out = model_dir(stages, name);
    let progress = stages.progress();
    stages.run(name, title, |_| {
        let detected = detector
            .map(|d| Ok::<_, PipelineError>(Detected(Arc::new(Detector::load(d)?))))
            .transpose()?;
        let trained = train_tcn(
            demo,
            detected,
            kind,
            frame,
            plan.embed_steps,
            plan.seed,
            0.5,
            &mut |step, loss| {
                progress.update(
                    name,
                    step as u64 + 1,
                    Some(plan.embed_steps as u64),
                    Some(f64::from(loss)),
                );
                ControlFlow::Continue(())
            },
        )?;
        progress.finish(name);
        trained.embedding.save(&out)?;
        let s = &trained.embedding.config.training;
        Ok(EmbeddingFigures {
            steps: s.steps,
            first_loss: s.first_loss,
            final_loss: s.final_loss,
            train_order_accuracy: s.train_order_accuracy,
            heldout_order_accuracy: s.heldout_order_accuracy,
            heldout_view: trained.heldout_view,
            tubes: trained.tubes,
        })
    })?;
    Ok(out)
}

/// A time-contrastive embedding and what it was trained on.
pub struct TrainedEmbedding {
    pub embedding: Embedding,
    /// The demonstration's view held out to measure time ordering (its last, when it has
    /// several; with one view nothing is held out).
    pub heldout_view: usize,
    /// Tubes cut from the demonstration, trained on and held out.
    pub tubes: usize,
}

/// Trains a time-contrastive embedding on `demo` as the pipeline's embedding stages do, for
/// every caller that trains one (the stages, the Python module): object tubes from the
/// detections of `detected` scoring at least `min_score` (frame-wide tubes need no detector),
/// the last view held out when there are several. `on_step` sees each step's loss and may stop
/// the training. The frame-wide embedding also needs its input size and views: its stage
/// ([`frame_embedding`]) gives them.
pub fn train_embedding(
    demo: &Recording,
    detected: Option<Detected>,
    kind: EmbeddingKind,
    steps: usize,
    seed: u64,
    min_score: f32,
    on_step: &mut dyn FnMut(usize, f32) -> ControlFlow<()>,
) -> Result<TrainedEmbedding> {
    train_tcn(demo, detected, kind, None, steps, seed, min_score, on_step)
}

/// [`train_embedding`] with the frame-wide embedding's input (`frame`: its letterboxed
/// input's side, through the strided stem of [`Stem::for_input`], and its views).
#[allow(clippy::too_many_arguments)]
fn train_tcn(
    demo: &Recording,
    detected: Option<Detected>,
    kind: EmbeddingKind,
    frame: Option<FrameInput>,
    steps: usize,
    seed: u64,
    min_score: f32,
    on_step: &mut dyn FnMut(usize, f32) -> ControlFlow<()>,
) -> Result<TrainedEmbedding> {
    let labels = match kind {
        EmbeddingKind::ObjectTubes => demo.labels().to_vec(),
        EmbeddingKind::FrameWide => Vec::new(),
    };
    let (crop, net, views) = match (kind, frame) {
        (EmbeddingKind::ObjectTubes, _) => (CropConfig::default(), NetConfig::default(), 0),
        (EmbeddingKind::FrameWide, Some(f)) => (
            CropConfig {
                size: f.side,
                padding: 0.0,
                ..CropConfig::default()
            },
            NetConfig {
                stem: Stem::for_input(f.side),
                ..NetConfig::default()
            },
            f.views,
        ),
        (EmbeddingKind::FrameWide, None) => {
            return Err(PipelineError::Invalid(
                "the frame-wide embedding needs its input size and views".into(),
            ));
        }
    };
    let tubes = collect_tubes(
        std::slice::from_ref(demo),
        kind,
        &labels,
        &crop,
        min_score,
        &mut |_| match &detected {
            Some(d) => Ok(Box::new(d.clone()) as Box<dyn Perception>),
            None => Err(dreamitate_embed::EmbedError::Config(
                "object tubes need the detector".into(),
            )),
        },
    )?;
    let heldout_view = demo.num_views().saturating_sub(1);
    let (heldout, train_tubes): (Vec<_>, Vec<_>) = tubes
        .into_iter()
        .partition(|t| demo.num_views() > 1 && t.view == heldout_view);
    if train_tubes.is_empty() {
        return Err(PipelineError::Invalid(
            "no training tubes: nothing was detected in the demonstration".into(),
        ));
    }
    let config = dreamitate_embed::train::TrainConfig {
        steps,
        seed,
        views,
        ..Default::default()
    };
    let trained = dreamitate_embed::train::train(
        &train_tubes,
        &heldout,
        kind,
        labels,
        net,
        crop,
        &config,
        match kind {
            EmbeddingKind::ObjectTubes => "detector",
            EmbeddingKind::FrameWide => "frame",
        },
        on_step,
    )?;
    Ok(TrainedEmbedding {
        embedding: trained.embedding,
        heldout_view,
        tubes: train_tubes.len() + heldout.len(),
    })
}

/// The object time-contrastive embedding of `demo`, on the tubes `detector` finds in it.
pub fn embedding(
    stages: &mut Stages,
    plan: &TaskPlan,
    demo: &Recording,
    detector: &Path,
) -> Result<PathBuf> {
    tcn(
        stages,
        plan,
        demo,
        Some(detector),
        EmbeddingKind::ObjectTubes,
        None,
    )
}

/// The frame-wide time-contrastive embedding of `demo` (the TCN baseline), trained as the
/// paper's on many views of the demonstration (its cameras through random warps:
/// [`dreamitate_embed::frame`]) at an input where the objects span as many pixels as in the
/// object crops: their size is the object bank's boxes (background subtraction, what the
/// crops of the method are cut around), not the detector's, so the baseline needs none.
pub fn frame_embedding(stages: &mut Stages, plan: &TaskPlan, demo: &Recording) -> Result<PathBuf> {
    let bank = ObjectBank::load(&bank(stages, plan)?)?;
    let boxes: Vec<BBox> = bank
        .crops()
        .iter()
        .filter(|c| !c.distractor)
        .map(|c| c.bbox)
        .collect();
    let k = demo.camera(0)?.intrinsics;
    let side = frame_input_side(
        k.width,
        k.height,
        median_object_side(&boxes)?,
        &CropConfig::default(),
    )?;
    let frame = FrameInput {
        side,
        views: FRAME_VIEWS,
    };
    tcn(
        stages,
        plan,
        demo,
        None,
        EmbeddingKind::FrameWide,
        Some(frame),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use dreamitate_sim::tasks::TaskKind;

    fn synthetic_run(out: &Path, steps: u64, max_minutes: Option<f64>) -> Result<DetectorRun> {
        use dreamitate_detect::synthetic::Synthetic;
        let source = Synthetic::new(2, 32, 24, 3)?;
        let model = ModelConfig::new(source.labels().to_vec(), 32, 24);
        let cfg = TrainConfig {
            budget: Budget::Steps(steps),
            batch_size: 2,
            warmup_steps: 2,
            checkpoint_every: 5,
            ..TrainConfig::default()
        };
        train_detector(
            &source,
            model,
            cfg,
            out,
            None,
            max_minutes,
            None,
            &mut |_| {},
        )
    }

    #[test]
    fn the_detector_cap_cuts_a_step_budget_short_at_its_last_checkpoint() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        // Within the cap: every planned step, not cut short.
        let done = synthetic_run(&root.join("within"), 7, Some(10.0)).unwrap();
        assert_eq!((done.kept_step, done.planned_steps), (7, 7));
        assert!(!done.cut_short);
        // A cap of 1.2 s on 100,000 steps: stopped, the model is its last checkpoint.
        let out = root.join("capped");
        let cut = synthetic_run(&out, 100_000, Some(0.02)).unwrap();
        assert!(cut.cut_short);
        assert_eq!(cut.planned_steps, 100_000);
        assert!(
            cut.kept_step >= 5 && cut.kept_step.is_multiple_of(5),
            "{cut:?}"
        );
        assert!(cut.kept_step <= cut.report.steps, "{cut:?}");
        assert!(cut.report.elapsed_s >= 1.2, "{cut:?}");
        Detector::load(&out).unwrap();
        // A bad cap is refused by name.
        let err = synthetic_run(&root.join("bad"), 3, Some(0.0)).unwrap_err();
        assert!(err.to_string().contains("time cap"), "{err}");
    }

    #[test]
    fn the_background_stage_names_objects_by_clicks_on_them_without_ground_truth() {
        let tmp = tempfile::tempdir().unwrap();
        for task in [
            TaskKind::BlockOnBlock,
            TaskKind::BlockInBowl,
            TaskKind::RingOnTower,
        ] {
            let plan = TaskPlan::for_task(task, 3).unwrap();
            let mut stages_t = Stages::new(tmp.path().join(task.name()));
            let bg = background(&mut stages_t, &plan).unwrap();
            // Camera-only on disk.
            assert!(!bg.dir().join("cam0").join("instance").exists());
            let clicks = clicks(&stages_t).unwrap();
            assert_eq!(
                clicks.iter().map(|c| c.label.as_str()).collect::<Vec<_>>(),
                bg.labels()
            );
            let bank_dir = bank(&mut stages_t, &plan).unwrap();
            let b = ObjectBank::load(&bank_dir).unwrap();
            assert_eq!(b.labels(), bg.labels());
            assert_eq!(b.crops().len(), PLACEMENTS * bg.labels().len());
            assert!(bank_dir.join(bank::NAMING_OVERLAY).exists());
            // The blob baseline's colours from the bank: each cube reads as its own colour.
            let colours = blob_colours(&b).unwrap();
            for c in &colours {
                let [r, g, bl] = c.rgb.map(i32::from);
                match c.label.as_str() {
                    "red_cube" => assert!(r > g + 40 && r > bl + 40, "{c:?}"),
                    "blue_cube" => assert!(bl > r + 40, "{c:?}"),
                    _ => {}
                }
            }
            // Each named mask lies where the simulator put its object: checked against the
            // ground truth of the same seed recorded separately, for evaluation only.
            let truth_dir = tmp.path().join(format!("{}-truth", task.name()));
            record::record_background(
                task,
                &EnvConfig::default(),
                plan.seed,
                PLACEMENTS,
                &RecordConfig {
                    empty_frames: EMPTY_FRAMES,
                    ..RecordConfig::default()
                },
                &truth_dir,
                &|_, _| {},
            )
            .unwrap();
            let truth = dreamitate_core::Episode::open(&truth_dir).unwrap();
            assert_eq!(empty_frames(&bg), (0..EMPTY_FRAMES).collect::<Vec<_>>());
            let first = EMPTY_FRAMES;
            assert_eq!(truth.frame(0, first).unwrap(), bg.frame(0, first).unwrap());
            let spec = bank_spec(&bg, &clicks);
            let found = dreamitate_dream::extract_from_episode(
                &bg,
                0,
                &spec.background_frames,
                &spec.frames,
                &spec.names,
                &spec.segment,
            )
            .unwrap();
            let iou = dreamitate_dream::iou_against_ground_truth(&truth, 0, &found).unwrap();
            assert!(iou.min > 0.9, "{task:?}: {iou:?}");
        }
    }

    #[test]
    fn a_resting_object_is_where_it_stood_at_the_start_not_where_it_scores_highest() {
        // Block-in-Bowl's first round, as measured with detector seed 1: the bowl's own boxes
        // near (104, 44), 18-36 px wide with its partial masks, scoring 0.55 in the first 8
        // frames and 0.4 once the arm reaches over it; the white arm, scored higher as the
        // bowl in every frame, moves 3 px a frame from (59, 5) and then waits above the bowl
        // for the last 12 frames.
        let sizes = [(30.0, 27.0), (25.0, 21.0), (18.0, 17.0)];
        let bowl = (0..24).map(|k| {
            let (w, h) = sizes[k % 3];
            let score = if k < 8 { 0.55 } else { 0.4 };
            (k, BBox::new(119.0 - w / 2.0, 57.0 - h / 2.0, w, h), score)
        });
        let arm = (0..24).map(|k| {
            let x = 59.0 + 3.0 * k.min(12) as f32;
            (k, BBox::new(x, 5.0, 33.0, 27.0), 0.7)
        });
        let seen: Vec<(usize, BBox, f32)> = arm.chain(bowl).collect();
        let rest = densest(&seen, 0).unwrap();
        assert_eq!(rest.at, BBox::new(104.0, 43.5, 30.0, 27.0));
        // The region is the union of the bowl's boxes alone.
        assert_eq!(rest.region, BBox::new(104.0, 43.5, 30.0, 27.0));
        assert!(seen[..24].iter().all(|s| !same_place(&s.1, &rest.at)));
        assert!(seen[24..].iter().all(|s| same_place(&s.1, &rest.at)));
        // From frame 20 on alone the arm's wait outweighs the bowl (4 × 0.7 against 4 × 0.4):
        // evidence decides among the first frame's places, not the first frame alone.
        let late: Vec<_> = seen.iter().filter(|s| s.0 >= 20).copied().collect();
        assert!(!same_place(&densest(&late, 20).unwrap().at, &rest.at));
        // Without a candidate in the first frame there is no rest.
        assert_eq!(densest(&seen, 1000), None);
        assert_eq!(densest(&[], 0), None);
    }

    #[test]
    fn a_resting_object_lost_under_the_arm_stays_at_its_rest_only_when_asked() {
        let det = |x: f32, y: f32, score: f32| Detection {
            label: "bowl".into(),
            score,
            bbox: BBox::new(x, y, 30.0, 27.0),
            mask: Mask::new(160, 120),
        };
        let rest = Rest {
            at: BBox::new(104.0, 43.5, 30.0, 27.0),
            region: BBox::new(102.0, 42.0, 34.0, 30.0),
        };
        // Block-in-Bowl's first round with the arm over the bowl: the arm scored as the bowl
        // away from the rest, the bowl's own box at its rest under REST_MIN_SCORE.
        let lost = [det(60.0, 5.0, 0.8), det(105.0, 44.0, 0.3)];
        assert!(explain_label(&lost, Some(&rest), LostRest::Skip).is_none());
        let stays = explain_label(&lost, Some(&rest), LostRest::Stays).unwrap();
        assert!(stays.detection.is_none());
        assert_eq!((stays.region, stays.away), (rest.region, 1));
        // Found at its rest, both rules take the detection and the rest region.
        let found = [det(60.0, 5.0, 0.8), det(105.0, 44.0, 0.5)];
        for rule in [LostRest::Skip, LostRest::Stays] {
            let e = explain_label(&found, Some(&rest), rule).unwrap();
            assert_eq!(e.detection.map(|d| d.score), Some(0.5));
            assert_eq!((e.region, e.away), (rest.region, 1));
        }
        // A carried object (no rest) needs a confident candidate under either rule.
        for rule in [LostRest::Skip, LostRest::Stays] {
            assert!(explain_label(&lost[1..], None, rule).is_none());
            let e = explain_label(&found, None, rule).unwrap();
            assert_eq!((e.region, e.away), (found[0].bbox, 0));
        }
    }
}

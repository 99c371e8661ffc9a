//! The object-centric state φ(x) = [appearance of each task object, centroid offsets from the
//! anchor], with a per-object flag for estimates carried over from an earlier frame.
//!
//! A detector misses objects (occlusion, motion blur). Zeroing a missed object's features would
//! tell the reward that the object jumped to the camera centre; instead its last estimate is
//! kept and `missing` says so, as the authors did with centroids. An object that has never been
//! seen has no estimate to keep: online that is an error, offline (a whole episode) the first
//! later estimate is carried backwards, again flagged.

pub use crate::centroid::CentroidSource;
use crate::centroid::{CentroidConfig, object_centroid, spatial_offsets};
use crate::error::{EmbedError, Result};
use crate::frame::FrameFit;
use crate::perception::{FrameRef, ObjectObservation, Perception, best_of};
use crate::track::{CentroidTrack, TrackStatus, Tracking};
use crate::tube::{Crop, CropConfig, crop};
use dreamitate_core::{Camera, Frame, Recording};
use serde::{Deserialize, Serialize};

/// Anything that maps crops to appearance vectors (the trained TCN, or a test double).
pub trait AppearanceEncoder {
    /// How crops must be cut for this encoder.
    fn crop_config(&self) -> &CropConfig;
    /// One embedding per crop, in order.
    fn embed(&self, crops: &[Crop]) -> Result<Vec<Vec<f32>>>;
    /// How a whole frame is fitted into the input (frame-wide encoders).
    fn frame_fit(&self) -> FrameFit {
        FrameFit::Stretch
    }
}

/// What a block of φ measures; per-kind reward weights and the learner's appearance
/// reduction refer to blocks by it.
///
/// Written in files as `appearance`, `frame`, `spatial` (the strings the state and reward
/// files always held). The variants are declared in that alphabetical order because a map
/// keyed by kind (`RewardConfig::block_weights`) is written in the order of the keys, so
/// weight files stay byte-identical to those written with string keys.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BlockKind {
    /// One object's appearance embedding.
    Appearance,
    /// The frame-wide embedding of the whole image (the frame-wide TCN baseline).
    Frame,
    /// One object's centroid offset from the anchor object.
    Spatial,
}

impl BlockKind {
    /// Every kind, in file order.
    pub const ALL: [BlockKind; 3] = [BlockKind::Appearance, BlockKind::Frame, BlockKind::Spatial];

    /// The name used in files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            BlockKind::Appearance => "appearance",
            BlockKind::Frame => "frame",
            BlockKind::Spatial => "spatial",
        }
    }
}

impl std::fmt::Display for BlockKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for BlockKind {
    type Err = EmbedError;

    /// A kind by its name; an unknown name is an error that lists the valid ones.
    fn from_str(s: &str) -> Result<Self> {
        BlockKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                let valid: Vec<&str> = BlockKind::ALL.iter().map(|k| k.name()).collect();
                EmbedError::Config(format!(
                    "unknown block kind '{s}' (valid: {})",
                    valid.join(", ")
                ))
            })
    }
}

/// One named part of the state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Block {
    /// e.g. `appearance:red_cube`, `spatial:blue_cube-red_cube`, `frame`.
    pub name: String,
    pub kind: BlockKind,
    pub values: Vec<f64>,
}

impl Block {
    pub fn new(name: impl Into<String>, kind: BlockKind, values: Vec<f64>) -> Self {
        Self {
            name: name.into(),
            kind,
            values,
        }
    }
}

/// φ(x) for one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct State {
    pub blocks: Vec<Block>,
    /// Per task object (task order): this frame's estimate was carried over from another frame.
    pub missing: Vec<bool>,
}

impl State {
    /// The state as one flat vector (blocks in order), as a policy consumes it.
    pub fn vector(&self) -> Vec<f64> {
        self.blocks
            .iter()
            .flat_map(|b| b.values.iter().copied())
            .collect()
    }
}

/// Which parts φ has and how its centroids are measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateConfig {
    pub appearance: bool,
    pub spatial: bool,
    pub centroid: CentroidConfig,
    /// Observations scoring below this are treated as missed.
    pub min_score: f32,
    /// Gate and track each object's centroid across frames ([`crate::track`]): a detection
    /// farther from its track than the gate is taken for another object (a miss for every
    /// part, appearance included) and a missed object's centroid coasts on its track. The
    /// detector returns one detection per label and, when it loses an object, puts that label
    /// on something else (Ring-on-Tower: the ring's label on another object from the frame
    /// where the ring settles on the tower). [`Tracking::HoldLast`]: the paper's rule, the best detection
    /// taken and a missed object's last estimate kept. Used by [`StateBuilder::update`] and
    /// [`episode_states`], and by the imitation crate's φ; [`StateBuilder::estimate`] is one
    /// frame and has no memory. Left out of a file, the default Kalman track.
    #[serde(default)]
    pub tracking: Tracking,
}

impl Default for StateConfig {
    fn default() -> Self {
        Self {
            appearance: true,
            spatial: true,
            centroid: CentroidConfig::default(),
            min_score: 0.5,
            tracking: Tracking::default(),
        }
    }
}

/// What one frame says about one object; `None` parts were not measurable.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectEstimate {
    pub appearance: Option<Vec<f32>>,
    pub centroid: Option<[f64; 3]>,
    /// How `centroid` was measured (`None` exactly when it is).
    pub centroid_source: Option<CentroidSource>,
}

/// Builds φ(x) frame by frame for a fixed list of task objects (the first is the anchor).
pub struct StateBuilder<'a> {
    labels: Vec<String>,
    config: StateConfig,
    encoder: Option<&'a dyn AppearanceEncoder>,
    last: Vec<Option<ObjectEstimate>>,
    /// Per object, for [`Self::update`]: `None` without tracking.
    tracks: Vec<Option<CentroidTrack>>,
}

impl<'a> StateBuilder<'a> {
    pub fn new(
        labels: Vec<String>,
        config: StateConfig,
        encoder: Option<&'a dyn AppearanceEncoder>,
    ) -> Result<Self> {
        config.centroid.validate()?;
        let track = || {
            config
                .tracking
                .kalman()
                .map(|&c| CentroidTrack::new::<EmbedError>(c))
                .transpose()
        };
        if labels.is_empty() {
            return Err(EmbedError::Config(
                "the state needs at least one object".into(),
            ));
        }
        if !config.appearance && !config.spatial {
            return Err(EmbedError::Config(
                "the state needs appearance, spatial features or both".into(),
            ));
        }
        if config.appearance && encoder.is_none() {
            return Err(EmbedError::Config(
                "appearance features need a trained embedding".into(),
            ));
        }
        if config.spatial && !config.appearance && labels.len() < 2 {
            return Err(EmbedError::Config(
                "spatial features alone need at least two objects".into(),
            ));
        }
        let n = labels.len();
        let tracks = (0..n).map(|_| track()).collect::<Result<_>>()?;
        Ok(Self {
            labels,
            config,
            encoder,
            last: vec![None; n],
            tracks,
        })
    }

    pub fn labels(&self) -> &[String] {
        &self.labels
    }

    /// This frame's estimate of each task object, without memory of earlier frames.
    pub fn estimate(
        &self,
        frame: &Frame,
        camera: &Camera,
        observations: &[ObjectObservation],
    ) -> Result<Vec<Option<ObjectEstimate>>> {
        self.estimate_with(frame, camera, observations, self.config.spatial)
    }

    /// [`Self::estimate`], with centroids where `centroids` says so (the tracks gate on them
    /// even when φ has no spatial part).
    fn estimate_with(
        &self,
        frame: &Frame,
        camera: &Camera,
        observations: &[ObjectObservation],
        centroids: bool,
    ) -> Result<Vec<Option<ObjectEstimate>>> {
        let found: Vec<Option<&ObjectObservation>> = self
            .labels
            .iter()
            .map(|l| best_of(observations, l, self.config.min_score))
            .collect();
        let mut appearance: Vec<Option<Vec<f32>>> = vec![None; self.labels.len()];
        if let (true, Some(enc)) = (self.config.appearance, self.encoder) {
            let mut crops = Vec::new();
            let mut which = Vec::new();
            for (i, o) in found.iter().enumerate() {
                if let Some(o) = o {
                    crops.push(crop(frame, &o.bbox, enc.crop_config())?);
                    which.push(i);
                }
            }
            if !crops.is_empty() {
                for (i, e) in which.into_iter().zip(enc.embed(&crops)?) {
                    appearance[i] = Some(e);
                }
            }
        }
        found
            .iter()
            .zip(appearance)
            .map(|(o, app)| {
                let Some(o) = o else { return Ok(None) };
                let measured = if centroids {
                    object_centroid(
                        &o.mask,
                        &o.bbox,
                        frame.depth(),
                        camera,
                        &self.config.centroid,
                    )?
                } else {
                    None
                };
                let (centroid, centroid_source) = measured.unzip();
                Ok(Some(ObjectEstimate {
                    appearance: app,
                    centroid,
                    centroid_source,
                }))
            })
            .collect()
    }

    /// This frame's estimates for the tracked paths: with centroids whenever there are tracks.
    fn estimate_tracked(
        &self,
        frame: &Frame,
        camera: &Camera,
        observations: &[ObjectObservation],
    ) -> Result<Vec<Option<ObjectEstimate>>> {
        let centroids = self.config.spatial || self.config.tracking.kalman().is_some();
        self.estimate_with(frame, camera, observations, centroids)
    }

    /// Whether an estimate has every part the state needs.
    fn complete(&self, e: &ObjectEstimate) -> bool {
        (!self.config.appearance || e.appearance.is_some())
            && (!self.config.spatial || e.centroid.is_some())
    }

    /// The state of the next frame of a live stream: missed parts keep the last estimate and
    /// raise the object's flag; an object never seen so far is an error.
    pub fn update(
        &mut self,
        frame: &Frame,
        camera: &Camera,
        observations: &[ObjectObservation],
    ) -> Result<State> {
        let estimates = self.estimate_tracked(frame, camera, observations)?;
        let mut missing = vec![false; self.labels.len()];
        for (i, e) in estimates.into_iter().enumerate() {
            let (e, tracked) = gate(&mut self.tracks[i], e);
            missing[i] = e.as_ref().is_none_or(|e| !self.complete(e));
            self.last[i] = with_tracked(merge(e.as_ref(), self.last[i].as_ref()), tracked);
        }
        let full: Vec<ObjectEstimate> = self
            .last
            .iter()
            .zip(&self.labels)
            .map(|(e, l)| match e {
                Some(e) if self.complete(e) => Ok(e.clone()),
                _ => Err(EmbedError::NeverObserved {
                    label: l.clone(),
                    what: "the frames so far".into(),
                }),
            })
            .collect::<Result<_>>()?;
        Ok(self.assemble(&full, missing))
    }

    /// φ from complete per-object estimates.
    pub fn assemble(&self, estimates: &[ObjectEstimate], missing: Vec<bool>) -> State {
        let mut blocks = Vec::new();
        if self.config.appearance {
            for (l, e) in self.labels.iter().zip(estimates) {
                let v = e.appearance.as_deref().unwrap_or(&[]);
                blocks.push(Block::new(
                    format!("appearance:{l}"),
                    BlockKind::Appearance,
                    v.iter().map(|&x| x as f64).collect(),
                ));
            }
        }
        if self.config.spatial && self.labels.len() > 1 {
            let anchor = estimates[0].centroid.unwrap_or_default();
            for (l, e) in self.labels.iter().zip(estimates).skip(1) {
                blocks.push(Block::new(
                    format!("spatial:{l}-{}", self.labels[0]),
                    BlockKind::Spatial,
                    spatial_offsets(anchor, &[e.centroid.unwrap_or_default()]),
                ));
            }
        }
        State { blocks, missing }
    }
}

/// Passes this frame's estimate of one object through its track (if any): a centroid the gate
/// rejects drops the whole estimate (the detection was of something else), an accepted one is
/// replaced by the track's filtered position. Returns the estimate to merge and the track's
/// position (`None` without a track or before the object's first measurement).
fn gate(
    track: &mut Option<CentroidTrack>,
    estimate: Option<ObjectEstimate>,
) -> (Option<ObjectEstimate>, Option<[f64; 3]>) {
    let Some(track) = track else {
        return (estimate, None);
    };
    let measured = estimate.as_ref().and_then(|e| e.centroid);
    match track.step(measured) {
        None => (estimate, None),
        Some((p, TrackStatus::Measured)) => (
            estimate.map(|e| ObjectEstimate {
                centroid: Some(p),
                ..e
            }),
            Some(p),
        ),
        Some((p, _)) if measured.is_some() => (None, Some(p)),
        Some((p, _)) => (estimate, Some(p)),
    }
}

/// A merged estimate whose centroid is the track's where there is one (a coasting track has
/// moved on from the last measurement).
fn with_tracked(
    merged: Option<ObjectEstimate>,
    tracked: Option<[f64; 3]>,
) -> Option<ObjectEstimate> {
    match (merged, tracked) {
        (Some(e), Some(p)) => Some(ObjectEstimate {
            centroid: Some(p),
            ..e
        }),
        (merged, _) => merged,
    }
}

/// `now`'s parts where measured, else `last`'s.
fn merge(now: Option<&ObjectEstimate>, last: Option<&ObjectEstimate>) -> Option<ObjectEstimate> {
    match (now, last) {
        (None, None) => None,
        (Some(n), None) => Some(n.clone()),
        (None, Some(l)) => Some(l.clone()),
        (Some(n), Some(l)) => Some(ObjectEstimate {
            appearance: n.appearance.clone().or_else(|| l.appearance.clone()),
            centroid: n.centroid.or(l.centroid),
            centroid_source: if n.centroid.is_some() {
                n.centroid_source
            } else {
                l.centroid_source
            },
        }),
    }
}

/// φ of one frame of a recorded episode, with where it sits in the episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameState {
    pub index: usize,
    pub step: usize,
    pub time: f64,
    pub state: State,
}

/// φ for every frame of one view of an episode. Gaps are filled from the nearest earlier
/// estimate, leading gaps from the first later one; all filled objects are flagged.
pub fn episode_states(
    builder: &StateBuilder<'_>,
    episode: &Recording,
    view: usize,
    perception: &dyn Perception,
) -> Result<Vec<FrameState>> {
    let camera = *episode.camera(view)?;
    let n = episode.num_frames();
    let mut per_frame = Vec::with_capacity(n);
    for index in 0..n {
        let frame = episode.frame(view, index)?;
        let obs = perception.observe(&frame, FrameRef { view, index })?;
        per_frame.push(builder.estimate_tracked(&frame, &camera, &obs)?);
    }
    let k = builder.labels.len();
    let mut filled: Vec<Vec<Option<ObjectEstimate>>> = vec![vec![None; k]; n];
    let mut missing = vec![vec![false; k]; n];
    for obj in 0..k {
        let mut track = builder
            .config
            .tracking
            .kalman()
            .map(|&c| CentroidTrack::new::<EmbedError>(c))
            .transpose()?;
        let mut last: Option<ObjectEstimate> = None;
        for f in 0..n {
            let (now, tracked) = gate(&mut track, per_frame[f][obj].take());
            missing[f][obj] = now.as_ref().is_none_or(|e| !builder.complete(e));
            last = with_tracked(merge(now.as_ref(), last.as_ref()), tracked);
            filled[f][obj] = last.clone();
        }
        // Leading frames: carry the first complete estimate backwards.
        let first = filled
            .iter()
            .map(|row| row[obj].clone())
            .find(|e| e.as_ref().is_some_and(|e| builder.complete(e)))
            .flatten()
            .ok_or_else(|| EmbedError::NeverObserved {
                label: builder.labels[obj].clone(),
                what: format!("view {view} of {}", episode.dir().display()),
            })?;
        for row in &mut filled {
            match &mut row[obj] {
                Some(e) if builder.complete(e) => break,
                slot => *slot = merge(slot.as_ref(), Some(&first)),
            }
        }
    }
    let meta = episode.meta();
    Ok(filled
        .into_iter()
        .zip(missing)
        .enumerate()
        .map(|(index, (row, miss))| {
            // Every slot is complete: later gaps merge with a complete earlier estimate and
            // leading gaps were filled above.
            let est: Vec<ObjectEstimate> = row.into_iter().flatten().collect();
            FrameState {
                index,
                step: meta.frames[index].step,
                time: meta.frames[index].time,
                state: builder.assemble(&est, miss),
            }
        })
        .collect())
}

/// φ of the frame-wide baseline: the embedding of the whole frame, one block.
pub fn frame_state(frame: &Frame, encoder: &dyn AppearanceEncoder) -> Result<State> {
    let full = encoder.frame_fit().frame_box(frame.width(), frame.height());
    let cfg = CropConfig {
        padding: 0.0,
        ..*encoder.crop_config()
    };
    let c = crop(frame, &full, &cfg)?;
    let e = encoder.embed(std::slice::from_ref(&c))?;
    let v = e.into_iter().next().unwrap_or_default();
    Ok(State {
        blocks: vec![Block::new(
            "frame",
            BlockKind::Frame,
            v.into_iter().map(|x| x as f64).collect(),
        )],
        missing: Vec::new(),
    })
}

/// The state at each control step: the first frame recorded for that step (the observation the
/// step's action was chosen from). Episodes without steps use every frame.
pub fn step_states(states: &[FrameState]) -> Vec<&FrameState> {
    let mut out: Vec<&FrameState> = Vec::new();
    for s in states {
        if out.last().is_none_or(|l| l.step != s.step) {
            out.push(s);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::centroid::CentroidFrame;
    use crate::track::TrackerConfig;
    use dreamitate_core::{BBox, DepthImage, Intrinsics, Mask, Pose, RgbImage};

    /// Encodes a crop as its mean red value: enough to see which crop went where.
    struct MeanRed(CropConfig);
    impl AppearanceEncoder for MeanRed {
        fn crop_config(&self) -> &CropConfig {
            &self.0
        }
        fn embed(&self, crops: &[Crop]) -> Result<Vec<Vec<f32>>> {
            Ok(crops
                .iter()
                .map(|c| {
                    let n = c.depth.len();
                    vec![c.rgb[..n].iter().sum::<f32>() / n as f32]
                })
                .collect())
        }
    }

    fn camera() -> Camera {
        Camera {
            intrinsics: Intrinsics::from_fov_y(32, 24, 60.0),
            pose: Pose::IDENTITY,
            depth_scale: 0.001,
        }
    }

    fn obs(label: &str, x0: u32) -> ObjectObservation {
        let mask = Mask::from_fn(32, 24, |x, y| {
            (x0..x0 + 4).contains(&x) && (8..12).contains(&y)
        });
        ObjectObservation {
            label: label.into(),
            score: 0.9,
            bbox: BBox::new(x0 as f32, 8.0, 4.0, 4.0),
            mask,
        }
    }

    fn frame(depth_m: f32) -> Frame {
        let mut d = DepthImage::new(32, 24);
        d.as_raw_mut().fill(depth_m);
        Frame::new(
            RgbImage::from_pixel(32, 24, dreamitate_core::Rgb([200, 0, 0])),
            d,
        )
        .unwrap()
    }

    fn config() -> StateConfig {
        StateConfig {
            centroid: CentroidConfig {
                frame: CentroidFrame::Camera,
                ..Default::default()
            },
            ..Default::default()
        }
    }

    #[test]
    fn missed_detection_keeps_last_estimate_with_flag() {
        let enc = MeanRed(CropConfig {
            size: 8,
            ..Default::default()
        });
        let labels = vec!["a".to_string(), "b".to_string()];
        let paper = StateConfig {
            tracking: Tracking::HoldLast,
            ..config()
        };
        let mut b = StateBuilder::new(labels, paper, Some(&enc)).unwrap();
        let cam = camera();
        let s0 = b
            .update(&frame(1.0), &cam, &[obs("a", 4), obs("b", 20)])
            .unwrap();
        assert_eq!(s0.missing, vec![false, false]);
        assert_eq!(s0.blocks.len(), 3);
        assert_eq!(s0.blocks[2].name, "spatial:b-a");
        let off0 = s0.blocks[2].values.clone();
        assert!(off0[0] > 0.0);
        // "b" is missed, "a" moves further away: b's centroid is kept, so the offset changes
        // only through the anchor, and b is flagged.
        let s1 = b.update(&frame(2.0), &cam, &[obs("a", 4)]).unwrap();
        assert_eq!(s1.missing, vec![false, true]);
        assert_eq!(s1.blocks[1].values, s0.blocks[1].values);
        assert!(s1.blocks[2].values.iter().all(|v| v.is_finite()));
        assert_ne!(s1.blocks[2].values, off0);
        // An observation below the score threshold is a miss too.
        let mut weak = obs("a", 4);
        weak.score = 0.1;
        let s2 = b.update(&frame(2.0), &cam, &[weak, obs("b", 20)]).unwrap();
        assert_eq!(s2.missing, vec![true, false]);
    }

    /// The detector puts a label on another object: with tracking the far detection is a miss
    /// (flagged, appearance kept from before, centroid on the track), without it φ jumps.
    #[test]
    fn a_far_detection_is_gated_out_by_the_track() {
        let enc = MeanRed(CropConfig {
            size: 8,
            ..Default::default()
        });
        let cam = camera();
        let labels = vec!["a".to_string(), "b".to_string()];
        let run = |tracking| {
            let cfg = StateConfig {
                tracking,
                ..config()
            };
            let mut b = StateBuilder::new(labels.clone(), cfg, Some(&enc)).unwrap();
            let mut states = Vec::new();
            for _ in 0..3 {
                states.push(
                    b.update(&frame(1.0), &cam, &[obs("a", 4), obs("b", 20)])
                        .unwrap(),
                );
            }
            // "b"'s label on something 12 px (about 0.6 m at 1 m) away, in a green patch.
            let (mut rgb, depth) = frame(1.0).into_parts();
            for y in 8..12 {
                for x in 6..10 {
                    rgb.put_pixel(x, y, dreamitate_core::Rgb([0, 200, 0]));
                }
            }
            let far = Frame::new(rgb, depth).unwrap();
            states.push(b.update(&far, &cam, &[obs("a", 4), obs("b", 6)]).unwrap());
            states
        };
        let tracked = run(Tracking::default());
        let (before, after) = (&tracked[2], &tracked[3]);
        assert_eq!(after.missing, vec![false, true]);
        assert_eq!(after.blocks[1], before.blocks[1], "b's appearance is kept");
        let moved = (0..3)
            .map(|a| (after.blocks[2].values[a] - before.blocks[2].values[a]).abs())
            .fold(0.0, f64::max);
        assert!(moved < 1e-3, "b's offset moved by {moved} m");
        let paper = run(Tracking::HoldLast);
        assert_eq!(paper[3].missing, vec![false, false]);
        assert_ne!(paper[3].blocks[1], paper[2].blocks[1]);
        assert!(paper[3].blocks[2].values[0] < paper[2].blocks[2].values[0] - 0.3);
    }

    #[test]
    fn sliver_of_a_mask_falls_back_to_the_amodal_box() {
        let cfg = StateConfig {
            appearance: false,
            ..config()
        };
        let b = StateBuilder::new(vec!["a".into(), "b".into()], cfg, None).unwrap();
        let cam = camera();
        let whole = b.estimate(&frame(1.0), &cam, &[obs("a", 4)]).unwrap();
        let whole = whole[0].clone().unwrap();
        assert_eq!(whole.centroid_source, Some(CentroidSource::VisibleMask));
        // Two visible pixels are below `min_pixels`: the box's centre ray at the box's depth,
        // which for a flat scene is where the full mask put the object.
        let mut sliver = obs("a", 4);
        sliver.mask = Mask::from_fn(32, 24, |x, y| y == 8 && (4..6).contains(&x));
        let e = b.estimate(&frame(1.0), &cam, &[sliver.clone()]).unwrap();
        let e = e[0].clone().unwrap();
        assert_eq!(e.centroid_source, Some(CentroidSource::AmodalBox));
        let (c, w) = (e.centroid.unwrap(), whole.centroid.unwrap());
        assert!((0..3).all(|a| (c[a] - w[a]).abs() < 1e-9), "{c:?} vs {w:?}");
        // No depth anywhere in the box: no estimate at all, not a made-up one.
        let e = b.estimate(&frame(0.0), &cam, &[sliver]).unwrap();
        let e = e[0].clone().unwrap();
        assert_eq!((e.centroid, e.centroid_source), (None, None));
    }

    #[test]
    fn never_seen_is_an_error_and_layout_is_named() {
        let labels = vec!["a".to_string(), "b".to_string()];
        let cfg = StateConfig {
            appearance: false,
            ..config()
        };
        let mut b = StateBuilder::new(labels.clone(), cfg.clone(), None).unwrap();
        let err = b
            .update(&frame(1.0), &camera(), &[obs("a", 4)])
            .unwrap_err();
        assert!(matches!(err, EmbedError::NeverObserved { ref label, .. } if label == "b"));
        // Appearance without an encoder is refused up front.
        assert!(StateBuilder::new(labels, config(), None).is_err());
        // No depth under the mask: the object is flagged, the old centroid kept.
        let mut b = StateBuilder::new(vec!["a".into(), "b".into()], cfg, None).unwrap();
        let s = b
            .update(&frame(1.0), &camera(), &[obs("a", 4), obs("b", 20)])
            .unwrap();
        let s2 = b
            .update(&frame(0.0), &camera(), &[obs("a", 4), obs("b", 20)])
            .unwrap();
        assert_eq!(s2.missing, vec![true, true]);
        assert_eq!(s.blocks, s2.blocks);
    }

    /// State settings as earlier builds wrote them (the tracking field `null`, a bare tracker,
    /// or left out) load as what they meant, and the current form round-trips.
    #[test]
    fn state_settings_of_earlier_builds_load() {
        let current = serde_json::to_value(StateConfig::default()).unwrap();
        let with = |tracking: Option<serde_json::Value>| {
            let mut v = current.clone();
            let map = v.as_object_mut().unwrap();
            match tracking {
                Some(t) => map.insert("tracking".into(), t),
                None => map.remove("tracking"),
            };
            serde_json::from_value::<StateConfig>(v).unwrap().tracking
        };
        assert_eq!(with(Some(serde_json::Value::Null)), Tracking::HoldLast);
        let bare = serde_json::to_value(TrackerConfig {
            max_coast: 2,
            ..TrackerConfig::default()
        })
        .unwrap();
        assert_eq!(with(Some(bare)).kalman().map(|c| c.max_coast), Some(2));
        assert_eq!(with(None), Tracking::Kalman(TrackerConfig::default()));
        assert_eq!(
            serde_json::from_value::<StateConfig>(current).unwrap(),
            StateConfig::default()
        );
    }
}

//! Per-object tracking of the 3D centroid through missed detections.
//!
//! The paper keeps a missed object's last estimate. That is right for an object at rest but
//! wrong for the carried one: while an occluder hides it, the arm keeps moving it, and a frozen
//! centroid tells the reward the object stopped. A constant-velocity Kalman filter instead
//! extrapolates for up to `max_coast` frames, then holds its last extrapolation (a long gap
//! makes velocity guesses worse than standing still). Every output says whether it was
//! measured, is coasting, or is held.
//!
//! The filter runs per axis: with isotropic noise the three axes are independent, so three
//! 2-state filters are exactly the 6-state filter, without a 6×6 inverse.
//!
//! One tracker serves every consumer of φ: the state builder gates each object's detections
//! with it (so reward curves from detector perception do not jump to another object that the
//! detector took for this one), and the imitation crate's rollouts bridge occlusions with it.

use crate::error::{EmbedError, Result};
use serde::{Deserialize, Serialize};

/// Filter settings, in metres and frames.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackerConfig {
    /// Standard deviation of a centroid measurement.
    pub measurement_std: f64,
    /// Standard deviation of the velocity change per frame (the unmodelled acceleration).
    pub acceleration_std: f64,
    /// Frames the filter extrapolates through a gap before it holds still.
    pub max_coast: usize,
    /// A measurement farther than this from the prediction (times one plus the frames since
    /// the last accepted one) is taken for a false detection and treated as a miss. The
    /// detector returns one detection per label and, when it loses an object, puts it on
    /// something else: on Block-in-Bowl's demonstration it places the cube more than 10 px
    /// from the truth in 25 of 81 frames, 11 of them with a score ≥ 0.8, so no score
    /// threshold removes them. `None` accepts every measurement.
    #[serde(default)]
    pub gate_m: Option<f64>,
    /// After this many rejected measurements in a row the track restarts at the latest one:
    /// a track that began on a false detection must not reject the true object forever.
    #[serde(default = "default_reacquire")]
    pub reacquire_after: usize,
    /// How far a detection's score is trusted (see [`ScoreWeighting`]); `None` trusts every
    /// measurement fully, the caller having thresholded the scores.
    #[serde(default)]
    pub score_weighting: Option<ScoreWeighting>,
    /// Standard deviation of a carried object's motion per frame beyond the tool's (see
    /// [`CentroidTrack::step_carried`]); `None` predicts every object with the constant
    /// velocity model, carried or not.
    #[serde(default)]
    pub carried_std: Option<f64>,
    /// An object measured from fewer visible pixels than this fraction of the most it showed
    /// earlier in the episode is taken for hidden: the measurement is a miss and the track
    /// bridges it. A sliver's centroid is not the object's: on Block-in-Bowl with the
    /// placement hidden (`--occlusion full-late`) the screen that hides the cube also covers
    /// the bowl below it, down to 3 of its 467 pixels after the release, and the
    /// segmentation's centroid of those 3 lay 97 mm off the bowl along the camera ray in the
    /// demonstration (31–60 mm, median, in the learned controllers' rollouts); φ, the cube's
    /// offset from the bowl, then ended as far off in the steps the cost weighs most. `None`
    /// (the default, and what files without the field mean) keeps every measurement; 0.5
    /// lifted that task from 84 to 94 % on the validation starts (docs/DESIGN.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_visible_fraction: Option<f64>,
}

/// Detections between `floor` and `full` are measurements with less trust instead of misses.
///
/// A hard score threshold cannot serve every task: the carried cube scores 0.3–0.5 in
/// Block-on-Block's rollout frames (a 0.5 threshold turns them into misses), while on
/// Block-in-Bowl a 0.3 threshold lets low-scoring labels on black-out patches and occluders
/// through. A measurement with score s has trust t = (s − `floor`) / (`full` − `floor`),
/// clipped to [0, 1]: its standard deviation grows to σ / t and its gate shrinks to t times the
/// full gate, so a weak detection near the track still counts (a little) while a weak one far
/// from it is rejected, and trust fades to nothing at the floor instead of jumping there. A
/// weak detection never restarts a track (only a confident one can say the track was wrong).
/// `floor` = `full` is the hard threshold.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScoreWeighting {
    /// Detections scoring below this are misses.
    pub floor: f32,
    /// Detections scoring at least this are fully trusted.
    pub full: f32,
}

impl ScoreWeighting {
    /// Trust in a detection with `score`: 0 at the floor and below, rising linearly to 1 at
    /// `full`.
    pub fn trust(&self, score: f32) -> f64 {
        if score >= self.full {
            1.0
        } else if score <= self.floor {
            0.0
        } else {
            f64::from((score - self.floor) / (self.full - self.floor))
        }
    }
}

fn default_reacquire() -> usize {
    3
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            // Centroids from masks and depth are good to a few millimetres on resting objects.
            measurement_std: 0.005,
            // The arm changes velocity by up to one 3 cm step per frame.
            acceleration_std: 0.01,
            max_coast: 5,
            // The arm moves the held object by at most about one 3 cm step per frame.
            gate_m: Some(0.08),
            reacquire_after: default_reacquire(),
            score_weighting: None,
            carried_std: None,
            min_visible_fraction: None,
        }
    }
}

impl TrackerConfig {
    pub fn validate(&self) -> Result<()> {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        if ok(self.measurement_std)
            && ok(self.acceleration_std)
            && self.gate_m.is_none_or(ok)
            && self.carried_std.is_none_or(ok)
            && self.reacquire_after > 0
            && self
                .min_visible_fraction
                .is_none_or(|f| f.is_finite() && f > 0.0 && f <= 1.0)
            && self.score_weighting.is_none_or(|w| {
                w.floor.is_finite() && w.floor > 0.0 && w.full.is_finite() && w.full >= w.floor
            })
        {
            Ok(())
        } else {
            Err(EmbedError::Config(format!(
                "tracker noise levels and gate must be finite and > 0, reacquire_after > 0, \
                 score weighting 0 < floor <= full, carried std > 0, 0 < min visible fraction \
                 <= 1: {self:?}"
            )))
        }
    }
}

/// How φ bridges a missed or implausible detection: the one tracking setting of every
/// consumer of φ (embed's [`crate::state::StateBuilder`], the imitation crate's rollouts and
/// every command-line tool).
///
/// Written as `{"kind": "hold_last"}` or `{"kind": "kalman", <the tracker's fields>}`. Files
/// written before the setting had one definition are read too: embed's state settings held
/// `null` for the paper's rule and a bare [`TrackerConfig`] for the Kalman track.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "StoredTracking")]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Tracking {
    /// The paper's rule: the best detection of each frame taken, a missed object's last
    /// estimate kept.
    HoldLast,
    /// A constant-velocity Kalman track per object (see the module notes), which gates
    /// detections and extrapolates through gaps.
    Kalman(TrackerConfig),
}

impl Tracking {
    /// The Kalman track's settings; `None` for the paper's rule.
    pub fn kalman(&self) -> Option<&TrackerConfig> {
        match self {
            Tracking::HoldLast => None,
            Tracking::Kalman(c) => Some(c),
        }
    }

    /// Checks the Kalman track's settings ([`TrackerConfig::validate`]).
    pub fn validate(&self) -> Result<()> {
        self.kalman().map_or(Ok(()), TrackerConfig::validate)
    }
}

impl Default for Tracking {
    /// The Kalman track with the default settings (what a state setting without the field
    /// always meant).
    fn default() -> Self {
        Tracking::Kalman(TrackerConfig::default())
    }
}

/// Every form a [`Tracking`] has been written in: the tagged form (an object with a `kind`),
/// and embed's earlier `Option<TrackerConfig>` (`null`, or a tracker's fields without a
/// `kind`). Read through a JSON value rather than an untagged enum so that a bad field in
/// either form is reported as itself, not as "matched no variant".
#[derive(Deserialize)]
#[serde(transparent)]
struct StoredTracking(serde_json::Value);

/// The tagged form, [`Tracking`]'s own derive without the fallback.
#[derive(Deserialize)]
#[serde(remote = "Tracking", rename_all = "snake_case", tag = "kind")]
enum TaggedTracking {
    HoldLast,
    Kalman(TrackerConfig),
}

impl TryFrom<StoredTracking> for Tracking {
    type Error = serde_json::Error;

    fn try_from(StoredTracking(v): StoredTracking) -> std::result::Result<Self, Self::Error> {
        if v.is_null() {
            Ok(Tracking::HoldLast)
        } else if v.get("kind").is_some() {
            TaggedTracking::deserialize(v)
        } else {
            TrackerConfig::deserialize(v).map(Tracking::Kalman)
        }
    }
}

/// Where a track's estimate for this frame came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", content = "frames")]
pub enum TrackStatus {
    /// Updated with this frame's measurement.
    Measured,
    /// Predicted without a measurement, this many frames into the gap.
    Coasting(usize),
    /// The gap is longer than `max_coast`: the last extrapolation is held.
    Held(usize),
}

impl TrackStatus {
    /// Whether this frame had no measurement of the object.
    pub fn missing(&self) -> bool {
        !matches!(self, TrackStatus::Measured)
    }
}

/// One axis: position and velocity with their 2×2 covariance.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Axis {
    x: [f64; 2],
    p: [[f64; 2]; 2],
}

impl Axis {
    fn predict(&mut self, q: f64) {
        let [x, v] = self.x;
        self.x = [x + v, v];
        let [[a, b], [c, d]] = self.p;
        // F P Fᵀ + Q with F = [[1, 1], [0, 1]], Q the white-acceleration model over one frame.
        self.p = [
            [a + b + c + d + q / 4.0, b + d + q / 2.0],
            [c + d + q / 2.0, d + q],
        ];
    }

    /// Prediction of an object that moved rigidly with the tool by `d`: the tool's motion is
    /// known, so only `q` (the object's slip against the tool) is uncertain; the velocity is
    /// set to rest, what a released object does.
    fn carry(&mut self, d: f64, q: f64) {
        self.x = [self.x[0] + d, 0.0];
        let [[a, _], [_, v]] = self.p;
        self.p = [[a + q, 0.0], [0.0, v]];
    }

    fn update(&mut self, z: f64, r: f64) {
        let s = self.p[0][0] + r;
        let k = [self.p[0][0] / s, self.p[1][0] / s];
        let y = z - self.x[0];
        self.x = [self.x[0] + k[0] * y, self.x[1] + k[1] * y];
        let [[a, b], [c, d]] = self.p;
        self.p = [
            [(1.0 - k[0]) * a, (1.0 - k[0]) * b],
            [c - k[1] * a, d - k[1] * b],
        ];
    }
}

/// A constant-velocity track of one object's centroid.
#[derive(Debug, Clone, PartialEq)]
pub struct CentroidTrack {
    config: TrackerConfig,
    axes: Option<[Axis; 3]>,
    gap: usize,
    /// Consecutive measurements rejected by the gate.
    rejected: usize,
}

impl CentroidTrack {
    /// A track that has not seen the object yet. Generic over the caller's error type, so that
    /// a crate whose error wraps [`EmbedError`] can collect tracks into its own `Result`.
    pub fn new<E: From<EmbedError>>(config: TrackerConfig) -> std::result::Result<Self, E> {
        config.validate()?;
        Ok(Self {
            config,
            axes: None,
            gap: 0,
            rejected: 0,
        })
    }

    /// Advances one frame with this frame's measurement, if any, fully trusted; `None` until
    /// the object has been measured once.
    pub fn step(&mut self, measurement: Option<[f64; 3]>) -> Option<([f64; 3], TrackStatus)> {
        self.step_scored(measurement, 1.0)
    }

    /// [`Self::step`] with the detection's score, which sets the measurement's trust under
    /// the configured [`ScoreWeighting`] (without one every score is fully trusted).
    pub fn step_scored(
        &mut self,
        measurement: Option<[f64; 3]>,
        score: f32,
    ) -> Option<([f64; 3], TrackStatus)> {
        self.step_carried(measurement, score, None)
    }

    /// [`Self::step_scored`] for an object that the arm may carry: `carried` is the tool's
    /// displacement since the last frame where the object moved with it. With
    /// [`TrackerConfig::carried_std`] set the prediction follows the tool instead of the
    /// constant velocity: a held object starts and stops with the arm, which a
    /// constant-velocity filter follows with a lag and an overshoot (Block-on-Block, held red
    /// cube, the detector's centroids: the frame-to-frame change of φ's error had an sd of 8, 5
    /// and 6 mm per axis with the raw measurements and 2, 4 and 4 mm following the tool; in
    /// simulation the held cube's centre sits on the tool's to 0.1 mm). Without `carried_std`,
    /// or without a displacement, this is the constant-velocity step.
    pub fn step_carried(
        &mut self,
        measurement: Option<[f64; 3]>,
        score: f32,
        carried: Option<[f64; 3]>,
    ) -> Option<([f64; 3], TrackStatus)> {
        let carried = carried.zip(self.config.carried_std);
        let trust = self.config.score_weighting.map_or(1.0, |w| w.trust(score));
        let measurement =
            measurement.filter(|z| trust > 0.0 && self.accepts(z, trust, carried.map(|(d, _)| d)));
        if measurement.is_some() && self.rejected > self.config.reacquire_after {
            // The gate has rejected a persistent position long enough: restart there.
            self.axes = None;
            self.rejected = 0;
        }
        let r = (self.config.measurement_std / trust).powi(2);
        let q = self.config.acceleration_std.powi(2);
        match (&mut self.axes, measurement) {
            (None, None) => None,
            (slot @ None, Some(z)) => {
                // Unknown velocity: a wide prior that the next measurements pin down.
                let v0 = (10.0 * self.config.acceleration_std).powi(2);
                *slot = Some(z.map(|z| Axis {
                    x: [z, 0.0],
                    p: [[r, 0.0], [0.0, v0]],
                }));
                self.gap = 0;
                Some((z, TrackStatus::Measured))
            }
            (Some(axes), Some(z)) => {
                for (k, (a, z)) in axes.iter_mut().zip(z).enumerate() {
                    match carried {
                        Some((d, std)) => a.carry(d[k], std * std),
                        None => a.predict(q),
                    }
                    a.update(z, r);
                }
                self.gap = 0;
                Some((axes.map(|a| a.x[0]), TrackStatus::Measured))
            }
            (Some(axes), None) => {
                self.gap += 1;
                let status = if let Some((d, std)) = carried {
                    // The tool's motion is measured: a carried object is not extrapolated but
                    // moved, however long the gap.
                    for (k, a) in axes.iter_mut().enumerate() {
                        a.carry(d[k], std * std);
                    }
                    TrackStatus::Coasting(self.gap)
                } else if self.gap <= self.config.max_coast {
                    for a in axes.iter_mut() {
                        a.predict(q);
                    }
                    TrackStatus::Coasting(self.gap)
                } else {
                    TrackStatus::Held(self.gap)
                };
                Some((axes.map(|a| a.x[0]), status))
            }
        }
    }

    /// Whether the gate, `trust` times its full width, lets `z` in; counts rejections of fully
    /// trusted measurements and, after `reacquire_after` in a row, accepts the next fully
    /// trusted one as a restart (see [`Self::step`]).
    fn accepts(&mut self, z: &[f64; 3], trust: f64, carried: Option<[f64; 3]>) -> bool {
        let (Some(axes), Some(gate)) = (&self.axes, self.config.gate_m) else {
            return true;
        };
        let confident = trust >= 1.0;
        if confident && self.rejected >= self.config.reacquire_after {
            self.rejected += 1;
            return true;
        }
        // A coasting track has already moved through the gap; the gate widens with it, since
        // the object may have been moved while it went unseen. For a weak detection it widens
        // only while the track coasts: past `max_coast` the prediction is held, and a gate that
        // kept growing would at length let any weak label anywhere through.
        let gap = if confident {
            self.gap
        } else {
            self.gap.min(self.config.max_coast)
        };
        let steps = (gap + 1) as f64;
        let d2: f64 = axes
            .iter()
            .zip(z)
            .enumerate()
            .map(|(k, (a, z))| {
                let predicted = a.x[0] + carried.map_or(a.x[1], |d| d[k]);
                (predicted - z).powi(2)
            })
            .sum();
        if d2.sqrt() <= gate * trust * steps {
            self.rejected = 0;
            true
        } else {
            if confident {
                self.rejected += 1;
            }
            false
        }
    }

    /// Current position estimate; `None` before the first measurement.
    pub fn position(&self) -> Option<[f64; 3]> {
        self.axes.map(|axes| axes.map(|a| a.x[0]))
    }

    /// Current velocity estimate (metres per frame).
    pub fn velocity(&self) -> Option<[f64; 3]> {
        self.axes.map(|axes| axes.map(|a| a.x[1]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tagged form round-trips; the forms embed's state settings were written in before
    /// (`null`, a bare tracker) still load as what they meant; a bad field is named.
    #[test]
    fn tracking_reads_every_form_it_was_written_in() {
        let detector = TrackerConfig {
            measurement_std: 0.02,
            carried_std: Some(0.003),
            score_weighting: Some(ScoreWeighting {
                floor: 0.2,
                full: 0.5,
            }),
            ..TrackerConfig::default()
        };
        for t in [Tracking::HoldLast, Tracking::Kalman(detector)] {
            let text = serde_json::to_string(&t).unwrap();
            assert_eq!(
                serde_json::from_str::<Tracking>(&text).unwrap(),
                t,
                "{text}"
            );
        }
        assert_eq!(
            serde_json::to_string(&Tracking::HoldLast).unwrap(),
            r#"{"kind":"hold_last"}"#
        );
        let read = |s: &str| serde_json::from_str::<Tracking>(s);
        assert_eq!(read("null").unwrap(), Tracking::HoldLast);
        let old = r#"{"measurement_std":0.02,"acceleration_std":0.01,"max_coast":5,
            "gate_m":0.08,"reacquire_after":3,"score_weighting":{"floor":0.2,"full":0.5},
            "carried_std":0.003}"#;
        assert_eq!(read(old).unwrap(), Tracking::Kalman(detector));
        // Written before the optional fields existed: their defaults.
        let older = r#"{"measurement_std":0.005,"acceleration_std":0.01,"max_coast":5}"#;
        assert_eq!(
            read(older).unwrap(),
            Tracking::Kalman(TrackerConfig {
                gate_m: None,
                ..TrackerConfig::default()
            })
        );
        let e = read(r#"{"kind":"kalman","measurement_std":"x"}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("invalid type"), "{e}");
        let e = read(r#"{"kind":"hold"}"#).unwrap_err().to_string();
        assert!(
            e.contains("unknown variant") && e.contains("hold_last"),
            "{e}"
        );
    }

    #[test]
    fn bad_noise_levels_are_refused() {
        let c = TrackerConfig {
            measurement_std: f64::NAN,
            ..TrackerConfig::default()
        };
        assert!(CentroidTrack::new::<EmbedError>(c).is_err());
    }

    #[test]
    fn a_far_jump_is_rejected_as_a_miss_until_it_persists() {
        let mut t = CentroidTrack::new::<EmbedError>(TrackerConfig::default()).unwrap();
        for k in 0..5 {
            t.step(Some([0.01 * k as f64, 0.0, 0.0]));
        }
        // A false detection 30 cm away: a miss, the track coasts on.
        let (p, s) = t.step(Some([0.3, 0.3, 0.0])).unwrap();
        assert_eq!(s, TrackStatus::Coasting(1));
        assert!((p[0] - 0.05).abs() < 0.01 && p[1].abs() < 0.01, "{p:?}");
        // The true object again, 1 cm further on: accepted.
        let (_, s) = t.step(Some([0.06, 0.0, 0.0])).unwrap();
        assert_eq!(s, TrackStatus::Measured);
        // A jump that persists (the track was the false one): rejected `reacquire_after`
        // times, then the track restarts there.
        let far = [0.5, -0.2, 0.1];
        for k in 1..=3 {
            assert_eq!(t.step(Some(far)).unwrap().1, TrackStatus::Coasting(k));
        }
        assert_eq!(t.step(Some(far)).unwrap(), (far, TrackStatus::Measured));
        // No gate: every measurement is taken.
        let mut open = CentroidTrack::new::<EmbedError>(TrackerConfig {
            gate_m: None,
            ..TrackerConfig::default()
        })
        .unwrap();
        open.step(Some([0.0; 3]));
        assert_eq!(open.step(Some(far)).unwrap().1, TrackStatus::Measured);
    }

    /// A track along x at 1 cm per frame, weighting scores between 0.2 and 0.5 (or not).
    fn moving_track(score_weighting: Option<ScoreWeighting>) -> CentroidTrack {
        let mut t = CentroidTrack::new::<EmbedError>(TrackerConfig {
            score_weighting,
            ..TrackerConfig::default()
        })
        .unwrap();
        for k in 0..6 {
            t.step(Some([0.01 * k as f64, 0.0, 0.0]));
        }
        t
    }

    const WEIGHTING: ScoreWeighting = ScoreWeighting {
        floor: 0.2,
        full: 0.5,
    };

    #[test]
    fn weak_detections_count_near_the_track_and_are_rejected_far_from_it() {
        // The next true position is x = 6 cm. A weak label 5 cm to the side (a black-out
        // patch): inside the full 8 cm gate, outside a 0.25-score detection's 1.3 cm one.
        let beside = [0.06, 0.05, 0.0];
        let (_, s) = moving_track(None).step_scored(Some(beside), 0.25).unwrap();
        assert_eq!(
            s,
            TrackStatus::Measured,
            "without weighting it gets through"
        );
        let (p, s) = moving_track(Some(WEIGHTING))
            .step_scored(Some(beside), 0.25)
            .unwrap();
        assert_eq!(s, TrackStatus::Coasting(1));
        assert!(p[1].abs() < 1e-3, "{p:?}");
        // The carried cube at 0.3, 1 cm off the prediction: a measurement, which pulls the
        // estimate less than a confident one would.
        let near = [0.06, 0.01, 0.0];
        let (weak, s) = moving_track(Some(WEIGHTING))
            .step_scored(Some(near), 0.3)
            .unwrap();
        assert_eq!(s, TrackStatus::Measured);
        let (sure, _) = moving_track(Some(WEIGHTING))
            .step_scored(Some(near), 0.9)
            .unwrap();
        assert!(
            weak[1] > 0.0 && weak[1] < 0.9 * sure[1],
            "{weak:?} vs {sure:?}"
        );
        // Below the floor a detection is a miss however close.
        let (_, s) = moving_track(Some(WEIGHTING))
            .step_scored(Some([0.06, 0.0, 0.0]), 0.15)
            .unwrap();
        assert_eq!(s, TrackStatus::Coasting(1));
    }

    #[test]
    fn trust_rises_from_nothing_at_the_floor_to_full() {
        let t = |s| WEIGHTING.trust(s);
        assert_eq!((t(0.1), t(0.2), t(0.5), t(0.9)), (0.0, 0.0, 1.0, 1.0));
        assert!((t(0.35) - 0.5).abs() < 1e-6, "{}", t(0.35));
        // Floor and full together: the hard threshold.
        let hard = ScoreWeighting {
            floor: 0.5,
            full: 0.5,
        };
        assert_eq!((hard.trust(0.49), hard.trust(0.5)), (0.0, 1.0));
    }

    #[test]
    fn a_persistent_weak_detection_never_restarts_the_track() {
        let far = [0.5, -0.2, 0.1];
        let mut t = moving_track(Some(WEIGHTING));
        for _ in 0..10 {
            assert!(t.step_scored(Some(far), 0.4).unwrap().1.missing());
        }
        // A confident one at the same place restarts it after `reacquire_after` rejections.
        let mut t = moving_track(Some(WEIGHTING));
        for _ in 0..3 {
            assert!(t.step_scored(Some(far), 0.9).unwrap().1.missing());
        }
        assert_eq!(
            t.step_scored(Some(far), 0.9).unwrap(),
            (far, TrackStatus::Measured)
        );
        let bad = TrackerConfig {
            score_weighting: Some(ScoreWeighting {
                floor: 0.6,
                full: 0.5,
            }),
            ..TrackerConfig::default()
        };
        assert!(CentroidTrack::new::<EmbedError>(bad).is_err());
    }

    /// The arm carries an object 3 cm per frame for 6 frames, stops dead for 6, goes back:
    /// measured with 5 mm noise through a 2 cm measurement std (the detector's), the
    /// constant-velocity track overshoots every stop and lags every start, the track told the
    /// tool's displacement does not; blind for 4 frames as the arm sets off again it moves
    /// with the tool instead of standing where the stop left its velocity. Measured: RMS error
    /// 8.1 mm at constant velocity, 3.3 mm carried; worst blind error 109 mm against 3.3 mm.
    #[test]
    fn a_carried_object_follows_the_tool_through_stops_and_gaps() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let tool = |k: usize| {
            let x = match k {
                0..=6 => 0.03 * k as f64,
                7..=12 => 0.18,
                _ => 0.18 - 0.03 * (k - 12).min(6) as f64,
            };
            [x, 0.0, 0.1]
        };
        let run = |carried_std: Option<f64>| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
            let noise = Normal::new(0.0, 0.005).unwrap();
            let mut t = CentroidTrack::new::<EmbedError>(TrackerConfig {
                measurement_std: 0.02,
                carried_std,
                ..TrackerConfig::default()
            })
            .unwrap();
            let (mut sq, mut n, mut blind) = (0.0, 0.0, 0.0f64);
            for k in 0..24 {
                let z = tool(k).map(|v| v + noise.sample(&mut rng));
                let gap = (13..17).contains(&k);
                let d = (k > 0).then(|| [0, 1, 2].map(|a| tool(k)[a] - tool(k - 1)[a]));
                let (p, status) = t.step_carried((!gap).then_some(z), 1.0, d).unwrap();
                let e = (0..3).map(|a| (p[a] - tool(k)[a]).powi(2)).sum::<f64>();
                assert_eq!(status.missing(), gap, "{k}: {status:?}");
                if gap {
                    blind = blind.max(e.sqrt());
                } else {
                    sq += e;
                    n += 1.0;
                }
            }
            ((sq / n).sqrt(), blind)
        };
        let (cv_rms, cv_blind) = run(None);
        let (carried_rms, carried_blind) = run(Some(0.003));
        assert!(
            cv_rms > 0.0065 && carried_rms < 0.0045,
            "{cv_rms} vs {carried_rms}"
        );
        assert!(
            cv_blind > 0.05 && carried_blind < 0.01,
            "{cv_blind} vs {carried_blind}"
        );
        let bad = TrackerConfig {
            carried_std: Some(0.0),
            ..TrackerConfig::default()
        };
        assert!(CentroidTrack::new::<EmbedError>(bad).is_err());
    }

    #[test]
    fn a_gap_longer_than_max_coast_is_held() {
        let mut t = CentroidTrack::new::<EmbedError>(TrackerConfig {
            max_coast: 2,
            ..TrackerConfig::default()
        })
        .unwrap();
        assert_eq!(t.step(None), None);
        for k in 0..10 {
            t.step(Some([0.01 * k as f64, 0.0, 0.0]));
        }
        let (p1, s1) = t.step(None).unwrap();
        let (p2, s2) = t.step(None).unwrap();
        let (p3, s3) = t.step(None).unwrap();
        assert_eq!(
            (s1, s2, s3),
            (
                TrackStatus::Coasting(1),
                TrackStatus::Coasting(2),
                TrackStatus::Held(3)
            )
        );
        assert!(p2[0] > p1[0] && (p3[0] - p2[0]).abs() < 1e-12);
        assert!(s3.missing() && !TrackStatus::Measured.missing());
    }

    /// A centroid carried at 2 cm per frame (like a carried cube), measured with 3 mm noise,
    /// filtered for a smooth carry,
    /// fully occluded for frames 20..25. Measured: the velocity estimate is good to ~3 mm per
    /// frame, so after 5 blind frames the filter is off by at most 2.1 cm (bound: 3 cm) where
    /// holding the last estimate is 10 cm off; with measurements it stays under 1 cm.
    #[test]
    fn kalman_carries_a_moving_object_through_full_occlusion() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let noise = Normal::new(0.0, 0.003).unwrap();
        let truth = |k: usize| [0.02 * k as f64, 0.1 - 0.01 * k as f64, 0.05];
        // A smooth carry: the velocity changes by about 2 mm per frame.
        let mut t = CentroidTrack::new::<EmbedError>(TrackerConfig {
            measurement_std: 0.003,
            acceleration_std: 0.002,
            max_coast: 5,
            // The arm moves the held object by at most about one 3 cm step per frame.
            gate_m: Some(0.08),
            reacquire_after: default_reacquire(),
            score_weighting: None,
            carried_std: None,
            min_visible_fraction: None,
        })
        .unwrap();
        let mut held = [0.0; 3];
        let mut worst_coast: f64 = 0.0;
        let mut worst_hold: f64 = 0.0;
        for k in 0..40 {
            let occluded = (20..25).contains(&k);
            let z = truth(k).map(|v| v + noise.sample(&mut rng));
            let (p, status) = t.step((!occluded).then_some(z)).unwrap();
            let err = |e: [f64; 3]| {
                let g = truth(k);
                ((e[0] - g[0]).powi(2) + (e[1] - g[1]).powi(2) + (e[2] - g[2]).powi(2)).sqrt()
            };
            if occluded {
                assert!(
                    matches!(status, TrackStatus::Coasting(_)),
                    "{k}: {status:?}"
                );
                worst_coast = worst_coast.max(err(p));
                worst_hold = worst_hold.max(err(held));
            } else {
                assert_eq!(status, TrackStatus::Measured);
                held = z;
                if k >= 10 {
                    assert!(err(p) < 0.01, "frame {k}: {} m", err(p));
                }
            }
        }
        assert!(worst_coast < 0.03, "coasting error {worst_coast} m");
        assert!(worst_hold > 0.09, "holding error {worst_hold} m");
        assert!(worst_coast < worst_hold / 3.0);
        let v = t.velocity().unwrap();
        assert!(
            (v[0] - 0.02).abs() < 0.005 && (v[1] + 0.01).abs() < 0.005,
            "{v:?}"
        );
    }
}

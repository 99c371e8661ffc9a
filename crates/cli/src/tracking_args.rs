//! The tracker's options, declared once for every command that computes φ (`embed run`,
//! `embed discriminate`, `reward`, `learn`, `experiment`), so a flag means the same in each.

use clap::{Args, ValueEnum};
use dreamitate_embed::track::{ScoreWeighting, TrackerConfig, Tracking};
use dreamitate_imitate::run::{PerceptionKind, tracker_for};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum TrackingArg {
    /// Keep a missed object's last estimate and take every frame's best detection (the paper).
    Hold,
    /// A constant-velocity Kalman track per object, which gates detections and bridges gaps.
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

/// How φ follows each object across frames. Left out, a setting takes the perception's
/// tracker (`tracker_for`): the detector's boxes are noisier than the segmentation's.
#[derive(Debug, Clone, Args)]
pub struct TrackingArgs {
    /// How a missed or implausible detection is bridged.
    #[arg(long, value_enum, default_value = "kalman")]
    pub tracking: TrackingArg,
    /// Frames a missed object's centroid is extrapolated at the track's velocity before it is
    /// held (0: held at once).
    #[arg(long, value_name = "FRAMES", default_value_t = TrackerConfig::default().max_coast)]
    pub max_coast: usize,
    /// A detection farther than this from its track's prediction (times one plus the frames
    /// since the last accepted one) is taken for another object; 0 accepts every detection.
    #[arg(long, value_name = "METRES", default_value_t = TrackerConfig::default().gate_m.unwrap_or(0.0))]
    pub gate: f64,
    /// Restart a track after this many rejected detections in a row.
    #[arg(long, value_name = "N", default_value_t = TrackerConfig::default().reacquire_after)]
    pub reacquire_after: usize,
    /// Standard deviation of one centroid measurement the tracks assume (metres; default: the
    /// perception's).
    #[arg(long, value_name = "METRES")]
    pub measurement_std: Option<f64>,
    /// Standard deviation (metres per step) of a carried object's motion beyond the tool's,
    /// with which the track moves the object the gripper holds with the tool instead of
    /// extrapolating its velocity; `off` tracks it at constant velocity (default: the
    /// perception's).
    #[arg(long, value_name = "METRES|off")]
    pub carried_std: Option<CarriedStd>,
    /// Detections from this score up to the minimum score are measurements the track trusts
    /// less as the score falls (noisier, a tighter gate, never a restart) instead of misses;
    /// `off` keeps the hard threshold (default: the perception's; only the detector scores).
    #[arg(long, value_name = "SCORE|off")]
    pub score_floor: Option<ScoreFloor>,
    /// An object measured from fewer visible pixels than this fraction of the most it showed
    /// earlier in the episode is taken for hidden and its track bridges the frame (a sliver
    /// left beside an occluder has a centroid far from the object's); default: every
    /// measurement counts.
    #[arg(long, value_name = "FRACTION")]
    pub min_visible_fraction: Option<f64>,
}

impl TrackingArgs {
    /// The tracking the flags describe for `perception` with detections counted from
    /// `min_score`.
    pub fn tracking(&self, perception: PerceptionKind, min_score: f32) -> anyhow::Result<Tracking> {
        anyhow::ensure!(
            self.gate.is_finite() && self.gate >= 0.0,
            "--gate must be ≥ 0 metres, got {}",
            self.gate
        );
        anyhow::ensure!(
            self.reacquire_after > 0,
            "--reacquire-after must be at least 1"
        );
        if let Some(m) = self.measurement_std {
            anyhow::ensure!(
                m.is_finite() && m > 0.0,
                "--measurement-std must be > 0 metres, got {m}"
            );
        }
        if let Some(f) = self.min_visible_fraction {
            anyhow::ensure!(
                f.is_finite() && f > 0.0 && f <= 1.0,
                "--min-visible-fraction must lie in (0, 1], got {f}"
            );
        }
        if self.tracking == TrackingArg::Hold {
            anyhow::ensure!(
                self.min_visible_fraction.is_none(),
                "--min-visible-fraction needs --tracking kalman: the last estimate is kept \
                 only where an object is missed"
            );
            return Ok(Tracking::HoldLast);
        }
        let base = tracker_for(perception);
        Ok(Tracking::Kalman(TrackerConfig {
            max_coast: self.max_coast,
            gate_m: (self.gate > 0.0).then_some(self.gate),
            reacquire_after: self.reacquire_after,
            measurement_std: self.measurement_std.unwrap_or(base.measurement_std),
            carried_std: self.carried_std.map_or(base.carried_std, |c| c.0),
            min_visible_fraction: self.min_visible_fraction,
            score_weighting: score_weighting(
                perception,
                base.score_weighting,
                self.score_floor,
                min_score,
            )?,
            ..base
        }))
    }
}

/// The tracker's score weighting: detections from the floor (the flag's, else the
/// perception's default) up to `min_score` are weighed by score, fully trusted above. Only the
/// detector's scores vary; the segmentation and the blobs score every object 1.
fn score_weighting(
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

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Flags {
        #[command(flatten)]
        tracking: TrackingArgs,
    }

    fn flags(args: &[&str]) -> TrackingArgs {
        Flags::try_parse_from(std::iter::once("x").chain(args.iter().copied()))
            .unwrap()
            .tracking
    }

    #[test]
    fn the_defaults_are_the_perceptions_tracker() {
        for p in [
            PerceptionKind::Gt,
            PerceptionKind::Blob,
            PerceptionKind::Detector,
        ] {
            let min = dreamitate_embed::state::StateConfig::default().min_score;
            assert_eq!(
                flags(&[]).tracking(p, min).unwrap(),
                Tracking::Kalman(tracker_for(p))
            );
        }
        assert_eq!(
            flags(&["--tracking", "hold"])
                .tracking(PerceptionKind::Gt, 0.5)
                .unwrap(),
            Tracking::HoldLast
        );
    }

    #[test]
    fn gate_zero_accepts_every_detection_and_bad_values_are_refused() {
        let t = flags(&["--gate", "0"]).tracking(PerceptionKind::Gt, 0.5);
        assert_eq!(t.unwrap().kalman().map(|c| c.gate_m), Some(None));
        let t = flags(&["--min-visible-fraction", "0.5"]).tracking(PerceptionKind::Gt, 0.5);
        assert_eq!(
            t.unwrap().kalman().map(|c| c.min_visible_fraction),
            Some(Some(0.5))
        );
        for bad in [
            &["--gate=-1"][..],
            &["--gate", "nan"],
            &["--reacquire-after", "0"],
            &["--min-visible-fraction", "0"],
            &["--min-visible-fraction", "1.5"],
            &["--tracking", "hold", "--min-visible-fraction", "0.5"],
            &["--measurement-std", "0"],
        ] {
            assert!(
                flags(bad).tracking(PerceptionKind::Gt, 0.5).is_err(),
                "{bad:?}"
            );
        }
    }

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

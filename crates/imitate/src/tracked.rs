//! What the tracker made of each object at each step of an episode, as the method saw it: the
//! centroid φ used (world frame, metres), whether it came from a detection this step, was
//! coasted or held through a gap, or re-acquired after one, and the camera of the view it was
//! measured in. Recorded along the demonstration and along rendered rollouts so that a page
//! can draw the tracked centroids over the frames without recomputing them (and without the
//! simulator's truth, which the method never saw).

use crate::error::{ImitateError, Result};
use crate::state::PhiFrame;
use dreamitate_core::{Camera, io};
use dreamitate_embed::track::TrackStatus;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Where one object's estimate at one step came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackedStatus {
    /// A detection was accepted this step, and the previous step had one too (or this is the
    /// first estimate).
    Detected,
    /// No detection was accepted: the track extrapolated (or followed the tool).
    Coasted,
    /// No detection was accepted for longer than the tracker coasts: the estimate is held.
    Held,
    /// A detection was accepted again after one or more steps without.
    Reacquired,
    /// No estimate at all (the object was never measured yet).
    Lost,
}

impl TrackedStatus {
    /// Whether the estimate did not come from this step's detection.
    pub fn bridged(self) -> bool {
        matches!(self, Self::Coasted | Self::Held | Self::Lost)
    }

    /// The word a page labels a frame with.
    pub fn name(self) -> &'static str {
        match self {
            Self::Detected => "detected",
            Self::Coasted => "coast",
            Self::Held => "held",
            Self::Reacquired => "re-acquired",
            Self::Lost => "lost",
        }
    }
}

/// One object at one step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackedObject {
    pub status: TrackedStatus,
    /// The centroid φ used, world frame (metres); `None` where there was none.
    pub centroid: Option<[f64; 3]>,
}

/// Every task object at one step, with the camera the frame was seen through.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackedStep {
    /// The frame this step was measured in: the episode's frame index for a recorded episode,
    /// the control step for a rollout (whose first view is recorded once per step).
    pub frame: usize,
    /// The view's camera (`world_from_camera` and intrinsics), to project the centroids.
    pub camera: Camera,
    /// Per task object, in [`TrackLog::labels`] order.
    pub objects: Vec<TrackedObject>,
}

/// The tracked state along one episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackLog {
    /// Task objects, in φ's order.
    pub labels: Vec<String>,
    pub steps: Vec<TrackedStep>,
}

impl TrackLog {
    pub fn new(labels: Vec<String>) -> Self {
        Self {
            labels,
            steps: Vec::new(),
        }
    }

    /// Appends what φ's tracker made of frame `frame` seen through `camera`. A measured
    /// object whose previous step was bridged is [`TrackedStatus::Reacquired`]. A frame-wide φ
    /// (no objects) records steps without objects.
    pub fn push(&mut self, frame: usize, camera: Camera, phi: &PhiFrame) {
        let previous = self.steps.last().map(|s| s.objects.clone());
        let objects = (0..phi.centroids.len().min(phi.status.len()))
            .map(|k| {
                let before = previous.as_ref().and_then(|p| p.get(k)).map(|o| o.status);
                let centroid = phi.centroids[k];
                let status = match (centroid, phi.status[k]) {
                    (None, _) => TrackedStatus::Lost,
                    (Some(_), TrackStatus::Measured) => {
                        if before.is_some_and(TrackedStatus::bridged) {
                            TrackedStatus::Reacquired
                        } else {
                            TrackedStatus::Detected
                        }
                    }
                    (Some(_), TrackStatus::Coasting(_)) => TrackedStatus::Coasted,
                    (Some(_), TrackStatus::Held(_)) => TrackedStatus::Held,
                };
                TrackedObject { status, centroid }
            })
            .collect();
        self.steps.push(TrackedStep {
            frame,
            camera,
            objects,
        });
    }

    /// Steps at which some object's estimate was not this step's detection.
    pub fn bridged_steps(&self) -> usize {
        self.steps
            .iter()
            .filter(|s| s.objects.iter().any(|o| o.status.bridged()))
            .count()
    }

    /// Writes the log as JSON, atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        Ok(io::write_json(path, self)?)
    }

    /// Reads a log written by [`Self::save`]; steps whose object count differs from the labels
    /// are an error naming the file.
    pub fn load(path: &Path) -> Result<Self> {
        let log: Self = io::read_json(path)?;
        if let Some(i) = log
            .steps
            .iter()
            .position(|s| !s.objects.is_empty() && s.objects.len() != log.labels.len())
        {
            return Err(ImitateError::Run {
                path: path.to_owned(),
                message: format!(
                    "step {i} tracks {} objects, the log names {}",
                    log.steps[i].objects.len(),
                    log.labels.len()
                ),
            });
        }
        Ok(log)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dreamitate_core::{Intrinsics, Pose};
    use dreamitate_embed::state::State;

    fn phi(status: Vec<TrackStatus>, centroids: Vec<Option<[f64; 3]>>) -> PhiFrame {
        let n = status.len();
        PhiFrame {
            state: State {
                blocks: Vec::new(),
                missing: vec![false; n],
            },
            status,
            sources: vec![None; n],
            measured: vec![None; n],
            centroids,
            scores: vec![0.0; n],
        }
    }

    fn camera() -> Camera {
        Camera {
            intrinsics: Intrinsics::from_fov_y(160, 120, 60.0),
            pose: Pose::look_at([0.5, -0.4, 0.8], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
            depth_scale: 0.001,
        }
    }

    #[test]
    fn a_gap_is_coasted_then_held_and_the_next_detection_is_a_reacquisition() {
        use TrackStatus::*;
        let c = Some([0.0, 0.0, 0.0]);
        let sequence = [
            Measured,
            Coasting(1),
            Coasting(2),
            Held(3),
            Measured,
            Measured,
        ];
        let mut log = TrackLog::new(vec!["cube".into(), "bowl".into()]);
        for (i, s) in sequence.iter().enumerate() {
            // The second object is never measured until the last frame.
            let other = if i == 5 {
                (c, Measured)
            } else {
                (None, Coasting(1))
            };
            log.push(i, camera(), &phi(vec![*s, other.1], vec![c, other.0]));
        }
        let cube: Vec<TrackedStatus> = log.steps.iter().map(|s| s.objects[0].status).collect();
        use TrackedStatus as T;
        assert_eq!(
            cube,
            [
                T::Detected,
                T::Coasted,
                T::Coasted,
                T::Held,
                T::Reacquired,
                T::Detected
            ]
        );
        assert_eq!(log.steps[0].objects[1].status, T::Lost);
        // Measured for the first time after being lost: a re-acquisition too.
        assert_eq!(log.steps[5].objects[1].status, T::Reacquired);
        assert_eq!(log.bridged_steps(), 5);
    }

    #[test]
    fn a_log_reads_back_and_a_mismatched_step_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let mut log = TrackLog::new(vec!["cube".into()]);
        log.push(
            0,
            camera(),
            &phi(vec![TrackStatus::Measured], vec![Some([0.1, 0.2, 0.3])]),
        );
        let path = dir.path().join("t.json");
        log.save(&path).unwrap();
        assert_eq!(TrackLog::load(&path).unwrap(), log);
        log.labels.push("bowl".into());
        log.save(&path).unwrap();
        let e = TrackLog::load(&path).unwrap_err().to_string();
        assert!(
            e.contains("step 0 tracks 1 objects, the log names 2"),
            "{e}"
        );
    }
}

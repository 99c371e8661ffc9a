//! The demonstration as the learner needs it: φ at every control step, measured once from the
//! recorded video with the same perception the rollouts use, and stretched to any horizon.

use crate::error::{ImitateError, Result};
use crate::perceive::{ObjectSource, episode_view};
use crate::state::{Grip, PhiModel};
use crate::tracked::TrackLog;
use dreamitate_core::{Camera, Episode, EpisodeMeta, SensorInfo};
use dreamitate_embed::state::BlockKind;
use nalgebra::DMatrix;
use std::path::{Path, PathBuf};

/// What the learner takes from one demonstration episode.
#[derive(Debug, Clone)]
pub struct Demonstration {
    pub dir: PathBuf,
    /// Task name as recorded (`block-on-block`, …).
    pub task: String,
    /// The cameras of the views φ was measured in, the main view first (several are fused per
    /// object); rollouts must look through the same ones.
    pub cameras: Vec<Camera>,
    /// The sensor the main view's images came from, where the recording says: a simulated
    /// robot sees its rollouts through the same sensor model, so demonstration and rollouts
    /// are equally noisy.
    pub sensor: Option<SensorInfo>,
    /// φ at each control step 0..=steps (the frame each action was chosen from, then the last
    /// frame after the release settled), one row per step.
    pub phi: DMatrix<f64>,
    /// Kind of each φ entry.
    pub phi_kinds: Vec<BlockKind>,
    /// The control step at whose start the demonstrator let go, if it did.
    pub release_step: Option<usize>,
    /// (x, y) of each task object in the first frame, where the recording has ground truth.
    pub start_xy: Option<Vec<[f64; 2]>>,
    /// What φ's tracker made of each object at each measured step frame (frames before every
    /// object was first seen are not in it).
    pub track: TrackLog,
}

fn demo_err(dir: &Path, message: impl Into<String>) -> ImitateError {
    ImitateError::Demo {
        path: dir.to_owned(),
        message: message.into(),
    }
}

impl Demonstration {
    /// Reads the episode in `dir` and measures φ with `source` in `views`, the main view
    /// first, fused per object where there are several (the same perception in every view).
    pub fn load(
        dir: &Path,
        views: &[usize],
        model: &PhiModel,
        source: &dyn ObjectSource,
    ) -> Result<Self> {
        let episode = Episode::open(dir)?;
        let meta = episode.meta();
        let Some(&main) = views.first() else {
            return Err(demo_err(dir, "needs at least one view to measure φ in"));
        };
        if let Some(v) = views.iter().find(|&&v| v >= episode.num_views()) {
            return Err(demo_err(
                dir,
                format!("has {} views, not view {v}", episode.num_views()),
            ));
        }
        if views
            .iter()
            .enumerate()
            .any(|(i, v)| views[..i].contains(v))
        {
            return Err(demo_err(dir, format!("views {views:?} repeat a view")));
        }
        let labels = &model.config().labels;
        if &meta.labels != labels {
            return Err(demo_err(
                dir,
                format!(
                    "objects {:?} differ from the task's {:?}",
                    meta.labels, labels
                ),
            ));
        }
        // The first frame recorded for each step is what that step's action was chosen from.
        let mut step_frames: Vec<usize> = Vec::new();
        for (i, f) in meta.frames.iter().enumerate() {
            if step_frames
                .last()
                .is_none_or(|&j| meta.frames[j].step != f.step)
            {
                step_frames.push(i);
            }
        }
        if step_frames.len() < 2 {
            return Err(demo_err(
                dir,
                "needs frames from at least two control steps",
            ));
        }
        let mut tracker = model.tracker()?;
        let mut track = TrackLog::new(labels.clone());
        let mut rows: Vec<Vec<f64>> = Vec::with_capacity(step_frames.len());
        let mut kinds = Vec::new();
        // Frames before every object has been seen once (a held object hidden or missed at
        // the start) take the first complete frame's φ, as the embedding crate fills leading
        // gaps; a demonstration in which an object never appears is still an error.
        let mut leading = 0usize;
        for &i in &step_frames {
            let v = views
                .iter()
                .map(|&view| episode_view(&episode, view, i))
                .collect::<Result<Vec<_>>>()?;
            // The demonstrator's tool (or hand) at this frame's step moves what it carries,
            // as the arm's proprioception does in rollouts.
            let grip = meta.steps.get(meta.frames[i].step).map(|s| Grip {
                tool: [0, 1, 2].map(|a| s.ee_pose.translation[a]),
                holding: s.holding.is_some(),
            });
            let f = match model.observe(&mut tracker, source, &v, grip) {
                Ok(f) => f,
                Err(ImitateError::NeverObserved { .. }) if rows.is_empty() => {
                    leading += 1;
                    continue;
                }
                Err(e) => return Err(e),
            };
            track.push(i, v[0].camera, &f);
            if kinds.is_empty() {
                kinds = f
                    .state
                    .blocks
                    .iter()
                    .flat_map(|b| std::iter::repeat_n(b.kind, b.values.len()))
                    .collect();
            }
            rows.push(f.state.vector());
        }
        let Some(first) = rows.first().cloned() else {
            return Err(demo_err(
                dir,
                "an object is never observed in the demonstration",
            ));
        };
        let rows: Vec<Vec<f64>> = std::iter::repeat_n(first, leading).chain(rows).collect();
        let phi = DMatrix::from_fn(rows.len(), kinds.len(), |r, c| rows[r][c]);
        let release_step = meta
            .steps
            .iter()
            .position(|s| s.holding.is_none())
            .and_then(|k| k.checked_sub(1))
            .filter(|_| meta.steps.first().is_some_and(|s| s.holding.is_some()));
        let start_xy = start_xy(meta, labels);
        Ok(Self {
            dir: dir.to_owned(),
            task: meta.task.clone(),
            cameras: views
                .iter()
                .map(|&v| episode.camera(v).copied())
                .collect::<std::result::Result<_, _>>()?,
            sensor: meta.views.get(main).and_then(|v| v.sensor),
            phi,
            phi_kinds: kinds,
            release_step,
            start_xy,
            track,
        })
    }

    /// φ stretched to `horizon` rows by linear interpolation in normalised time, so a
    /// demonstration of a different length still gives one target per learner step.
    pub fn aligned_phi(&self, horizon: usize) -> DMatrix<f64> {
        resample(&self.phi, horizon)
    }
}

/// `m` resampled to `rows` rows, first and last rows kept.
pub fn resample(m: &DMatrix<f64>, rows: usize) -> DMatrix<f64> {
    let n = m.nrows();
    if n == rows || n == 0 {
        return m.clone();
    }
    DMatrix::from_fn(rows, m.ncols(), |r, c| {
        if rows == 1 || n == 1 {
            return m[(0, c)];
        }
        let s = r as f64 * (n - 1) as f64 / (rows - 1) as f64;
        let lo = (s.floor() as usize).min(n - 1);
        let hi = (lo + 1).min(n - 1);
        let w = s - lo as f64;
        m[(lo, c)] * (1.0 - w) + m[(hi, c)] * w
    })
}

/// The objects' starting places on the table (x, y in metres), in `labels`' order, from the
/// first frame's recorded poses where the episode has them (a camera-only recording has none):
/// the simulated robot starts its rollouts around them. Used by every caller that builds a
/// simulated robot for a demonstration, so they start from the same places.
pub fn start_xy(meta: &EpisodeMeta, labels: &[String]) -> Option<Vec<[f64; 2]>> {
    meta.frames.first().and_then(|f| {
        labels
            .iter()
            .map(|l| {
                f.objects
                    .iter()
                    .find(|o| &o.label == l)
                    .map(|o| [o.pose.translation[0], o.pose.translation[1]])
            })
            .collect::<Option<Vec<_>>>()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resampling_keeps_ends_and_interpolates() {
        let m = DMatrix::from_row_slice(3, 1, &[0.0, 1.0, 4.0]);
        let r = resample(&m, 5);
        assert_eq!(r.as_slice(), &[0.0, 0.5, 1.0, 2.5, 4.0]);
        assert_eq!(resample(&m, 3), m);
        let d = resample(&m, 2);
        assert_eq!(d.as_slice(), &[0.0, 4.0]);
    }
}

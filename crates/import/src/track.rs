//! Timed quantities sampled at other times than the frames: poses (one transform over time, or
//! a tree of them as `/tf` publishes) and joint states.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use std::collections::BTreeMap;

/// A rigid transform from a translation and an `[x, y, z, w]` quaternion, or `None` when the
/// quaternion is zero or not finite.
pub fn isometry(translation: [f64; 3], rotation: [f64; 4]) -> Option<Isometry3<f64>> {
    let [x, y, z, w] = rotation;
    let q = Quaternion::new(w, x, y, z);
    let ok = translation.iter().chain(&rotation).all(|v| v.is_finite()) && q.norm() > 1e-9;
    ok.then(|| {
        Isometry3::from_parts(
            Translation3::new(translation[0], translation[1], translation[2]),
            UnitQuaternion::from_quaternion(q),
        )
    })
}

/// One transform over time, `parent_from_child`, sorted by time.
#[derive(Debug, Clone, Default)]
pub struct PoseTrack {
    samples: Vec<(i64, Isometry3<f64>)>,
}

impl PoseTrack {
    pub fn push(&mut self, time_ns: i64, pose: Isometry3<f64>) {
        let at = self.samples.partition_point(|(t, _)| *t <= time_ns);
        self.samples.insert(at, (time_ns, pose));
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The transform at `time_ns`: interpolated between the samples around it (linear in
    /// translation, spherical in rotation), the first or last sample outside their span.
    pub fn at(&self, time_ns: i64) -> Option<Isometry3<f64>> {
        let after = self.samples.partition_point(|(t, _)| *t < time_ns);
        match (after.checked_sub(1), self.samples.get(after)) {
            (Some(b), Some(&(ta, a))) => {
                let (tb, b) = self.samples[b];
                let s = if ta == tb {
                    1.0
                } else {
                    (time_ns - tb) as f64 / (ta - tb) as f64
                };
                Some(b.lerp_slerp(&a, s))
            }
            (Some(b), None) => Some(self.samples[b].1),
            (None, Some(&(_, a))) => Some(a),
            (None, None) => None,
        }
    }
}

/// Transforms published on `/tf` and `/tf_static`, each frame with one parent.
#[derive(Debug, Clone, Default)]
pub struct TfTree {
    /// child → (parent, `parent_from_child` over time).
    edges: BTreeMap<String, (String, PoseTrack)>,
}

impl TfTree {
    /// Adds one stamped transform; a frame given a second, different parent is an error (tf
    /// itself refuses such trees).
    pub fn insert(
        &mut self,
        parent: &str,
        child: &str,
        time_ns: i64,
        pose: Isometry3<f64>,
    ) -> std::result::Result<(), String> {
        let (p, track) = self
            .edges
            .entry(child.to_string())
            .or_insert_with(|| (parent.to_string(), PoseTrack::default()));
        if p != parent {
            return Err(format!(
                "frame '{child}' has two parents, '{p}' and '{parent}'"
            ));
        }
        track.push(time_ns, pose);
        Ok(())
    }

    pub fn is_empty(&self) -> bool {
        self.edges.is_empty()
    }

    /// `root_from_frame` at `time_ns` and the root's name, walking up the tree from `frame`;
    /// `None` when `frame` is not in the tree.
    pub fn root_from(&self, frame: &str, time_ns: i64) -> Option<(String, Isometry3<f64>)> {
        let mut pose = Isometry3::identity();
        let mut current = frame;
        let mut steps = 0;
        while let Some((parent, track)) = self.edges.get(current) {
            pose = track.at(time_ns)? * pose;
            current = parent;
            steps += 1;
            if steps > self.edges.len() {
                return None; // a cycle: no root
            }
        }
        (steps > 0).then(|| (current.to_string(), pose))
    }
}

/// Joint positions over time, in the order of the first message's names.
#[derive(Debug, Clone, Default)]
pub struct JointTrack {
    pub names: Vec<String>,
    samples: Vec<(i64, Vec<f64>)>,
}

impl JointTrack {
    /// Adds one message's positions, reordered to the track's names; a message that lacks one
    /// of them is an error (`Err` names it).
    pub fn push(
        &mut self,
        time_ns: i64,
        names: &[String],
        positions: &[f64],
    ) -> std::result::Result<(), String> {
        if self.names.is_empty() {
            self.names = names.to_vec();
        }
        let ordered = self
            .names
            .iter()
            .map(|n| {
                names
                    .iter()
                    .position(|m| m == n)
                    .and_then(|i| positions.get(i).copied())
                    .ok_or_else(|| format!("joint '{n}' has no position in this message"))
            })
            .collect::<std::result::Result<Vec<f64>, String>>()?;
        // A NaN would be written as JSON null, which no reader takes back as a position.
        if let Some((n, v)) = self
            .names
            .iter()
            .zip(&ordered)
            .find(|(_, v)| !v.is_finite())
        {
            return Err(format!("joint '{n}' has position {v}"));
        }
        let at = self.samples.partition_point(|(t, _)| *t <= time_ns);
        self.samples.insert(at, (time_ns, ordered));
        Ok(())
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The message nearest in time (joint states are not interpolated: a gripper's state
    /// between open and closed is not a state it was in).
    pub fn nearest(&self, time_ns: i64) -> Option<&[f64]> {
        let after = self.samples.partition_point(|(t, _)| *t < time_ns);
        let pick = match (after.checked_sub(1), self.samples.get(after)) {
            (Some(b), Some((ta, _))) if time_ns - self.samples[b].0 <= ta - time_ns => b,
            (_, Some(_)) => after,
            (Some(b), None) => b,
            (None, None) => return None,
        };
        Some(&self.samples[pick].1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x: f64) -> Isometry3<f64> {
        isometry([x, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]).unwrap()
    }

    #[test]
    fn track_interpolates_and_clamps() {
        let mut t = PoseTrack::default();
        t.push(100, at(1.0));
        t.push(0, at(0.0));
        assert!((t.at(25).unwrap().translation.x - 0.25).abs() < 1e-12);
        assert_eq!(t.at(-5).unwrap().translation.x, 0.0);
        assert_eq!(t.at(500).unwrap().translation.x, 1.0);
        assert!(PoseTrack::default().at(0).is_none());
    }

    #[test]
    fn tree_composes_to_the_root() {
        let mut tf = TfTree::default();
        tf.insert("world", "base", 0, at(1.0)).unwrap();
        let rot = isometry([0.0, 2.0, 0.0], [0.0, 0.0, 1.0, 0.0]).unwrap(); // 180° about z
        tf.insert("base", "cam", 0, rot).unwrap();
        let (root, pose) = tf.root_from("cam", 0).unwrap();
        assert_eq!(root, "world");
        let p = pose.transform_point(&nalgebra::Point3::new(1.0, 0.0, 0.0));
        assert!(
            (p.x - 0.0).abs() < 1e-12 && (p.y - 2.0).abs() < 1e-12,
            "{p}"
        );
        assert!(tf.root_from("nowhere", 0).is_none());
        assert!(tf.insert("other", "cam", 0, at(0.0)).is_err());
    }

    #[test]
    fn joints_reorder_by_name_and_pick_nearest() {
        let mut j = JointTrack::default();
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        j.push(0, &names(&["a", "b"]), &[1.0, 2.0]).unwrap();
        j.push(10, &names(&["b", "a"]), &[4.0, 3.0]).unwrap();
        assert_eq!(j.nearest(4), Some(&[1.0, 2.0][..]));
        assert_eq!(j.nearest(6), Some(&[3.0, 4.0][..]));
        assert!(j.push(20, &names(&["a"]), &[0.0]).is_err());
        let err = j
            .push(30, &names(&["a", "b"]), &[0.0, f64::NAN])
            .unwrap_err();
        assert!(err.contains("'b'"), "{err}");
    }

    #[test]
    fn zero_quaternion_is_refused() {
        assert!(isometry([0.0; 3], [0.0; 4]).is_none());
        assert!(isometry([f64::NAN, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]).is_none());
    }
}

//! Rigid poses as stored on disk: a translation and a unit quaternion.

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// A rigid transform `target_from_source`, stored as translation (metres) and quaternion
/// `[x, y, z, w]` so the JSON is readable and free of matrix-layout ambiguity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub translation: [f64; 3],
    /// Unit quaternion `[x, y, z, w]`.
    pub rotation: [f64; 4],
}

impl Default for Pose {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Pose {
    pub const IDENTITY: Pose = Pose {
        translation: [0.0; 3],
        rotation: [0.0, 0.0, 0.0, 1.0],
    };

    /// Whether the rotation is a unit quaternion (to 1e-3: files round their numbers, and
    /// the isometry re-normalises). A zero or scaled quaternion is a corrupt pose, not a
    /// rotation.
    pub fn has_unit_rotation(&self) -> bool {
        let norm = self.rotation.iter().map(|v| v * v).sum::<f64>().sqrt();
        (norm - 1.0).abs() < 1e-3
    }

    /// The isometry this pose describes (the quaternion is re-normalised).
    pub fn isometry(&self) -> Isometry3<f64> {
        let [x, y, z, w] = self.rotation;
        let q = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
        Isometry3::from_parts(Translation3::from(Vector3::from(self.translation)), q)
    }

    pub fn from_isometry(iso: &Isometry3<f64>) -> Self {
        let t = iso.translation.vector;
        let q = iso.rotation.quaternion();
        Pose {
            translation: [t.x, t.y, t.z],
            rotation: [q.i, q.j, q.k, q.w],
        }
    }

    /// A camera pose looking from `eye` towards `target`, in the OpenCV convention (x right,
    /// y down, z forward), with `up` giving the world's up direction.
    pub fn look_at(eye: [f64; 3], target: [f64; 3], up: [f64; 3]) -> Self {
        let eye = Vector3::from(eye);
        let z = (Vector3::from(target) - eye).normalize();
        let up = Vector3::from(up);
        let mut x = z.cross(&up);
        if x.norm() < 1e-9 {
            x = z.cross(&Vector3::x()).normalize();
        } else {
            x = x.normalize();
        }
        let y = z.cross(&x);
        let rot = nalgebra::Rotation3::from_basis_unchecked(&[x, y, z]);
        Self::from_isometry(&Isometry3::from_parts(
            Translation3::from(eye),
            UnitQuaternion::from_rotation_matrix(&rot),
        ))
    }

    pub fn transform_point(&self, p: [f64; 3]) -> [f64; 3] {
        let q = self.isometry() * Point3::from(p);
        [q.x, q.y, q.z]
    }

    pub fn inverse(&self) -> Self {
        Self::from_isometry(&self.isometry().inverse())
    }

    /// Whether every component is finite (a NaN pose is a corrupt file, not a position).
    pub fn is_finite(&self) -> bool {
        self.translation
            .iter()
            .chain(&self.rotation)
            .all(|v| v.is_finite())
    }
}

//! Pinhole camera model with the OpenCV axis convention (x right, y down, z forward).

use crate::pose::Pose;
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics in pixels, and the image size they belong to.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

impl Intrinsics {
    /// Intrinsics for a vertical field of view in degrees, square pixels, centred principal point.
    pub fn from_fov_y(width: u32, height: u32, fov_y_deg: f64) -> Self {
        let fy = 0.5 * height as f64 / (0.5 * fov_y_deg.to_radians()).tan();
        Self {
            fx: fy,
            fy,
            cx: 0.5 * width as f64,
            cy: 0.5 * height as f64,
            width,
            height,
        }
    }

    /// The same field of view at another resolution (used when images are resized).
    pub fn scaled(&self, width: u32, height: u32) -> Self {
        let sx = width as f64 / self.width as f64;
        let sy = height as f64 / self.height as f64;
        Self {
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: self.cx * sx,
            cy: self.cy * sy,
            width,
            height,
        }
    }

    /// Camera-frame point for pixel coordinates `(u, v)` (pixel centres at `+0.5`) and metric
    /// depth along the optical axis.
    pub fn back_project(&self, u: f64, v: f64, depth: f64) -> [f64; 3] {
        [
            (u - self.cx) / self.fx * depth,
            (v - self.cy) / self.fy * depth,
            depth,
        ]
    }

    /// Pixel coordinates of a camera-frame point, or `None` behind the camera.
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        (p[2] > 1e-9).then(|| {
            [
                self.fx * p[0] / p[2] + self.cx,
                self.fy * p[1] / p[2] + self.cy,
            ]
        })
    }

    /// Unit-less ray direction through pixel `(u, v)` in the camera frame (z = 1).
    pub fn ray(&self, u: f64, v: f64) -> [f64; 3] {
        [(u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0]
    }
}

/// A calibrated camera: intrinsics, where it is, and how its depth PNGs are scaled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    pub intrinsics: Intrinsics,
    /// `world_from_camera`.
    pub pose: Pose,
    /// Metres per unit of the 16-bit depth PNG (0.001 = millimetres).
    pub depth_scale: f64,
}

impl Camera {
    /// World point seen at pixel `(u, v)` with metric depth `depth`.
    pub fn back_project_world(&self, u: f64, v: f64, depth: f64) -> [f64; 3] {
        self.pose
            .transform_point(self.intrinsics.back_project(u, v, depth))
    }

    /// Pixel coordinates of a world point, or `None` behind the camera.
    pub fn project_world(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        self.intrinsics
            .project(self.pose.inverse().transform_point(p))
    }
}

/// The kind of RGB-D sensor a view's images come from, so a reader knows how much to trust a
/// depth reading and whether holes and colour shifts are to be expected. The simulator renders
/// noise-free images for [`SensorModel::Ideal`] and imitates the published error models of the
/// others (see `dreamitate_sim::sensor`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SensorModel {
    /// Exact depth and colour: what the ray caster computes.
    Ideal,
    /// An active stereo camera of the Intel RealSense D4xx family (D435).
    #[serde(rename = "realsense")]
    RealSense,
    /// A structured-light camera of the first Kinect's kind.
    Kinect,
}

impl SensorModel {
    pub const ALL: [SensorModel; 3] = [Self::Ideal, Self::RealSense, Self::Kinect];

    /// The name a camera record and a command line use (`ideal`, `realsense`, `kinect`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Ideal => "ideal",
            Self::RealSense => "realsense",
            Self::Kinect => "kinect",
        }
    }
}

impl std::fmt::Display for SensorModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for SensorModel {
    type Err = String;

    /// One of the names of [`SensorModel::name`]; anything else is refused with the choices.
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| format!("unknown sensor '{s}' (choices: ideal, realsense, kinect)"))
    }
}

impl SensorModel {
    /// The model's published depth error, `None` for [`SensorModel::Ideal`] (exact depth). Here
    /// rather than in the simulator so that a reader of a recording (background subtraction)
    /// can scale its depth tests with the noise of the sensor the recording names, from the one
    /// formula the simulator draws its noise with.
    pub fn depth_noise(self) -> Option<DepthNoise> {
        match self {
            Self::Ideal => None,
            Self::RealSense => Some(DepthNoise::REALSENSE_D435),
            Self::Kinect => Some(DepthNoise::KINECT_V1),
        }
    }
}

/// How the depth error's standard deviation depends on the distance (and the surface angle).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AxialNoise {
    /// Stereo matching: a Gaussian disparity error of `rms_px` pixels of the depth imager, so
    /// the depth error is σ_z = z²·rms / (f·B) (Intel's depth-tuning white papers; the RMS
    /// error model of the D4xx family).
    Disparity { rms_px: f32 },
    /// An empirical fit σ_z = a + b·(z − z0)² + c/√z · θ²/(π/2 − θ)² in metres, θ the angle
    /// between the surface normal and the viewing ray (Nguyen, Izadi & Lovell 2012, "Modeling
    /// Kinect sensor noise for improved 3D reconstruction and tracking").
    Fitted { a: f32, b: f32, z0: f32, c: f32 },
}

impl AxialNoise {
    /// σ_z in metres at depth `z` (metres), given the angle term θ²/(π/2 − θ)² of the viewing
    /// angle (0 for a surface facing the camera) and the product `focal_baseline` of the depth
    /// imager's focal length (its native pixels) and the triangulation baseline (metres).
    #[inline]
    pub fn sigma(&self, z: f32, angle_term: f32, focal_baseline: f32) -> f32 {
        match *self {
            Self::Disparity { rms_px } => z * z * rms_px / focal_baseline,
            Self::Fitted { a, b, z0, c } => a + b * (z - z0) * (z - z0) + c / z.sqrt() * angle_term,
        }
    }
}

/// A sensor model's published depth error: the axial model and the triangulation geometry it
/// is stated in. The simulator's sensor presets (`dreamitate_sim::sensor::SensorParams`, where
/// the sources of every value are given) take these values, so what a recording is drawn with
/// and what a reader expects of it are one set of numbers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DepthNoise {
    pub axial: AxialNoise,
    /// Focal length of the depth imager in its own pixels at its native resolution.
    pub focal_px: f32,
    /// Distance between the two viewpoints of the triangulation, metres.
    pub baseline_m: f32,
}

impl DepthNoise {
    /// Intel RealSense D435 at 848×480: 0.08 px RMS disparity, f ≈ 424 px, B = 50 mm
    /// (σ_z = 3.8 mm at 1 m, 15 mm at 2 m).
    pub const REALSENSE_D435: Self = Self {
        axial: AxialNoise::Disparity { rms_px: 0.08 },
        focal_px: 424.0,
        baseline_m: 0.050,
    };
    /// The first Kinect at 640×480: σ_z = 0.0012 + 0.0019·(z − 0.4)² m plus the angle term
    /// (Nguyen, Izadi & Lovell 2012), f = 580 px, B = 75 mm (1.9 mm at 1 m, 6.1 mm at 2 m).
    pub const KINECT_V1: Self = Self {
        axial: AxialNoise::Fitted {
            a: 0.0012,
            b: 0.0019,
            z0: 0.4,
            c: 0.0001,
        },
        focal_px: 580.0,
        baseline_m: 0.075,
    };

    /// σ_z in metres at depth `z` with the angle term θ²/(π/2 − θ)² (see [`AxialNoise::sigma`]).
    #[inline]
    pub fn sigma(&self, z: f32, angle_term: f32) -> f32 {
        self.axial
            .sigma(z, angle_term, self.focal_px * self.baseline_m)
    }
}

/// How a view's images were made: the sensor and the compression its colour went through.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SensorInfo {
    pub model: SensorModel,
    /// JPEG quality (1..=100) the colour images were compressed with before they were stored
    /// (as a `sensor_msgs/CompressedImage` is), `None` when they never were.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub jpeg_quality: Option<u8>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sensor_names_parse_back_and_match_the_camera_record() {
        for m in SensorModel::ALL {
            assert_eq!(m.name().parse::<SensorModel>(), Ok(m));
            assert_eq!(
                serde_json::to_string(&m).unwrap(),
                format!("\"{}\"", m.name())
            );
        }
        assert!("RealSense".parse::<SensorModel>().is_err());
    }

    #[test]
    fn published_depth_noise_has_its_known_values() {
        assert_eq!(SensorModel::Ideal.depth_noise(), None);
        let rs = SensorModel::RealSense.depth_noise().unwrap();
        // z²·0.08 / (424·0.05): 3.77 mm at 1 m, 15.1 mm at 2 m, four times per doubling.
        assert!((rs.sigma(1.0, 0.0) - 0.08 / 21.2).abs() < 1e-7);
        assert!((rs.sigma(2.0, 0.0) / rs.sigma(1.0, 0.0) - 4.0).abs() < 1e-5);
        let k = SensorModel::Kinect.depth_noise().unwrap();
        assert!((k.sigma(1.0, 0.0) - (0.0012 + 0.0019 * 0.36)).abs() < 1e-7);
        assert!((k.sigma(2.0, 0.0) - 0.006064).abs() < 1e-6);
        // The angle term raises the Kinect's σ only.
        assert!(k.sigma(1.0, 4.0) > k.sigma(1.0, 0.0) + 3e-4);
        assert_eq!(rs.sigma(1.0, 4.0), rs.sigma(1.0, 0.0));
    }

    #[test]
    fn back_projection_inverts_projection() {
        let k = Intrinsics::from_fov_y(160, 120, 60.0);
        let cam = Camera {
            intrinsics: k,
            pose: Pose::look_at([0.5, -0.4, 0.8], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
            depth_scale: 0.001,
        };
        let p = [0.05, 0.02, 0.03];
        let uv = cam.project_world(p).unwrap();
        let local = cam.pose.inverse().transform_point(p);
        let q = cam.back_project_world(uv[0], uv[1], local[2]);
        for i in 0..3 {
            assert!((p[i] - q[i]).abs() < 1e-9, "{p:?} vs {q:?}");
        }
    }

    #[test]
    fn look_at_points_optical_axis_at_target() {
        let pose = Pose::look_at([1.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]);
        let ahead = pose.transform_point([0.0, 0.0, 2f64.sqrt()]);
        for v in ahead {
            assert!(v.abs() < 1e-9, "{ahead:?}");
        }
        // Image "down" (+y) must point towards the world's down side.
        let down = pose.transform_point([0.0, 1.0, 0.0]);
        assert!(down[2] < 1.0);
    }
}

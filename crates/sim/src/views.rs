//! Camera placement: the named default view and seeded random views around it.
//!
//! The default view stands in front of the table (on +x, facing the arm whose base is behind the
//! table at about x = -0.5) and above it, so the whole task area and the arm working in it are in
//! view, as in the paper's setup. Random views perturb that viewpoint on a sphere around the
//! table centre for multi-view data while always aiming at the table.

use dreamitate_core::{Camera, Intrinsics, Pose};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Centre of the table top, which every view aims at.
pub const TABLE_CENTRE: [f64; 3] = [0.0, 0.0, 0.0];
/// Eye of the default view, metres.
pub const DEFAULT_EYE: [f64; 3] = [0.8, 0.0, 0.6];
/// Vertical field of view of the default view for landscape images, degrees.
pub const DEFAULT_FOV_Y_DEG: f64 = 50.0;
/// Horizontal field of view the default view keeps at least, degrees: a portrait image gets a
/// wider vertical field so the task area still fits across.
pub const MIN_FOV_X_DEG: f64 = 60.0;
/// Metres per unit of the 16-bit depth PNGs (millimetres).
pub const DEPTH_SCALE: f64 = 0.001;

/// Largest change of azimuth about the vertical through the table centre, degrees.
const MAX_AZIMUTH_DEG: f64 = 30.0;
/// Largest change of elevation, degrees; the result stays within `ELEVATION_RANGE_DEG`.
const MAX_ELEVATION_DEG: f64 = 10.0;
/// Elevations a random view may take: never grazing the table top, never straight down.
const ELEVATION_RANGE_DEG: (f64, f64) = (15.0, 80.0);
/// Range of the factor applied to the distance from the table centre.
const DISTANCE_FACTOR: (f64, f64) = (0.85, 1.15);
/// Largest offset of the aim point from the table centre on each horizontal axis, metres.
const MAX_AIM_OFFSET: f64 = 0.03;

/// The named default view: looks at the table centre from the front, above the table, and sees
/// the whole task area (within ~0.35 m of the centre) at any image size.
pub fn default_view(width: u32, height: u32) -> Camera {
    let aspect = width.max(1) as f64 / height.max(1) as f64;
    let fov_y_for_x = 2.0 * ((0.5 * MIN_FOV_X_DEG).to_radians().tan() / aspect).atan();
    let fov_y = DEFAULT_FOV_Y_DEG.max(fov_y_for_x.to_degrees());
    Camera {
        intrinsics: Intrinsics::from_fov_y(width, height, fov_y),
        pose: Pose::look_at(DEFAULT_EYE, TABLE_CENTRE, [0.0, 0.0, 1.0]),
        depth_scale: DEPTH_SCALE,
    }
}

/// `count` seeded perturbations of `around`'s viewpoint: azimuth within ±30°, elevation within
/// ±10° (kept between 15° and 80°), distance to the table centre scaled by 0.85–1.15, each aimed
/// at a point within 3 cm of the table centre. Intrinsics and depth scale are kept. The same
/// seed gives the same views.
pub fn random_views(around: &Camera, count: usize, seed: u64) -> Vec<Camera> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let centre = TABLE_CENTRE;
    let mut offset = [0, 1, 2].map(|i| around.pose.translation[i] - centre[i]);
    let mut distance = offset.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(distance.is_finite() && distance > 1e-6) {
        // A camera sitting on the table centre has no viewpoint to perturb: use the default.
        offset = [0, 1, 2].map(|i| DEFAULT_EYE[i] - centre[i]);
        distance = offset.iter().map(|v| v * v).sum::<f64>().sqrt();
    }
    let azimuth = offset[1].atan2(offset[0]);
    let elevation = (offset[2] / distance).clamp(-1.0, 1.0).asin();
    let (el_lo, el_hi) = (
        ELEVATION_RANGE_DEG.0.to_radians(),
        ELEVATION_RANGE_DEG.1.to_radians(),
    );
    (0..count)
        .map(|_| {
            let d_az = rng
                .random_range(-MAX_AZIMUTH_DEG..=MAX_AZIMUTH_DEG)
                .to_radians();
            let d_el = rng
                .random_range(-MAX_ELEVATION_DEG..=MAX_ELEVATION_DEG)
                .to_radians();
            let scale = rng.random_range(DISTANCE_FACTOR.0..=DISTANCE_FACTOR.1);
            let aim = [
                centre[0] + rng.random_range(-MAX_AIM_OFFSET..=MAX_AIM_OFFSET),
                centre[1] + rng.random_range(-MAX_AIM_OFFSET..=MAX_AIM_OFFSET),
                centre[2],
            ];
            let az = azimuth + d_az;
            let el = (elevation + d_el).clamp(el_lo, el_hi);
            let r = distance * scale;
            let eye = [
                centre[0] + r * el.cos() * az.cos(),
                centre[1] + r * el.cos() * az.sin(),
                centre[2] + r * el.sin(),
            ];
            Camera {
                intrinsics: around.intrinsics,
                pose: Pose::look_at(eye, aim, [0.0, 0.0, 1.0]),
                depth_scale: around.depth_scale,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points of the task area: a circle of radius 0.35 m on the table and 15 cm above it.
    fn task_area() -> Vec<[f64; 3]> {
        (0..36)
            .flat_map(|i| {
                let a = (i as f64 * 10.0).to_radians();
                [0.0, 0.15].map(|z| [0.35 * a.cos(), 0.35 * a.sin(), z])
            })
            .collect()
    }

    fn inside(cam: &Camera, p: [f64; 3], margin: f64) -> bool {
        let k = &cam.intrinsics;
        cam.project_world(p).is_some_and(|[u, v]| {
            u >= margin
                && v >= margin
                && u <= k.width as f64 - margin
                && v <= k.height as f64 - margin
        })
    }

    #[test]
    fn default_view_sees_the_whole_task_area_at_any_aspect() {
        for (w, h) in [(160, 120), (320, 240), (120, 160), (640, 200)] {
            let cam = default_view(w, h);
            for p in task_area() {
                assert!(inside(&cam, p, 0.0), "{w}x{h}: {p:?} outside the image");
            }
            // The optical axis goes through the table centre, which lands mid-image.
            let [u, v] = cam.project_world(TABLE_CENTRE).unwrap();
            assert!((u - w as f64 / 2.0).abs() < 1e-6 && (v - h as f64 / 2.0).abs() < 1e-6);
        }
        // Seen from the front: the arm side (-x) is farther away than the front edge (+x).
        let cam = default_view(160, 120);
        let depth = |p| cam.pose.inverse().transform_point(p)[2];
        assert!(depth([-0.35, 0.0, 0.0]) > depth([0.35, 0.0, 0.0]));
    }

    #[test]
    fn random_views_are_seeded_and_keep_the_table_centre_in_view() {
        let base = default_view(160, 120);
        let a = random_views(&base, 50, 7);
        assert_eq!(a, random_views(&base, 50, 7));
        assert_ne!(a, random_views(&base, 50, 8));
        assert_eq!(a.len(), 50);
        let margin = 20.0;
        for cam in &a {
            assert_eq!(cam.intrinsics, base.intrinsics);
            assert!(
                inside(cam, TABLE_CENTRE, margin),
                "table centre outside {cam:?}"
            );
            // Above the table top, within 0.85–1.15 of the base distance (1 m).
            let eye = cam.pose.translation;
            assert!(eye[2] > 0.1, "{eye:?}");
            let r = eye.iter().map(|v| v * v).sum::<f64>().sqrt();
            assert!((0.85 - 1e-9..=1.15 + 1e-9).contains(&r), "{r}");
        }
        // The views really differ from one another and from the base.
        assert!(a.windows(2).all(|w| w[0].pose != w[1].pose));
        assert!(a.iter().all(|c| c.pose != base.pose));
    }
}

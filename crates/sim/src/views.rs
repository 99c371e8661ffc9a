//! Camera placement: the named default view, seeded random views around it, and fixed side
//! views for a several-camera rig.
//!
//! The default view stands in front of the table (on +x, facing the arm whose base is behind the
//! table at about x = -0.5) and above it, aimed at the table centre, as in the paper's setup. Its
//! field is as narrow as keeps every start of every task and the gripper in frame with a margin
//! (measured: see the tests), so the objects are as large as the 160×120 frame allows: a cube is
//! ~17×19 px. It zooms rather than moving closer, which keeps the perspective and the occluder
//! panels' geometry (placed for this eye, see [`crate::tasks`]) as they were with the 50° field
//! the view had before. Random views perturb that viewpoint on a sphere around the table centre
//! for multi-view data while always aiming at the table. The fixed side views look at the table
//! from its left and right (the default view turned ±90° about the vertical through the table
//! centre): a panel placed between the default camera and an object (see [`crate::tasks`]) is
//! seen edge-on from there, so a rig of the default and side cameras still sees what the panel
//! hides from the default one.

use dreamitate_core::{Camera, Intrinsics, Pose};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Centre of the table top, which every view aims at.
pub const TABLE_CENTRE: [f64; 3] = [0.0, 0.0, 0.0];
/// Eye of the default view, metres.
pub const DEFAULT_EYE: [f64; 3] = [0.8, 0.0, 0.6];
/// Vertical field of view of the default view for landscape images, degrees. 30° makes the
/// objects 1.74× as large as the former 50° did; measured over 240 scripted demonstrations (every
/// task, robot and hand, seeds 0–39) the task objects and the gripper stay ≥ 20 px inside a
/// 160×120 frame, and ≥ 14 px over the whole start region.
pub const DEFAULT_FOV_Y_DEG: f64 = 30.0;
/// Horizontal field of view the default view keeps at least, degrees: a portrait image gets a
/// wider vertical field so the task area still fits across.
pub const MIN_FOV_X_DEG: f64 = 36.0;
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
/// every task object wherever a task starts it and the gripper carrying it, at any image size.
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

/// How the views after the default one are placed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ViewLayout {
    /// Seeded random views around the default one ([`random_views`]): multi-view data for the
    /// time-contrastive embedding.
    #[default]
    Random,
    /// The default view and up to [`MAX_FIXED_VIEWS`]` - 1` fixed side views ([`fixed_views`]):
    /// a rig whose cameras stay put from episode to episode, whose states are fused.
    Fixed,
}

/// Most cameras of the fixed rig: the default view and one side view on each side.
pub const MAX_FIXED_VIEWS: usize = 3;

/// Azimuth of the side views from the default view's, degrees (left, then right).
const SIDE_AZIMUTH_DEG: [f64; 2] = [90.0, -90.0];

/// The fixed rig of `count` cameras (1..=[`MAX_FIXED_VIEWS`]): the default view, then side
/// views from the table's left (+y) and right (−y), at the default view's distance and
/// elevation, aimed at the table centre, with its intrinsics and depth scale. `None` for a
/// count outside that range.
pub fn fixed_views(width: u32, height: u32, count: usize) -> Option<Vec<Camera>> {
    if !(1..=MAX_FIXED_VIEWS).contains(&count) {
        return None;
    }
    let main = default_view(width, height);
    let offset = [0, 1, 2].map(|i| DEFAULT_EYE[i] - TABLE_CENTRE[i]);
    let azimuth = offset[1].atan2(offset[0]);
    let mut views = vec![main];
    for d in SIDE_AZIMUTH_DEG.iter().take(count - 1) {
        let az = azimuth + d.to_radians();
        let (r, z) = (offset[0].hypot(offset[1]), offset[2]);
        let eye = [
            TABLE_CENTRE[0] + r * az.cos(),
            TABLE_CENTRE[1] + r * az.sin(),
            TABLE_CENTRE[2] + z,
        ];
        views.push(Camera {
            pose: Pose::look_at(eye, TABLE_CENTRE, [0.0, 0.0, 1.0]),
            ..main
        });
    }
    Some(views)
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
    use crate::tasks::{Task, TaskKind, TaskOptions};

    /// Highest the gripper tip goes in a scripted demonstration: it lifts after the release
    /// (measured: 0.179 m, hand demonstrator, Block-in-Bowl, over seeds 0–39 of every task).
    const TIP_HEIGHT: f64 = 0.18;

    /// Points every view must show for `kind`: each task object's footprint circle, at the table
    /// and at its top, wherever its centre may start (within the start radius of its nominal
    /// position), and the gripper tip at its highest above every such position.
    fn start_region(kind: TaskKind) -> Vec<[f64; 3]> {
        let task = Task::new(kind, &TaskOptions::default()).unwrap();
        let mut points = Vec::new();
        for (object, nominal) in task.objects.iter().zip(&task.nominal) {
            let (foot, top) = (object.shape.footprint_radius(), object.shape.height());
            for i in 0..36 {
                let a = (i as f64 * 10.0).to_radians();
                for r in [0.0, 0.5, 1.0].map(|f| f * task.start_radius) {
                    let c = [nominal[0] + r * a.cos(), nominal[1] + r * a.sin()];
                    for j in 0..12 {
                        let b = (j as f64 * 30.0).to_radians();
                        let [x, y] = [c[0] + foot * b.cos(), c[1] + foot * b.sin()];
                        points.extend([[x, y, 0.0], [x, y, top]]);
                    }
                    points.push([c[0], c[1], TIP_HEIGHT]);
                }
            }
        }
        points
    }

    /// The smallest distance in pixels from a projected point to the image border (negative:
    /// outside; `-inf`: behind the camera).
    fn margin(cam: &Camera, points: &[[f64; 3]]) -> f64 {
        let k = &cam.intrinsics;
        points
            .iter()
            .map(|&p| {
                cam.project_world(p).map_or(f64::NEG_INFINITY, |[u, v]| {
                    u.min(v).min(k.width as f64 - u).min(k.height as f64 - v)
                })
            })
            .fold(f64::INFINITY, f64::min)
    }

    fn inside(cam: &Camera, p: [f64; 3], margin_px: f64) -> bool {
        margin(cam, &[p]) >= margin_px
    }

    #[test]
    fn default_view_keeps_every_start_and_the_gripper_in_frame_at_any_aspect() {
        for kind in TaskKind::ALL {
            let region = start_region(kind);
            // 160×120 is the frame the pipeline works on: measured 13.0 px for every task.
            let m = margin(&default_view(160, 120), &region);
            assert!(
                m >= 12.0,
                "{kind:?}: start region {m:.1} px from the border"
            );
            for (w, h) in [(320, 240), (120, 160), (640, 200)] {
                let m = margin(&default_view(w, h), &region);
                assert!(
                    m >= 5.0,
                    "{kind:?} {w}x{h}: start region {m:.1} px from the border"
                );
            }
        }
        for (w, h) in [(160, 120), (320, 240), (120, 160), (640, 200)] {
            // The optical axis goes through the table centre, which lands mid-image.
            let [u, v] = default_view(w, h).project_world(TABLE_CENTRE).unwrap();
            assert!((u - w as f64 / 2.0).abs() < 1e-6 && (v - h as f64 / 2.0).abs() < 1e-6);
        }
        // A cube's 5 cm face at the table centre spans 11.2 px (6.4 px in the former 50° field):
        // the objects are large in the frame, not lost in a wide field.
        let cam = default_view(160, 120);
        let side = |y: f64| cam.project_world([0.0, y, 0.025]).unwrap()[0];
        let width = side(0.025) - side(-0.025);
        assert!(
            (10.5..12.0).contains(&width),
            "cube face {width:.1} px wide"
        );
        // Seen from the front: the arm side (-x) is farther away than the front edge (+x).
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
        let margin_px = 20.0;
        for cam in &a {
            assert_eq!(cam.intrinsics, base.intrinsics);
            assert!(
                inside(cam, TABLE_CENTRE, margin_px),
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

    #[test]
    fn fixed_side_views_see_every_start_and_see_past_the_panels() {
        assert!(fixed_views(160, 120, 0).is_none());
        assert!(fixed_views(160, 120, MAX_FIXED_VIEWS + 1).is_none());
        let rig = fixed_views(160, 120, 3).unwrap();
        assert_eq!(rig[0], default_view(160, 120));
        assert_eq!(fixed_views(160, 120, 2).unwrap(), rig[..2]);
        // Left and right of the table, at the default view's height, mirror images of each
        // other across the x–z plane.
        let [l, r] = [rig[1].pose.translation, rig[2].pose.translation];
        assert!(l[1] > 0.7 && r[1] < -0.7, "{l:?} {r:?}");
        assert!((l[2] - DEFAULT_EYE[2]).abs() < 1e-9 && (l[0] - r[0]).abs() < 1e-9);
        assert!((l[1] + r[1]).abs() < 1e-9);
        for kind in TaskKind::ALL {
            let region = start_region(kind);
            for cam in &rig[1..] {
                // The whole region and the gripper at its highest stay in frame, if nearer the
                // border than in the default view (measured 4.7–5.5 px for every task, side).
                let m = margin(cam, &region);
                assert!(m >= 4.0, "{kind:?}: side view {m:.1} px from the border");
            }
        }
        // An occluder panel (2 cm thick along x, 7 cm wide, 12 cm tall) 13 cm in front of an
        // object hides it from the default view; from a side view its thin edge faces the
        // camera and the object's centre stays far from the panel's image.
        let object = [0.0, 0.0, 0.025];
        let panel = [0.13, 0.0, 0.06];
        let px = |cam: &Camera, p| cam.project_world(p).unwrap();
        let (o, p) = (px(&rig[0], object), px(&rig[0], panel));
        assert!((o[0] - p[0]).abs() < 1.0, "{o:?} {p:?}");
        for cam in &rig[1..] {
            let (o, p) = (px(cam, object), px(cam, panel));
            assert!((o[0] - p[0]).abs() > 15.0, "{o:?} {p:?}");
        }
    }

    #[test]
    fn random_views_mostly_see_every_start() {
        // Around the narrow default field the perturbed views still show the whole start
        // region in nearly every case (measured 392–398 of 400 per task), and the rest cut
        // only its edge (by at most 3 px).
        let views = random_views(&default_view(160, 120), 400, 11);
        for kind in TaskKind::ALL {
            let region = start_region(kind);
            let margins: Vec<f64> = views.iter().map(|c| margin(c, &region)).collect();
            let whole = margins.iter().filter(|&&m| m >= 0.0).count();
            let worst = margins.iter().copied().fold(f64::INFINITY, f64::min);
            assert!(
                whole >= 380,
                "{kind:?}: {whole} of 400 views see the whole region"
            );
            assert!(
                worst > -8.0,
                "{kind:?}: a view cuts the region by {worst:.1} px"
            );
        }
    }
}

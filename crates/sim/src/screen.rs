//! A moving screen: a panel that the world itself carries along one camera's line of sight to
//! one object, so the object is hidden from that camera *completely* for a stretch of control
//! steps, wherever the object is (a carried cube moves under any policy), while other cameras
//! still see it from the side.
//!
//! The paper's tasks hide objects partly (the occluder panels of Block-in-Bowl, the black-out
//! patches); its method keeps a missed object's last estimate. A full occlusion of the carried
//! object is the case where that breaks: the arm keeps moving the cube while no pixel of it is
//! seen. The screen's motion belongs to the task's world, not to the demonstrator, so the
//! demonstration and every rollout see it alike: it slides in from one side of the image
//! during the control period before the hidden stretch, rides between the eye and the object
//! for the hidden steps and slides out to the other side after them.
//!
//! The geometry is in plain functions ([`screen_pose`], [`screen_half_side`]) so that a
//! multi-camera setup can place the same screen in front of any one camera.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Distance from the hidden object's centre to the screen's centre, towards the eye (metres):
/// clear of a 5 cm cube held between the fingers (its bounding sphere reaches 4.3 cm) and of
/// the fingers' pads, near enough that the screen stays small.
pub const SCREEN_DISTANCE: f64 = 0.12;
/// Half thickness of the screen (metres).
pub const SCREEN_HALF_THICKNESS: f64 = 0.004;
/// How far sideways (along the image's horizontal, metres) the screen waits before it slides
/// in and after it slides out: outside the default view's field at the table, so it is not in
/// the images outside its stretch.
pub const PARK_OFFSET: f64 = 0.7;

/// Half side of a square screen, facing the eye on the line of sight at any distance short
/// of the object's, that hides every point within `target_radius` of the object's centre.
///
/// From the eye at distance `D` the object's bounding sphere spans a cone of half-angle
/// asin(r / D); a screen at distance `D − d` whose inscribed circle has radius `h` spans
/// atan(h / (D − d)). It covers the cone when h ≥ (D − d) · r / √(D² − r²), which is below r
/// for every D > d > r, so h = r suffices at any range; 20 % and 5 mm more leave room for the
/// object's motion within one physics step.
pub fn screen_half_side(target_radius: f64) -> f64 {
    1.2 * target_radius + 0.005
}

/// Pose of a screen centred on the line from `eye` to `target` at `distance` from the target,
/// its local x axis (the thin one) along that line and its y axis horizontal, shifted by
/// `lateral` metres along y (the image's horizontal for an upright camera).
pub fn screen_pose(eye: [f64; 3], target: [f64; 3], distance: f64, lateral: f64) -> Isometry3<f64> {
    let e = Vector3::from(eye);
    let t = Vector3::from(target);
    let x = (e - t).try_normalize(1e-9).unwrap_or_else(Vector3::x);
    // Horizontal across the line of sight; for an eye straight above, the world's y.
    let y = Vector3::z()
        .cross(&x)
        .try_normalize(1e-6)
        .unwrap_or_else(Vector3::y);
    let z = x.cross(&y);
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
        Matrix3::from_columns(&[x, y, z]),
    ));
    let centre = t + x * distance + y * lateral;
    Isometry3::from_parts(Translation3::from(centre), rotation)
}

/// When a screen hides its object, in control periods from the episode's first step: from
/// `first` periods to `last` periods it is on the line of sight, so observations `first..=last`
/// (observation k is the state the k-th action is applied to, k periods in) see none of the
/// object; it slides in during the period before and out during the one after. The last
/// observation of an episode comes after the settling time, later than its step count says.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ScreenWindow {
    pub first: usize,
    pub last: usize,
}

impl ScreenWindow {
    /// Where the screen is across the line of sight at `t` seconds after the episode's first
    /// step began, with control `period` seconds: −1 parked on the entry side, 0 on the line
    /// of sight, +1 parked on the exit side, moving between with a smooth (minimum-jerk)
    /// profile.
    pub fn lateral_fraction(&self, t: f64, period: f64) -> f64 {
        let smooth = |u: f64| {
            let u = u.clamp(0.0, 1.0);
            u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
        };
        let enter = self.first.saturating_sub(1) as f64 * period;
        let covered = self.first as f64 * period;
        let leave = self.last as f64 * period;
        if t <= covered {
            // A window that starts at observation 0 is in place from the start.
            if self.first == 0 {
                return 0.0;
            }
            -1.0 + smooth((t - enter) / period)
        } else if t <= leave {
            0.0
        } else {
            smooth((t - leave) / period)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{Env, EnvConfig};
    use crate::render::Renderer;
    use crate::tasks::{FULL_OCCLUSION_WINDOW, Occlusion, TaskKind, TaskOptions};
    use crate::views::default_view;

    fn with(occlusion: Occlusion) -> EnvConfig {
        EnvConfig {
            options: TaskOptions {
                occlusion,
                ..TaskOptions::default()
            },
            ..EnvConfig::default()
        }
    }

    /// Pixels of the carried cube in the default view at every observation of one episode
    /// from `seed` driven by `policy`, and the cube's final pose.
    fn cube_pixels(
        config: EnvConfig,
        seed: u64,
        policy: &dyn Fn(&Env) -> [f64; 4],
    ) -> (Vec<usize>, nalgebra::Vector3<f64>) {
        let mut env = Env::new(TaskKind::BlockInBowl, config).unwrap();
        env.reset(seed).unwrap();
        let cam = default_view(160, 120);
        let renderer = Renderer::default();
        let held = env.task().held;
        let id = env.world().objects()[held].instance_id;
        let count = |env: &Env| {
            let r = env.world().render(&renderer, &cam);
            r.instance.mask_of(id).area()
        };
        let mut pixels = vec![count(&env)];
        while !env.done() {
            let a = policy(&env);
            env.step(a).unwrap();
            pixels.push(count(&env));
        }
        (pixels, env.world().object_pose(held).translation.vector)
    }

    #[test]
    fn the_full_occlusion_hides_the_cube_completely_in_the_demo_and_in_a_rollout() {
        let demo = |e: &Env| crate::demo::scripted_action(e);
        // A policy that is not the demonstrator's: the screen follows the cube wherever it
        // is carried.
        let wander = |e: &Env| {
            let k = e.steps_done() as f64;
            [
                0.03 * (0.7 * k).cos(),
                0.03 * (0.4 * k).sin(),
                0.01 * (k - 6.0).signum(),
                0.1,
            ]
        };
        let (_, end_open) = cube_pixels(EnvConfig::default(), 0, &demo);
        for occlusion in [Occlusion::Full, Occlusion::FullLate] {
            let w = occlusion.window().unwrap();
            // Observations 0..=20; the last one, after the settling, is hidden by a window
            // that lasts through it.
            let hidden = w.first..=w.last.min(20);
            assert!(hidden.clone().count() >= 7, "{occlusion}");
            // The demonstration (seed 0) and a rollout from another start (seed 17).
            for (seed, policy) in [(0, &demo as &dyn Fn(&Env) -> [f64; 4]), (17, &wander)] {
                let (pixels, end) = cube_pixels(with(occlusion), seed, policy);
                for k in hidden.clone() {
                    assert_eq!(
                        pixels[k], 0,
                        "{occlusion} seed {seed} observation {k}: {pixels:?}"
                    );
                }
                // Seen before the stretch (and after it, where it ends before the episode):
                // it is the screen that hides the cube.
                assert!(pixels[0] > 50 && pixels[w.first - 2] > 50, "{pixels:?}");
                if w.last + 2 <= 20 {
                    assert!(pixels[w.last + 2] > 50, "{pixels:?}");
                }
                // The screen changes no physics: the cube ends where it ends without it.
                if seed == 0 {
                    assert_eq!(end, end_open, "{occlusion}");
                }
            }
        }
        // Without the screen the demonstration sees the cube throughout.
        let (open, _) = cube_pixels(EnvConfig::default(), 0, &demo);
        assert!(open.iter().all(|&p| p > 20), "{open:?}");
        assert_eq!(FULL_OCCLUSION_WINDOW, Occlusion::Full.window().unwrap());
    }

    #[test]
    fn the_screen_faces_the_eye_on_the_line_of_sight() {
        let eye = [0.8, 0.0, 0.6];
        let target = [0.0, 0.1, 0.15];
        let p = screen_pose(eye, target, 0.12, 0.0);
        let c = p.translation.vector;
        let to_eye = (Vector3::from(eye) - Vector3::from(target)).normalize();
        // On the line, 12 cm from the target towards the eye.
        assert!((c - Vector3::from(target) - to_eye * 0.12).norm() < 1e-12);
        // Thin axis along the line, the sideways axis horizontal.
        assert!(((p.rotation * Vector3::x()) - to_eye).norm() < 1e-9);
        assert!((p.rotation * Vector3::y()).z.abs() < 1e-12);
        // Sideways shift moves it horizontally across the line.
        let q = screen_pose(eye, target, 0.12, 0.5);
        let d = q.translation.vector - c;
        assert!(
            (d.norm() - 0.5).abs() < 1e-12 && d.z.abs() < 1e-12 && d.dot(&to_eye).abs() < 1e-12
        );
        // An eye straight above still gives a proper rotation.
        let above = screen_pose([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], 0.1, 0.0);
        assert!(((above.rotation * Vector3::y()) - Vector3::y()).norm() < 1e-9);
    }

    #[test]
    fn the_half_side_covers_the_bounding_cone_at_every_range() {
        let r = 0.0433;
        let h = screen_half_side(r);
        for d_eye in [0.2, 0.5, 1.0, 3.0] {
            let need = (d_eye - SCREEN_DISTANCE) * r / (d_eye * d_eye - r * r).sqrt();
            assert!(h > need * 1.15, "range {d_eye}: {h} vs {need}");
        }
    }

    #[test]
    fn the_window_slides_in_covers_and_slides_out() {
        let w = ScreenWindow { first: 4, last: 10 };
        let p = 0.5;
        let f = |k: f64| w.lateral_fraction(k * p, p);
        assert_eq!(f(-3.0), -1.0);
        assert_eq!(f(3.0), -1.0);
        assert!((f(3.5) + 0.5).abs() < 1e-12);
        for k in [4.0, 5.5, 10.0] {
            assert_eq!(f(k), 0.0, "{k}");
        }
        assert!((f(10.5) - 0.5).abs() < 1e-12);
        assert_eq!(f(11.0), 1.0);
        assert_eq!(f(30.0), 1.0);
        let from_start = ScreenWindow { first: 0, last: 2 };
        assert_eq!(from_start.lateral_fraction(-1.0, p), 0.0);
    }
}

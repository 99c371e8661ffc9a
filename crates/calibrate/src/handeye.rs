//! Hand-eye calibration of a fixed camera ("eye to hand") with the board on the tool.
//!
//! For view `k` the robot reports `E_k = base_from_tool` and the camera measures
//! `C_k = camera_from_board`; with the unknowns `X = base_from_camera` and
//! `Y = tool_from_board`, every view satisfies `E_k · Y = X · C_k`. Eliminating `Y` between two
//! views `i`, `j` gives `A · X = X · B` with `A = E_j · E_i⁻¹` (the tool's motion in the base
//! frame) and `B = C_j · C_i⁻¹` (the board's motion in the camera frame).
//!
//! The closed form is Park & Martin's (1994): the rotation vectors satisfy `α = R_X · β`, solved
//! over every pair of views as an orthogonal Procrustes problem (the SVD form of their
//! `(MᵀM)^(-1/2) Mᵀ`, which stays defined when the motions span only two axes); the
//! translation follows from `(R_A − I) t_X = R_X t_B − t_A` by linear least squares. That
//! solution weighs every pair alike and ignores how the corner noise maps into each relative
//! motion, so it is only the start of a joint Levenberg–Marquardt refinement of `X` and `Y`
//! over the reprojection error of every corner of every view, the quantity whose noise is known.

use crate::board::Checkerboard;
use crate::error::{CalibError, Result};
use crate::lm;
use crate::pnp::{self, nearest_rotation};
use dreamitate_core::Intrinsics;
use nalgebra::{DVector, Isometry3, Matrix3, SymmetricEigen, Translation3, Vector3};

/// Fewest views that determine `X`: two relative motions about different axes.
pub const MIN_VIEWS: usize = 3;
/// Pairs of views whose tool turns less than this between them carry no rotation information
/// worth using in the closed form (radians; 2°).
const MIN_PAIR_ROTATION: f64 = 0.035;
/// Rotation axes spread less than this around one direction count as one axis (5°): the
/// rotation about that axis, and the camera's offset along it, are then unobservable.
const MIN_AXIS_SPREAD_DEG: f64 = 5.0;
/// A solution whose corners reproject farther than this on average (pixels) does not fit the
/// views: poses matched to the wrong frames, a board that slipped, or wrong intrinsics.
const MAX_RMS_PX: f64 = 5.0;
/// Iterations of the joint refinement (it converges in well under 20 from the closed form).
const REFINE_ITERATIONS: usize = 100;

/// One view of the board.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationView {
    /// Pose in the robot's base frame of a frame fixed to the link that holds the board (the
    /// tool centre point, the flange: any, as long as it is the same in every view).
    pub base_from_tool: Isometry3<f64>,
    /// The board's inner corners in this view, ordered as [`Checkerboard::points`].
    pub corners: Vec<[f64; 2]>,
}

/// The calibration's result.
#[derive(Debug, Clone, PartialEq)]
pub struct HandEye {
    /// The camera's pose in the robot's base frame (what an episode's camera pose is).
    pub base_from_camera: Isometry3<f64>,
    /// Where the board sits on the tool.
    pub tool_from_board: Isometry3<f64>,
    /// The closed-form (Park–Martin) camera pose the refinement started from.
    pub closed_form: Isometry3<f64>,
    /// Root-mean-square reprojection error over every corner of every view, pixels.
    pub rms_px: f64,
    /// The same per view.
    pub view_rms_px: Vec<f64>,
    /// Per view, how far the camera pose that view alone gives (`E_k · Y · C_k⁻¹`, with the
    /// board pose `C_k` from that view's corners) lies from the joint solution: metres and
    /// degrees. A view far off the others points to a board that slipped, a pose logged at the
    /// wrong time or a mis-detected board.
    pub view_position_m: Vec<f64>,
    pub view_rotation_deg: Vec<f64>,
    /// One standard deviation of the camera's position (metres) and orientation (degrees),
    /// from the refinement's covariance with the noise level its residuals show.
    pub sigma_position_m: f64,
    pub sigma_rotation_deg: f64,
}

/// Park–Martin closed form for `A·X = X·B` over every pair of views.
fn closed_form(tools: &[Isometry3<f64>], boards: &[Isometry3<f64>]) -> Result<Isometry3<f64>> {
    let mut pairs = Vec::new();
    for i in 0..tools.len() {
        for j in i + 1..tools.len() {
            let a = tools[j] * tools[i].inverse();
            let b = boards[j] * boards[i].inverse();
            if a.rotation.angle() >= MIN_PAIR_ROTATION {
                pairs.push((a, b));
            }
        }
    }
    if pairs.is_empty() {
        return Err(CalibError::Degenerate(
            "the board never turns by more than 2° between views (translations alone \
             leave the camera's orientation undetermined)"
                .into(),
        ));
    }
    // Spread of the rotation axes, weighted by the angle turned.
    let mut scatter = Matrix3::zeros();
    for (a, _) in &pairs {
        let v = a.rotation.scaled_axis();
        let angle = v.norm();
        scatter += (v / angle) * (v / angle).transpose() * angle;
    }
    let mut eig: Vec<f64> = SymmetricEigen::new(scatter)
        .eigenvalues
        .iter()
        .copied()
        .collect();
    eig.sort_by(|a, b| b.total_cmp(a));
    let spread_deg = (eig[1] / eig[0]).max(0.0).sqrt().asin().to_degrees();
    // NaN (no rotation at all) fails too.
    if spread_deg.is_nan() || spread_deg < MIN_AXIS_SPREAD_DEG {
        return Err(CalibError::Degenerate(format!(
            "every rotation between views is about nearly one axis (spread {spread_deg:.1}°, \
             at least {MIN_AXIS_SPREAD_DEG}° needed)"
        )));
    }
    // Rotation: argmin Σ |α − R β|², orthogonal Procrustes.
    let mut h = Matrix3::zeros();
    for (a, b) in &pairs {
        h += b.rotation.scaled_axis() * a.rotation.scaled_axis().transpose();
    }
    let rx = nearest_rotation(&h.transpose());
    // Translation: Σ (R_A − I)ᵀ(R_A − I) t = Σ (R_A − I)ᵀ (R_X t_B − t_A).
    let mut lhs = Matrix3::zeros();
    let mut rhs = Vector3::zeros();
    for (a, b) in &pairs {
        let m = a.rotation.to_rotation_matrix().into_inner() - Matrix3::identity();
        lhs += m.transpose() * m;
        rhs += m.transpose() * (rx * b.translation.vector - a.translation.vector);
    }
    let t = lhs
        .try_inverse()
        .map(|inv| inv * rhs)
        .ok_or_else(|| CalibError::Degenerate("the camera's position is undetermined".into()))?;
    Ok(Isometry3::from_parts(Translation3::from(t), rx))
}

/// The camera's pose in the robot's base frame from views of `board` through a camera with
/// intrinsics `k`.
pub fn calibrate(
    board: &Checkerboard,
    k: &Intrinsics,
    views: &[CalibrationView],
) -> Result<HandEye> {
    board.validate()?;
    if views.len() < MIN_VIEWS {
        return Err(CalibError::TooFewViews {
            found: views.len(),
            need: MIN_VIEWS,
        });
    }
    let tools: Vec<Isometry3<f64>> = views.iter().map(|v| v.base_from_tool).collect();
    let boards: Vec<Isometry3<f64>> = views
        .iter()
        .map(|v| pnp::board_pose(board, &v.corners, k).map(|p| p.camera_from_board))
        .collect::<Result<_>>()?;
    let x0 = closed_form(&tools, &boards)?;
    // Y from every view, averaged: rotations by their chordal mean.
    let ys: Vec<Isometry3<f64>> = tools
        .iter()
        .zip(&boards)
        .map(|(e, c)| e.inverse() * x0 * c)
        .collect();
    let rot_sum = ys.iter().fold(Matrix3::zeros(), |s, y| {
        s + y.rotation.to_rotation_matrix().into_inner()
    });
    let t_mean = ys
        .iter()
        .fold(Vector3::zeros(), |s, y| s + y.translation.vector)
        / ys.len() as f64;
    let y0 = Isometry3::from_parts(Translation3::from(t_mean), nearest_rotation(&rot_sum));

    let points = board.points();
    let residuals = |s: &(Isometry3<f64>, Isometry3<f64>)| {
        let x_inv = s.0.inverse();
        let mut out = Vec::with_capacity(2 * points.len() * views.len());
        for v in views {
            pnp::push_residuals(
                k,
                &(x_inv * v.base_from_tool * s.1),
                &points,
                &v.corners,
                &mut out,
            );
        }
        DVector::from_vec(out)
    };
    let sol = lm::minimise(
        (x0, y0),
        12,
        |s, d| {
            (
                lm::retract(&s.0, &d.as_slice()[..6]),
                lm::retract(&s.1, &d.as_slice()[6..]),
            )
        },
        residuals,
        REFINE_ITERATIONS,
    );
    let (x, y) = sol.state;
    let corners = (points.len() * views.len()) as f64;
    let rms_px = (sol.cost / corners).sqrt();
    if rms_px.is_nan() || rms_px > MAX_RMS_PX {
        return Err(CalibError::Diverged(format!(
            "the corners reproject {rms_px:.1} px off on average (at most {MAX_RMS_PX} px \
             expected): the tool poses and the views disagree (poses matched to the wrong \
             frames, a board that slipped in the gripper, or wrong intrinsics)"
        )));
    }
    let view_rms_px = views
        .iter()
        .map(|v| {
            let mut r = Vec::new();
            pnp::push_residuals(
                k,
                &(x.inverse() * v.base_from_tool * y),
                &points,
                &v.corners,
                &mut r,
            );
            (r.iter().map(|e| e * e).sum::<f64>() / points.len() as f64).sqrt()
        })
        .collect();
    let (view_position_m, view_rotation_deg) = tools
        .iter()
        .zip(&boards)
        .map(|(e, c)| {
            let d = x.inverse() * (e * y * c.inverse());
            (d.translation.vector.norm(), d.rotation.angle().to_degrees())
        })
        .unzip();
    let dof = (sol.residuals as f64 - 12.0).max(1.0);
    let (sigma_position_m, sigma_rotation_deg) = match sol.jtj.clone().try_inverse() {
        Some(inv) => {
            let var = sol.cost / dof;
            let tr = |a: usize| (0..3).map(|i| inv[(a + i, a + i)]).sum::<f64>() * var;
            (tr(0).max(0.0).sqrt(), tr(3).max(0.0).sqrt().to_degrees())
        }
        None => (f64::INFINITY, f64::INFINITY),
    };
    Ok(HandEye {
        base_from_camera: x,
        tool_from_board: y,
        closed_form: x0,
        rms_px,
        view_rms_px,
        view_position_m,
        view_rotation_deg,
        sigma_position_m,
        sigma_rotation_deg,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    /// Exact views of a board on a tool moved to `tools`, corners jittered by `noise_px`.
    fn views(
        board: &Checkerboard,
        k: &Intrinsics,
        x: &Isometry3<f64>,
        y: &Isometry3<f64>,
        tools: &[Isometry3<f64>],
        noise_px: f64,
        seed: u64,
    ) -> Vec<CalibrationView> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = Normal::new(0.0, noise_px.max(1e-12)).unwrap();
        tools
            .iter()
            .map(|e| CalibrationView {
                base_from_tool: *e,
                corners: board
                    .points()
                    .iter()
                    .map(|p| {
                        let uv = pnp::project(k, &(x.inverse() * e * y * p)).unwrap();
                        [uv[0] + n.sample(&mut rng), uv[1] + n.sample(&mut rng)]
                    })
                    .collect(),
            })
            .collect()
    }

    fn setup() -> (Checkerboard, Intrinsics, Isometry3<f64>, Isometry3<f64>) {
        let board = Checkerboard::new(7, 6, 0.025).unwrap();
        let k = Intrinsics::from_fov_y(640, 480, 35.0);
        // Camera in front of the arm looking back at it; board hanging under the tool.
        let x = Isometry3::face_towards(
            &nalgebra::Point3::new(0.8, 0.1, 0.5),
            &nalgebra::Point3::new(0.0, 0.0, 0.25),
            &Vector3::new(0.0, 0.0, -1.0),
        );
        let y = Isometry3::new(Vector3::new(0.02, -0.07, 0.12), Vector3::new(0.1, 1.5, 0.2));
        (board, k, x, y)
    }

    /// Tool poses whose boards face the camera, turned about random axes by up to `tilt`.
    fn tools(
        x: &Isometry3<f64>,
        y: &Isometry3<f64>,
        n: usize,
        tilt: f64,
        seed: u64,
    ) -> Vec<Isometry3<f64>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // The board 0.8 m in front of the camera, facing it.
        let centre = Isometry3::translation(-0.08, -0.075, 0.8);
        (0..n)
            .map(|_| {
                let shift = Vector3::new(
                    rng.random_range(-0.08..0.08),
                    rng.random_range(-0.06..0.06),
                    rng.random_range(-0.1..0.1),
                );
                let axis = Vector3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-0.3..0.3),
                );
                let turn = Isometry3::new(
                    Vector3::zeros(),
                    axis.normalize() * rng.random_range(0.3 * tilt..tilt),
                );
                let camera_from_board =
                    Isometry3::translation(shift.x, shift.y, shift.z) * centre * turn;
                x * camera_from_board * y.inverse()
            })
            .collect()
    }

    #[test]
    fn exact_views_give_the_exact_camera() {
        let (board, k, x, y) = setup();
        let t = tools(&x, &y, 8, 0.5, 1);
        let got = calibrate(&board, &k, &views(&board, &k, &x, &y, &t, 0.0, 0)).unwrap();
        let d = x.inverse() * got.base_from_camera;
        assert!(d.translation.vector.norm() < 1e-7, "{d}");
        assert!(d.rotation.angle() < 1e-7);
        let d = x.inverse() * got.closed_form;
        assert!(d.translation.vector.norm() < 1e-6, "closed form {d}");
        let d = y.inverse() * got.tool_from_board;
        assert!(d.translation.vector.norm() < 1e-7, "{d}");
    }

    #[test]
    fn noisy_corners_give_a_camera_within_the_reported_uncertainty() {
        let (board, k, x, y) = setup();
        let t = tools(&x, &y, 12, 0.5, 2);
        let got = calibrate(&board, &k, &views(&board, &k, &x, &y, &t, 0.3, 5)).unwrap();
        let d = x.inverse() * got.base_from_camera;
        let pos = d.translation.vector.norm();
        let rot = d.rotation.angle().to_degrees();
        assert!(
            pos < 4.0 * got.sigma_position_m && pos < 2e-3,
            "{pos} vs σ {}",
            got.sigma_position_m
        );
        assert!(
            rot < 4.0 * got.sigma_rotation_deg && rot < 0.3,
            "{rot}° vs σ {}",
            got.sigma_rotation_deg
        );
        assert!(
            (got.rms_px - 0.3 * 2f64.sqrt()).abs() < 0.1,
            "rms {}",
            got.rms_px
        );
        assert_eq!(got.view_rms_px.len(), 12);
    }

    #[test]
    fn bad_view_sets_are_refused_with_reasons() {
        let (board, k, x, y) = setup();
        let t = tools(&x, &y, 8, 0.5, 3);
        let all = views(&board, &k, &x, &y, &t, 0.1, 0);
        let e = calibrate(&board, &k, &all[..2]).unwrap_err().to_string();
        assert!(e.contains("2 views with the board found"), "{e}");
        // Rotations about one axis only (the tool's z), moving along it.
        let axis: Vec<Isometry3<f64>> = (0..6)
            .map(|i| {
                t[0] * Isometry3::new(
                    Vector3::new(0.0, 0.0, 0.01 * i as f64),
                    Vector3::z() * 0.15 * i as f64,
                )
            })
            .collect();
        let e = calibrate(&board, &k, &views(&board, &k, &x, &y, &axis, 0.1, 0))
            .unwrap_err()
            .to_string();
        assert!(e.contains("about nearly one axis"), "{e}");
        // Translations only.
        let shifted: Vec<Isometry3<f64>> = (0..5)
            .map(|i| Isometry3::translation(0.02 * i as f64, 0.0, 0.01 * i as f64) * t[0])
            .collect();
        let e = calibrate(&board, &k, &views(&board, &k, &x, &y, &shifted, 0.1, 0))
            .unwrap_err()
            .to_string();
        assert!(e.contains("never turns"), "{e}");
        // Poses shuffled against their views do not fit.
        let mut wrong = all.clone();
        let first = wrong[0].base_from_tool;
        wrong[0].base_from_tool = wrong[1].base_from_tool;
        wrong[1].base_from_tool = first;
        let e = calibrate(&board, &k, &wrong).unwrap_err().to_string();
        assert!(e.contains("reproject"), "{e}");
    }
}

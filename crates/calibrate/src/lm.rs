//! A small Levenberg–Marquardt least-squares solver over states with their own update rule
//! (poses are updated on the manifold, not as raw numbers), with a central-difference
//! Jacobian: the problems here have at most a dozen unknowns, where differencing costs far
//! less than the bugs of hand-written derivatives.
//!
//! Why not the `levenberg-marquardt` crate (a MINPACK port; 0.15.0, the latest release, was
//! checked): it is built on nalgebra 0.34 while the workspace uses 0.35, so it would compile a
//! second nalgebra and simba and every residual vector and Jacobian would be copied between
//! the two versions' types. It also works on a plain parameter vector (a pose needs a fixed
//! chart around the start) and does not hand back `JᵀJ`, which the calibration's covariance
//! needs. Measured on the board-pose problem (6 unknowns, 30 corners with 0.3 px noise, the
//! same residuals and start, 2000 seeded trials, release build on a 2-core machine busy with
//! another build): both reach the same minima (mean cost 4.876117 px², the same worst
//! position error), the crate in 174 µs per solve against 370 µs here. That does not pay
//! for the second nalgebra: in a 12-view 640×480 calibration (RealSense model, seed 1) the
//! board poses and the hand-eye solve, all the least squares there is, take 9 ms of 366 ms
//! (corner detection and image decoding take the rest), so the crate would save about 1 %.

use nalgebra::{DMatrix, DVector, Isometry3, Vector3};

/// Step for the central differences: near the cube root of machine epsilon for unknowns of
/// order one (metres and radians).
const DIFF_STEP: f64 = 1e-6;

/// The minimum found and what the covariance of the estimate needs.
pub(crate) struct Solution<S> {
    pub state: S,
    /// Sum of squared residuals at `state`.
    pub cost: f64,
    /// `JᵀJ` at `state`.
    pub jtj: DMatrix<f64>,
    pub residuals: usize,
}

/// The state `s` moved by `d` in its local frame: `d[0..3]` a translation, `d[3..6]` a rotation
/// vector, both expressed in the pose's own frame (`s · exp(d)`).
pub(crate) fn retract(s: &Isometry3<f64>, d: &[f64]) -> Isometry3<f64> {
    s * Isometry3::new(
        Vector3::new(d[0], d[1], d[2]),
        Vector3::new(d[3], d[4], d[5]),
    )
}

fn jacobian<S>(
    s: &S,
    r0_len: usize,
    dim: usize,
    apply: &impl Fn(&S, &DVector<f64>) -> S,
    residuals: &impl Fn(&S) -> DVector<f64>,
) -> DMatrix<f64> {
    let mut j = DMatrix::zeros(r0_len, dim);
    for k in 0..dim {
        let mut d = DVector::zeros(dim);
        d[k] = DIFF_STEP;
        let plus = residuals(&apply(s, &d));
        d[k] = -DIFF_STEP;
        let minus = residuals(&apply(s, &d));
        j.set_column(k, &((plus - minus) / (2.0 * DIFF_STEP)));
    }
    j
}

/// Minimises `|residuals(s)|²` from `start`, moving the state with `apply(s, delta)` where
/// `delta` has `dim` entries. `residuals` must return the same number of entries for every
/// state. Stops after `max_iter` iterations or once a step no longer lowers the cost.
pub(crate) fn minimise<S: Clone>(
    start: S,
    dim: usize,
    apply: impl Fn(&S, &DVector<f64>) -> S,
    residuals: impl Fn(&S) -> DVector<f64>,
    max_iter: usize,
) -> Solution<S> {
    let mut s = start;
    let mut r = residuals(&s);
    let mut cost = r.norm_squared();
    let mut lambda: Option<f64> = None;
    for _ in 0..max_iter {
        let j = jacobian(&s, r.len(), dim, &apply, &residuals);
        let jtj = j.transpose() * &j;
        let g = j.transpose() * &r;
        let damping = *lambda.get_or_insert_with(|| 1e-3 * jtj.diagonal().max().max(1e-12));
        let mut lam = damping;
        let mut improved = false;
        // Raise the damping until a step lowers the cost (or give up: a minimum).
        for _ in 0..30 {
            let mut a = jtj.clone();
            for k in 0..dim {
                a[(k, k)] += lam * jtj[(k, k)].max(1e-12);
            }
            let Some(delta) = a.cholesky().map(|c| c.solve(&(-&g))) else {
                lam *= 4.0;
                continue;
            };
            let cand = apply(&s, &delta);
            let rc = residuals(&cand);
            let cc = rc.norm_squared();
            if cc.is_finite() && cc < cost {
                let gain = (cost - cc) / cost.max(1e-300);
                s = cand;
                r = rc;
                cost = cc;
                lam = (lam / 3.0).max(1e-12);
                improved = gain > 1e-14 && delta.norm() > 1e-14;
                break;
            }
            lam *= 4.0;
        }
        lambda = Some(lam);
        if !improved {
            break;
        }
    }
    let j = jacobian(&s, r.len(), dim, &apply, &residuals);
    Solution {
        jtj: j.transpose() * &j,
        state: s,
        cost,
        residuals: r.len(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fits_a_curve_from_far_away() {
        // y = a·exp(b·x) through noise-free samples; start far from (2, -0.5).
        let xs: Vec<f64> = (0..20).map(|k| k as f64 * 0.2).collect();
        let ys: Vec<f64> = xs.iter().map(|x| 2.0 * (-0.5 * x).exp()).collect();
        let sol = minimise(
            DVector::from_vec(vec![1.0, 0.3]),
            2,
            |s, d| s + d,
            |s| {
                DVector::from_iterator(
                    xs.len(),
                    xs.iter().zip(&ys).map(|(x, y)| s[0] * (s[1] * x).exp() - y),
                )
            },
            100,
        );
        assert!((sol.state[0] - 2.0).abs() < 1e-8, "{}", sol.state);
        assert!((sol.state[1] + 0.5).abs() < 1e-8, "{}", sol.state);
        assert!(sol.cost < 1e-16);
    }
}

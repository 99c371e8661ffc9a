//! Small dense linear-algebra helpers shared by the fits and the optimisers.

use nalgebra::{Cholesky, DMatrix, DVector, Dyn};

/// Replaces `m` by its symmetric part; round-off makes covariances drift from symmetry and
/// Cholesky only reads one triangle.
pub(crate) fn symmetrize(m: &mut DMatrix<f64>) {
    let n = m.nrows();
    for i in 0..n {
        for j in 0..i {
            let v = 0.5 * (m[(i, j)] + m[(j, i)]);
            m[(i, j)] = v;
            m[(j, i)] = v;
        }
    }
}

/// Cholesky factorisation that also rejects non-finite input (nalgebra's would propagate NaN).
pub(crate) fn cholesky(m: &DMatrix<f64>) -> Option<Cholesky<f64, Dyn>> {
    if !m.iter().all(|v| v.is_finite()) {
        return None;
    }
    let c = Cholesky::new(m.clone())?;
    if c.l_dirty()
        .diagonal()
        .iter()
        .all(|d| d.is_finite() && *d > 0.0)
    {
        Some(c)
    } else {
        None
    }
}

/// log Σ exp(v), stable for large magnitudes; −∞ for an empty or all −∞ input.
pub(crate) fn logsumexp(v: impl Iterator<Item = f64> + Clone) -> f64 {
    let max = v.clone().fold(f64::NEG_INFINITY, f64::max);
    if max == f64::NEG_INFINITY {
        return f64::NEG_INFINITY;
    }
    max + v.map(|x| (x - max).exp()).sum::<f64>().ln()
}

/// True when every entry is finite.
pub(crate) fn all_finite_m(m: &DMatrix<f64>) -> bool {
    m.iter().all(|v| v.is_finite())
}

/// True when every entry is finite.
pub(crate) fn all_finite_v(v: &DVector<f64>) -> bool {
    v.iter().all(|x| x.is_finite())
}

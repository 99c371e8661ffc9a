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

/// e^x for x ≤ 0 to about 1 ulp, in straight-line arithmetic that the compiler turns into
/// vector instructions over a slice (the libm call is a quarter of an EM iteration at
/// D = 10). Results below 2⁻¹⁰²¹ (x < −708) are flushed to 0; NaN stays NaN.
///
/// x = k ln 2 + r with |r| ≤ ½ ln 2 (Cody–Waite split of ln 2), e^r by its degree-13
/// Taylor polynomial (truncation < 1e-17), 2^k from the exponent bits.
pub(crate) fn exp_nonpositive(x: f64) -> f64 {
    // fdlibm's split: LN2_HI has its low 32 mantissa bits zero, so k·LN2_HI is exact.
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    // 1.5·2⁵²: adding it rounds to an integer held in the low mantissa bits.
    const ROUND: f64 = 6_755_399_441_055_744.0;
    let t = x * std::f64::consts::LOG2_E + ROUND;
    let k = t - ROUND;
    let r = (x - k * LN2_HI) - k * LN2_LO;
    let mut p = 1.0 / 6_227_020_800.0;
    for d in [
        479_001_600.0,
        39_916_800.0,
        3_628_800.0,
        362_880.0,
        40_320.0,
        5_040.0,
        720.0,
        120.0,
        24.0,
        6.0,
        2.0,
        1.0,
        1.0,
    ] {
        p = p * r + 1.0 / d;
    }
    let scale = f64::from_bits(t.to_bits().wrapping_sub(ROUND.to_bits()).wrapping_add(1023) << 52);
    if x < -708.0 { 0.0 } else { p * scale }
}

/// True when every entry is finite.
pub(crate) fn all_finite_m(m: &DMatrix<f64>) -> bool {
    m.iter().all(|v| v.is_finite())
}

/// True when every entry is finite.
pub(crate) fn all_finite_v(v: &DVector<f64>) -> bool {
    v.iter().all(|x| x.is_finite())
}

#[cfg(test)]
mod tests {
    use super::exp_nonpositive;

    #[test]
    fn fast_exp_matches_the_library_exp_to_two_ulp() {
        let mut worst: f64 = 0.0;
        for i in 0..=200_000 {
            let x = -708.0 * i as f64 / 200_000.0;
            let want = x.exp();
            let got = exp_nonpositive(x);
            worst = worst.max(((got - want) / want).abs());
        }
        assert!(worst < 4.5e-16, "worst relative error {worst:e}");
        assert_eq!(exp_nonpositive(0.0), 1.0);
        assert_eq!(exp_nonpositive(-709.0), 0.0);
        assert_eq!(exp_nonpositive(f64::NEG_INFINITY), 0.0);
        assert!(exp_nonpositive(f64::NAN).is_nan());
    }
}

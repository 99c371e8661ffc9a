//! Axis ranges and tick positions on the 1–2–5 ladder, shared by the PNG and SVG renderers so
//! both draw the same axes.

/// Tick step on the 1–2–5 ladder giving about `target` intervals over `span`.
pub fn nice_step(span: f64, target: usize) -> f64 {
    let raw = span / target.max(1) as f64;
    if !(raw.is_finite() && raw > 0.0) {
        return 1.0;
    }
    let magnitude = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * magnitude)
        .find(|s| *s >= raw * (1.0 - 1e-9))
        .unwrap_or(10.0 * magnitude)
}

/// An axis: its drawn range and its ticks.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    pub lo: f64,
    pub hi: f64,
    pub ticks: Vec<f64>,
    step: f64,
}

impl Axis {
    /// An axis covering `[lo, hi]`, widened to whole tick steps unless `exact`; `integer`
    /// keeps the step at least 1 (iteration and step counts have no fractional ticks).
    pub fn new(lo: f64, hi: f64, exact: bool, integer: bool) -> Axis {
        let (mut lo, mut hi) = if lo.is_finite() && hi.is_finite() && lo <= hi {
            (lo, hi)
        } else {
            (0.0, 1.0)
        };
        if hi - lo < 1e-12 * lo.abs().max(1.0) {
            let pad = if lo == 0.0 { 1.0 } else { 0.1 * lo.abs() };
            lo -= pad;
            hi += pad;
        }
        let mut step = nice_step(hi - lo, 5);
        if integer {
            step = step.max(1.0).round();
        }
        if !exact {
            lo = (lo / step).floor() * step;
            hi = (hi / step).ceil() * step;
        }
        let first = (lo / step - 1e-9).ceil() as i64;
        let last = (hi / step + 1e-9).floor() as i64;
        let ticks = (first..=last).map(|k| k as f64 * step).collect();
        Axis {
            lo,
            hi,
            ticks,
            step,
        }
    }

    /// Position of `v` along the axis, 0 at `lo` and 1 at `hi`.
    pub fn fraction(&self, v: f64) -> f64 {
        (v - self.lo) / (self.hi - self.lo)
    }

    /// A tick's label with as many decimals as the step needs.
    pub fn label(&self, v: f64) -> String {
        let v = if v.abs() < 1e-9 * self.step { 0.0 } else { v };
        let big = self.lo.abs().max(self.hi.abs());
        if big >= 1e5 || self.step < 1e-4 {
            return format!("{v:.1e}");
        }
        let decimals = (-self.step.log10().floor()).max(0.0) as usize;
        format!("{v:.decimals$}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_follow_the_one_two_five_ladder() {
        assert_eq!(nice_step(1.0, 5), 0.2);
        assert_eq!(nice_step(15.8, 5), 5.0);
        assert_eq!(nice_step(0.003, 5), 0.001);
        assert_eq!(nice_step(100.0, 5), 20.0);
        assert_eq!(nice_step(f64::NAN, 5), 1.0);
    }

    #[test]
    fn axes_widen_to_whole_steps_and_label_them() {
        let a = Axis::new(-3.7, 12.1, false, false);
        assert_eq!((a.lo, a.hi), (-5.0, 15.0));
        assert_eq!(a.ticks, vec![-5.0, 0.0, 5.0, 10.0, 15.0]);
        assert_eq!(a.label(5.0), "5");
        let b = Axis::new(0.0, 1.0, true, false);
        assert_eq!(b.ticks.len(), 6);
        assert_eq!(b.label(b.ticks[1]), "0.2");
        assert_eq!(b.fraction(0.25), 0.25);
        // Few iterations: integer ticks only.
        let c = Axis::new(0.0, 3.0, false, true);
        assert!(c.ticks.iter().all(|t| t.fract() == 0.0), "{:?}", c.ticks);
        // A constant series still gets a range to draw in; no data gets [0, 1].
        let d = Axis::new(2.0, 2.0, false, false);
        assert!(d.lo < 2.0 && d.hi > 2.0);
        assert_eq!(
            Axis::new(f64::INFINITY, f64::NEG_INFINITY, true, false).lo,
            0.0
        );
        assert_eq!(Axis::new(0.0, 2e5, false, false).label(1e5), "1.0e5");
    }
}

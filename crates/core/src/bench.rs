//! Figures for `dreamitate bench`: every stage measures its standard workload the same way.
//!
//! A benchmark here is a measurement, never a pass/fail test: each figure reports the median,
//! minimum and maximum over several runs taken after a warm-up, so noise on a shared machine is
//! visible rather than hidden in a single number.

use crate::stats::median;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// One measured quantity.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Figure {
    pub name: String,
    pub unit: String,
    pub median: f64,
    pub min: f64,
    pub max: f64,
    pub runs: usize,
}

impl Figure {
    /// Summarises already-measured values (one per run).
    pub fn from_values(name: impl Into<String>, unit: impl Into<String>, values: &[f64]) -> Self {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        v.sort_by(f64::total_cmp);
        Self {
            name: name.into(),
            unit: unit.into(),
            median: median(&v),
            min: v.first().copied().unwrap_or(f64::NAN),
            max: v.last().copied().unwrap_or(f64::NAN),
            runs: v.len(),
        }
    }
}

/// Runs `work` `warmup` times unmeasured, then `runs` times, and reports each run's wall time
/// in milliseconds.
pub fn time_ms(name: impl Into<String>, warmup: usize, runs: usize, work: impl FnMut()) -> Figure {
    let values: Vec<f64> = wall_seconds(warmup, runs, work)
        .iter()
        .map(|s| s * 1e3)
        .collect();
    Figure::from_values(name, "ms", &values)
}

/// Like [`time_ms`] but reports a rate: `items` processed per run, divided by the run's time.
pub fn rate_per_s(
    name: impl Into<String>,
    unit: impl Into<String>,
    items: f64,
    warmup: usize,
    runs: usize,
    work: impl FnMut(),
) -> Figure {
    let values: Vec<f64> = wall_seconds(warmup, runs, work)
        .iter()
        .map(|s| items / s)
        .collect();
    Figure::from_values(name, unit, &values)
}

/// Each of `runs` measured runs' wall time in seconds, after `warmup` unmeasured ones.
fn wall_seconds(warmup: usize, runs: usize, mut work: impl FnMut()) -> Vec<f64> {
    for _ in 0..warmup {
        work();
    }
    (0..runs)
        .map(|_| {
            let t = Instant::now();
            work();
            t.elapsed().as_secs_f64()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_even_and_odd_counts() {
        let f = Figure::from_values("x", "ms", &[3.0, 1.0, 2.0]);
        assert_eq!((f.median, f.min, f.max, f.runs), (2.0, 1.0, 3.0, 3));
        let g = Figure::from_values("x", "ms", &[4.0, 1.0, 2.0, 3.0]);
        assert_eq!(g.median, 2.5);
    }
}

//! Rollouts: states, actions, the noise that drew the actions, and optionally a measured cost.

use nalgebra::{DMatrix, DVector};

use crate::error::{PilqrError, Result, dim_err};
use crate::linalg::{all_finite_m, all_finite_v};

/// One trajectory of `T` steps: x (T×dX), u (T×dU), the standard-normal noise ε (T×dU) with
/// u_t = K_t x_t + k_t + L_t ε_t, and an optional per-step cost measured outside the cost
/// model (a real robot's reward); when absent the cost model's value is used.
///
/// PILQR needs the noise, not only the actions: the residual cost and the step-size rule
/// replay each sample's ε through the fitted model.
#[derive(Debug, Clone)]
pub struct Sample {
    x: DMatrix<f64>,
    u: DMatrix<f64>,
    noise: DMatrix<f64>,
    cost: Option<DVector<f64>>,
}

impl Sample {
    /// Checks that the three matrices share a horizon and hold only finite values.
    pub fn new(x: DMatrix<f64>, u: DMatrix<f64>, noise: DMatrix<f64>) -> Result<Self> {
        let t_len = x.nrows();
        if t_len < 2 {
            return Err(dim_err("sample horizon", ">= 2", t_len));
        }
        if u.nrows() != t_len || noise.nrows() != t_len {
            return Err(dim_err(
                "sample horizon",
                t_len,
                format!("u has {} rows, noise {}", u.nrows(), noise.nrows()),
            ));
        }
        if noise.ncols() != u.ncols() {
            return Err(dim_err("noise columns", u.ncols(), noise.ncols()));
        }
        if x.ncols() == 0 || u.ncols() == 0 {
            return Err(dim_err(
                "sample dimensions",
                "dX, dU >= 1",
                format!("{}, {}", x.ncols(), u.ncols()),
            ));
        }
        if !all_finite_m(&x) {
            return Err(PilqrError::NonFinite("sample states".into()));
        }
        if !all_finite_m(&u) || !all_finite_m(&noise) {
            return Err(PilqrError::NonFinite("sample actions or noise".into()));
        }
        Ok(Self {
            x,
            u,
            noise,
            cost: None,
        })
    }

    /// Attaches a measured per-step cost (length T, finite).
    pub fn with_cost(mut self, cost: DVector<f64>) -> Result<Self> {
        if cost.len() != self.horizon() {
            return Err(dim_err("sample cost", self.horizon(), cost.len()));
        }
        if !all_finite_v(&cost) {
            return Err(PilqrError::NonFinite("sample cost".into()));
        }
        self.cost = Some(cost);
        Ok(self)
    }

    /// States, one row per step.
    pub fn x(&self) -> &DMatrix<f64> {
        &self.x
    }
    /// Actions, one row per step.
    pub fn u(&self) -> &DMatrix<f64> {
        &self.u
    }
    /// Standard-normal noise that drew the actions, one row per step.
    pub fn noise(&self) -> &DMatrix<f64> {
        &self.noise
    }
    /// Measured per-step cost, if any.
    pub fn cost(&self) -> Option<&DVector<f64>> {
        self.cost.as_ref()
    }
    /// Number of steps T.
    pub fn horizon(&self) -> usize {
        self.x.nrows()
    }
    /// State dimension dX.
    pub fn dim_x(&self) -> usize {
        self.x.ncols()
    }
    /// Action dimension dU.
    pub fn dim_u(&self) -> usize {
        self.u.ncols()
    }
}

/// A non-empty set of samples sharing T, dX and dU.
#[derive(Debug, Clone)]
pub struct SampleList {
    samples: Vec<Sample>,
}

impl SampleList {
    /// Checks that every sample has the same shape as the first.
    pub fn new(samples: Vec<Sample>) -> Result<Self> {
        let first = samples
            .first()
            .ok_or_else(|| PilqrError::TooFewSamples("an empty sample list".into()))?;
        let shape = (first.horizon(), first.dim_x(), first.dim_u());
        for (i, s) in samples.iter().enumerate() {
            let got = (s.horizon(), s.dim_x(), s.dim_u());
            if got != shape {
                return Err(dim_err(
                    format!("sample {i} (T, dX, dU)"),
                    format!("{shape:?}"),
                    format!("{got:?}"),
                ));
            }
        }
        Ok(Self { samples })
    }
    /// Number of samples N.
    pub fn len(&self) -> usize {
        self.samples.len()
    }
    /// Always false: a list holds at least one sample.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }
    /// The samples.
    pub fn samples(&self) -> &[Sample] {
        &self.samples
    }
    /// Horizon T.
    pub fn horizon(&self) -> usize {
        self.samples[0].horizon()
    }
    /// State dimension dX.
    pub fn dim_x(&self) -> usize {
        self.samples[0].dim_x()
    }
    /// Action dimension dU.
    pub fn dim_u(&self) -> usize {
        self.samples[0].dim_u()
    }
}

//! Costs with their first and second derivatives per step: LQR needs the quadratic
//! expansion, PI² only the value.

use std::sync::Arc;

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::error::{PilqrError, Result, dim_err};
use crate::linalg::all_finite_m;

/// Value and derivatives of a cost along one trajectory, one entry per step.
#[derive(Debug, Clone)]
pub struct CostExpansion {
    /// l_t.
    pub l: DVector<f64>,
    /// ∂l/∂x, one row per step (T×dX).
    pub lx: DMatrix<f64>,
    /// ∂l/∂u, one row per step (T×dU).
    pub lu: DMatrix<f64>,
    /// ∂²l/∂x², per step.
    pub lxx: Vec<DMatrix<f64>>,
    /// ∂²l/∂u², per step.
    pub luu: Vec<DMatrix<f64>>,
    /// ∂²l/∂u∂x (dU×dX), per step.
    pub lux: Vec<DMatrix<f64>>,
}

impl CostExpansion {
    /// All-zero expansion, the neutral element of a sum.
    pub fn zeros(t_len: usize, dx: usize, du: usize) -> Self {
        Self {
            l: DVector::zeros(t_len),
            lx: DMatrix::zeros(t_len, dx),
            lu: DMatrix::zeros(t_len, du),
            lxx: vec![DMatrix::zeros(dx, dx); t_len],
            luu: vec![DMatrix::zeros(du, du); t_len],
            lux: vec![DMatrix::zeros(du, dx); t_len],
        }
    }

    fn add_scaled(&mut self, other: &Self, w: f64) {
        self.l += &other.l * w;
        self.lx += &other.lx * w;
        self.lu += &other.lu * w;
        for t in 0..self.lxx.len() {
            self.lxx[t] += &other.lxx[t] * w;
            self.luu[t] += &other.luu[t] * w;
            self.lux[t] += &other.lux[t] * w;
        }
    }

    /// True when every value and derivative is finite.
    pub fn is_finite(&self) -> bool {
        self.l.iter().all(|v| v.is_finite())
            && all_finite_m(&self.lx)
            && all_finite_m(&self.lu)
            && self
                .lxx
                .iter()
                .chain(&self.luu)
                .chain(&self.lux)
                .all(all_finite_m)
    }
}

/// A per-step cost of states x (T×dX) and actions u (T×dU).
pub trait Cost: Send + Sync {
    /// Value and derivatives at every step.
    fn eval(&self, x: &DMatrix<f64>, u: &DMatrix<f64>) -> Result<CostExpansion>;
}

fn check_xu(
    x: &DMatrix<f64>,
    u: &DMatrix<f64>,
    dx: usize,
    du: usize,
    t_len: Option<usize>,
) -> Result<()> {
    if x.ncols() != dx {
        return Err(dim_err("cost state", dx, x.ncols()));
    }
    if u.ncols() != du {
        return Err(dim_err("cost action", du, u.ncols()));
    }
    if u.nrows() != x.nrows() {
        return Err(dim_err("cost horizon (u)", x.nrows(), u.nrows()));
    }
    if let Some(t) = t_len
        && x.nrows() != t
    {
        return Err(dim_err("cost horizon (target)", t, x.nrows()));
    }
    Ok(())
}

/// ½(x_t − x*_t)ᵀ Q (x_t − x*_t) + ½ u_tᵀ R u_t, with a per-step multiplier (GPS's ramps).
#[derive(Debug, Clone)]
pub struct QuadraticCost {
    q: DMatrix<f64>,
    r: DMatrix<f64>,
    target: DMatrix<f64>,
    step_weight: DVector<f64>,
}

impl QuadraticCost {
    /// `target` is T×dX; `step_weight` (length T) scales each step's cost.
    pub fn new(
        q: DMatrix<f64>,
        r: DMatrix<f64>,
        target: DMatrix<f64>,
        step_weight: DVector<f64>,
    ) -> Result<Self> {
        let dx = q.nrows();
        if q.ncols() != dx || r.nrows() != r.ncols() {
            return Err(dim_err(
                "quadratic cost weights",
                "square Q and R",
                format!("{:?}, {:?}", q.shape(), r.shape()),
            ));
        }
        if target.ncols() != dx {
            return Err(dim_err("quadratic cost target", dx, target.ncols()));
        }
        if step_weight.len() != target.nrows() {
            return Err(dim_err(
                "quadratic cost step weights",
                target.nrows(),
                step_weight.len(),
            ));
        }
        if !all_finite_m(&q)
            || !all_finite_m(&r)
            || !all_finite_m(&target)
            || !step_weight.iter().all(|v| v.is_finite())
        {
            return Err(PilqrError::NonFinite("quadratic cost parameters".into()));
        }
        Ok(Self {
            q,
            r,
            target,
            step_weight,
        })
    }
}

impl Cost for QuadraticCost {
    fn eval(&self, x: &DMatrix<f64>, u: &DMatrix<f64>) -> Result<CostExpansion> {
        let (dx, du, t_len) = (self.q.nrows(), self.r.nrows(), self.target.nrows());
        check_xu(x, u, dx, du, Some(t_len))?;
        let mut e = CostExpansion::zeros(t_len, dx, du);
        for t in 0..t_len {
            let w = self.step_weight[t];
            let d = (x.row(t) - self.target.row(t)).transpose();
            let ut = u.row(t).transpose();
            let qd = &self.q * &d;
            let ru = &self.r * &ut;
            e.l[t] = w * 0.5 * (d.dot(&qd) + ut.dot(&ru));
            e.lx.set_row(t, &(qd * w).transpose());
            e.lu.set_row(t, &(ru * w).transpose());
            e.lxx[t] = &self.q * w;
            e.luu[t] = &self.r * w;
        }
        Ok(e)
    }
}

/// Parameters of the paper's reward term, defaults as in the paper (α = 0.001, β = 1, γ = 1e-6).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SmoothL1Params {
    /// Weight of the quadratic part.
    pub alpha: f64,
    /// Weight of the square-root (L1-like) part.
    pub beta: f64,
    /// Smoothing constant inside the square root.
    pub gamma: f64,
}

impl Default for SmoothL1Params {
    fn default() -> Self {
        Self {
            alpha: 1e-3,
            beta: 1.0,
            gamma: 1e-6,
        }
    }
}

/// The paper's cost α ½‖Δ‖² + β √(‖Δ‖² + γ) with Δ_i = w_i (x_{d_i} − x*_{t,i}) on chosen state
/// dimensions d against a target trajectory: the square root gives a sharp pull near the
/// target that a quadratic lacks, and γ keeps it differentiable there.
#[derive(Debug, Clone)]
pub struct SmoothL1Cost {
    dims: Vec<usize>,
    weights: DVector<f64>,
    target: DMatrix<f64>,
    step_weight: DVector<f64>,
    params: SmoothL1Params,
    dim_x: usize,
    dim_u: usize,
}

impl SmoothL1Cost {
    /// `target` is T×|dims|; `weights` has one entry per chosen dimension; `step_weight`
    /// (length T) scales each step.
    pub fn new(
        dim_x: usize,
        dim_u: usize,
        dims: Vec<usize>,
        weights: DVector<f64>,
        target: DMatrix<f64>,
        step_weight: DVector<f64>,
        params: SmoothL1Params,
    ) -> Result<Self> {
        if dims.is_empty() {
            return Err(dim_err("smooth-L1 dimensions", ">= 1", 0));
        }
        if let Some(&d) = dims.iter().find(|&&d| d >= dim_x) {
            return Err(dim_err(
                "smooth-L1 dimension index",
                format!("< {dim_x}"),
                d,
            ));
        }
        if weights.len() != dims.len() || target.ncols() != dims.len() {
            return Err(dim_err(
                "smooth-L1 weights/target",
                dims.len(),
                format!("{} / {}", weights.len(), target.ncols()),
            ));
        }
        if step_weight.len() != target.nrows() {
            return Err(dim_err(
                "smooth-L1 step weights",
                target.nrows(),
                step_weight.len(),
            ));
        }
        if params.gamma.is_nan() || params.gamma <= 0.0 || params.alpha < 0.0 || params.beta < 0.0 {
            return Err(PilqrError::InvalidParameter(format!(
                "smooth-L1 needs γ > 0, α, β >= 0: {params:?}"
            )));
        }
        if !all_finite_m(&target)
            || !weights
                .iter()
                .chain(step_weight.iter())
                .all(|v| v.is_finite())
        {
            return Err(PilqrError::NonFinite("smooth-L1 parameters".into()));
        }
        Ok(Self {
            dims,
            weights,
            target,
            step_weight,
            params,
            dim_x,
            dim_u,
        })
    }
}

impl Cost for SmoothL1Cost {
    fn eval(&self, x: &DMatrix<f64>, u: &DMatrix<f64>) -> Result<CostExpansion> {
        let t_len = self.target.nrows();
        check_xu(x, u, self.dim_x, self.dim_u, Some(t_len))?;
        let SmoothL1Params { alpha, beta, gamma } = self.params;
        let m = self.dims.len();
        let mut e = CostExpansion::zeros(t_len, self.dim_x, self.dim_u);
        for t in 0..t_len {
            let s_w = self.step_weight[t];
            let delta: Vec<f64> = (0..m)
                .map(|i| self.weights[i] * (x[(t, self.dims[i])] - self.target[(t, i)]))
                .collect();
            let sq: f64 = delta.iter().map(|d| d * d).sum();
            let root = (sq + gamma).sqrt();
            e.l[t] = s_w * (0.5 * alpha * sq + beta * root);
            for i in 0..m {
                let wi = self.weights[i];
                e.lx[(t, self.dims[i])] += s_w * wi * delta[i] * (alpha + beta / root);
                for j in 0..m {
                    let wj = self.weights[j];
                    let diag = if i == j { alpha + beta / root } else { 0.0 };
                    let h = diag - beta * delta[i] * delta[j] / (root * root * root);
                    e.lxx[t][(self.dims[i], self.dims[j])] += s_w * wi * wj * h;
                }
            }
        }
        Ok(e)
    }
}

/// A constant `inside` cost whenever the chosen state dimensions lie within `radius` of a
/// centre, `outside` otherwise (GPS's `CostBinaryRegion`). Its derivatives are zero, so only
/// sample-based updates (PI²) can see it: the test case for PILQR's residual step.
#[derive(Debug, Clone)]
pub struct RegionCost {
    dims: Vec<usize>,
    centre: DVector<f64>,
    radius: f64,
    inside: f64,
    outside: f64,
    dim_x: usize,
    dim_u: usize,
}

impl RegionCost {
    /// A region of `radius` around `centre` on state dimensions `dims`.
    pub fn new(
        dim_x: usize,
        dim_u: usize,
        dims: Vec<usize>,
        centre: DVector<f64>,
        radius: f64,
        inside: f64,
        outside: f64,
    ) -> Result<Self> {
        if dims.is_empty() || centre.len() != dims.len() {
            return Err(dim_err("region centre", dims.len(), centre.len()));
        }
        if let Some(&d) = dims.iter().find(|&&d| d >= dim_x) {
            return Err(dim_err("region dimension index", format!("< {dim_x}"), d));
        }
        if radius.is_nan()
            || radius <= 0.0
            || !inside.is_finite()
            || !outside.is_finite()
            || !centre.iter().all(|v| v.is_finite())
        {
            return Err(PilqrError::InvalidParameter(
                "region cost needs radius > 0 and finite values".into(),
            ));
        }
        Ok(Self {
            dims,
            centre,
            radius,
            inside,
            outside,
            dim_x,
            dim_u,
        })
    }
}

impl Cost for RegionCost {
    fn eval(&self, x: &DMatrix<f64>, u: &DMatrix<f64>) -> Result<CostExpansion> {
        check_xu(x, u, self.dim_x, self.dim_u, None)?;
        let t_len = x.nrows();
        let mut e = CostExpansion::zeros(t_len, self.dim_x, self.dim_u);
        for t in 0..t_len {
            let d2: f64 = self
                .dims
                .iter()
                .zip(self.centre.iter())
                .map(|(&d, c)| (x[(t, d)] - c).powi(2))
                .sum();
            e.l[t] = if d2.sqrt() < self.radius {
                self.inside
            } else {
                self.outside
            };
        }
        Ok(e)
    }
}

/// A weighted sum of costs (shared terms, so the sum is cheap to clone).
#[derive(Clone)]
pub struct SumCost {
    terms: Vec<(f64, Arc<dyn Cost>)>,
    dim_x: usize,
    dim_u: usize,
}

impl SumCost {
    /// Σ_i w_i c_i over states of dimension `dim_x` and actions of dimension `dim_u`.
    pub fn new(dim_x: usize, dim_u: usize, terms: Vec<(f64, Arc<dyn Cost>)>) -> Result<Self> {
        if terms.iter().any(|(w, _)| !w.is_finite()) {
            return Err(PilqrError::NonFinite("cost weights".into()));
        }
        Ok(Self {
            terms,
            dim_x,
            dim_u,
        })
    }
}

impl Cost for SumCost {
    fn eval(&self, x: &DMatrix<f64>, u: &DMatrix<f64>) -> Result<CostExpansion> {
        check_xu(x, u, self.dim_x, self.dim_u, None)?;
        let mut total = CostExpansion::zeros(x.nrows(), self.dim_x, self.dim_u);
        for (w, c) in &self.terms {
            total.add_scaled(&c.eval(x, u)?, *w);
        }
        Ok(total)
    }
}

//! Time-varying linear-Gaussian controllers u_t = K_t x_t + k_t + L_t ε_t with ε_t ~ N(0, I)
//! and Σ_t = L_t L_tᵀ: the policy class PILQR optimises.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::error::{PilqrError, Result, dim_err};
use crate::linalg::{all_finite_m, all_finite_v, cholesky, symmetrize};

/// A time-varying linear-Gaussian controller over `T` steps.
///
/// The Cholesky factor and the precision are kept next to Σ_t because sampling, the KL bound
/// and the LQR backward pass each need one of them at every step. It serialises as a
/// [`ControllerData`] (K_t, k_t, Σ_t only) and deserialising goes through
/// [`LinearGaussianController::new`], so a stored controller with mismatched dimensions,
/// non-finite values or a covariance that is not positive definite is an error on load.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(into = "ControllerData", try_from = "ControllerData")]
pub struct LinearGaussianController {
    gain: Vec<DMatrix<f64>>,
    bias: Vec<DVector<f64>>,
    cov: Vec<DMatrix<f64>>,
    chol: Vec<DMatrix<f64>>,
    inv_cov: Vec<DMatrix<f64>>,
}

/// The stored form of a [`LinearGaussianController`]: per step t, `gain[t]` is K_t (dU×dX)
/// and `cov[t]` is Σ_t (dU×dU), both row-major, and `bias[t]` is k_t (dU).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerData {
    pub dim_x: usize,
    pub dim_u: usize,
    pub gain: Vec<Vec<f64>>,
    pub bias: Vec<Vec<f64>>,
    pub cov: Vec<Vec<f64>>,
}

impl From<LinearGaussianController> for ControllerData {
    fn from(c: LinearGaussianController) -> Self {
        let row_major = |m: &DMatrix<f64>| m.transpose().as_slice().to_vec();
        Self {
            dim_x: c.dim_x(),
            dim_u: c.dim_u(),
            gain: c.gain.iter().map(row_major).collect(),
            bias: c.bias.iter().map(|b| b.as_slice().to_vec()).collect(),
            cov: c.cov.iter().map(row_major).collect(),
        }
    }
}

impl TryFrom<ControllerData> for LinearGaussianController {
    type Error = PilqrError;

    /// Checks every length against `dim_x` and `dim_u`, then builds the controller with
    /// [`LinearGaussianController::new`] (finiteness, positive-definite Σ_t).
    fn try_from(d: ControllerData) -> Result<Self> {
        let (dx, du) = (d.dim_x, d.dim_u);
        let matrices = |what: &str, rows: &[Vec<f64>], r: usize, c: usize| {
            rows.iter()
                .enumerate()
                .map(|(t, v)| {
                    if v.len() == r * c {
                        Ok(DMatrix::from_row_slice(r, c, v))
                    } else {
                        Err(dim_err(format!("stored {what}_{t}"), r * c, v.len()))
                    }
                })
                .collect::<Result<Vec<_>>>()
        };
        let gain = matrices("K", &d.gain, du, dx)?;
        let cov = matrices("Σ", &d.cov, du, du)?;
        let bias = matrices("k", &d.bias, du, 1)?
            .into_iter()
            .map(|b| b.column(0).into_owned())
            .collect();
        Self::new(gain, bias, cov)
    }
}

impl LinearGaussianController {
    /// Builds a controller from K_t (dU×dX), k_t (dU) and Σ_t (dU×dU), checking shapes,
    /// finiteness and that every Σ_t is positive definite.
    pub fn new(
        gain: Vec<DMatrix<f64>>,
        bias: Vec<DVector<f64>>,
        cov: Vec<DMatrix<f64>>,
    ) -> Result<Self> {
        let t_len = gain.len();
        if t_len == 0 {
            return Err(dim_err("controller horizon", "at least 1 step", 0));
        }
        if bias.len() != t_len || cov.len() != t_len {
            return Err(dim_err(
                "controller horizon",
                t_len,
                format!("{} biases, {} covariances", bias.len(), cov.len()),
            ));
        }
        let (du, dx) = gain[0].shape();
        if du == 0 {
            return Err(dim_err("controller action dimension", "at least 1", 0));
        }
        let mut chol = Vec::with_capacity(t_len);
        let mut inv_cov = Vec::with_capacity(t_len);
        for t in 0..t_len {
            if gain[t].shape() != (du, dx) {
                return Err(dim_err(
                    format!("K_{t}"),
                    format!("{du}x{dx}"),
                    format!("{:?}", gain[t].shape()),
                ));
            }
            if bias[t].len() != du {
                return Err(dim_err(format!("k_{t}"), du, bias[t].len()));
            }
            if cov[t].shape() != (du, du) {
                return Err(dim_err(
                    format!("Σ_{t}"),
                    format!("{du}x{du}"),
                    format!("{:?}", cov[t].shape()),
                ));
            }
            if !all_finite_m(&gain[t]) || !all_finite_v(&bias[t]) || !all_finite_m(&cov[t]) {
                return Err(PilqrError::NonFinite(format!("controller step {t}")));
            }
            let c = cholesky(&cov[t]).ok_or_else(|| {
                PilqrError::NotPositiveDefinite(format!("controller covariance at step {t}"))
            })?;
            let mut inv = c.inverse();
            symmetrize(&mut inv);
            chol.push(c.l());
            inv_cov.push(inv);
        }
        Ok(Self {
            gain,
            bias,
            cov,
            chol,
            inv_cov,
        })
    }

    /// Number of time steps.
    pub fn horizon(&self) -> usize {
        self.gain.len()
    }
    /// State dimension dX.
    pub fn dim_x(&self) -> usize {
        self.gain[0].ncols()
    }
    /// Action dimension dU.
    pub fn dim_u(&self) -> usize {
        self.gain[0].nrows()
    }
    /// Feedback gain K_t.
    pub fn gain(&self, t: usize) -> &DMatrix<f64> {
        &self.gain[t]
    }
    /// Feed-forward term k_t.
    pub fn bias(&self, t: usize) -> &DVector<f64> {
        &self.bias[t]
    }
    /// Action covariance Σ_t.
    pub fn cov(&self, t: usize) -> &DMatrix<f64> {
        &self.cov[t]
    }
    /// Lower Cholesky factor L_t of Σ_t.
    pub fn chol(&self, t: usize) -> &DMatrix<f64> {
        &self.chol[t]
    }
    /// Precision Σ_t⁻¹.
    pub fn inv_cov(&self, t: usize) -> &DMatrix<f64> {
        &self.inv_cov[t]
    }

    /// The action at step `t` for state `x` and standard-normal `noise`: K x + k + L ε.
    pub fn act(&self, t: usize, x: &DVector<f64>, noise: &DVector<f64>) -> Result<DVector<f64>> {
        if t >= self.horizon() {
            return Err(dim_err("time step", format!("< {}", self.horizon()), t));
        }
        if x.len() != self.dim_x() {
            return Err(dim_err("state", self.dim_x(), x.len()));
        }
        if noise.len() != self.dim_u() {
            return Err(dim_err("noise", self.dim_u(), noise.len()));
        }
        if !all_finite_v(x) || !all_finite_v(noise) {
            return Err(PilqrError::NonFinite(format!("state or noise at step {t}")));
        }
        Ok(&self.gain[t] * x + &self.bias[t] + &self.chol[t] * noise)
    }

    /// Per-step KL(self ‖ prev) of the action distributions, averaged over the state
    /// distribution N(state_mean_t, state_cov_t) (normally the one this controller induces):
    /// E_x KL(N(K x + k, Σ) ‖ N(K̄ x + k̄, Σ̄)). This is the quantity the LQR step bounds.
    pub fn kl_divergence(
        &self,
        prev: &Self,
        state_mean: &[DVector<f64>],
        state_cov: &[DMatrix<f64>],
    ) -> Result<Vec<f64>> {
        let t_len = self.horizon();
        if prev.horizon() != t_len || state_mean.len() != t_len || state_cov.len() != t_len {
            return Err(dim_err(
                "KL horizon",
                t_len,
                format!(
                    "{} / {} / {}",
                    prev.horizon(),
                    state_mean.len(),
                    state_cov.len()
                ),
            ));
        }
        if prev.dim_x() != self.dim_x() || prev.dim_u() != self.dim_u() {
            return Err(dim_err(
                "KL controller dimensions",
                format!("{}x{}", self.dim_u(), self.dim_x()),
                format!("{}x{}", prev.dim_u(), prev.dim_x()),
            ));
        }
        let du = self.dim_u() as f64;
        let mut out = Vec::with_capacity(t_len);
        for t in 0..t_len {
            if state_mean[t].len() != self.dim_x()
                || state_cov[t].shape() != (self.dim_x(), self.dim_x())
            {
                return Err(dim_err(
                    "KL state distribution",
                    self.dim_x(),
                    state_mean[t].len(),
                ));
            }
            let p = &prev.inv_cov[t];
            let dk_gain = &prev.gain[t] - &self.gain[t];
            let dk = &prev.bias[t] - &self.bias[t];
            let m = &dk_gain * &state_mean[t] + dk;
            let quad = (m.transpose() * p * &m)[(0, 0)];
            let tr_cov = (p * &self.cov[t]).trace();
            let tr_state = (p * (&dk_gain * &state_cov[t] * dk_gain.transpose())).trace();
            let logdet = |l: &DMatrix<f64>| 2.0 * l.diagonal().iter().map(|d| d.ln()).sum::<f64>();
            let kl = 0.5
                * (logdet(&prev.chol[t]) - logdet(&self.chol[t]) - du + tr_cov + quad + tr_state);
            out.push(kl.max(0.0));
        }
        Ok(out)
    }

    /// Initial controller from a mean action sequence (T×dU): no feedback, k_t = u_t,
    /// Σ_t = init_var·I. Useful when a demonstration gives the actions to start from.
    pub fn from_mean_actions(actions: &DMatrix<f64>, dim_x: usize, init_var: f64) -> Result<Self> {
        if !(init_var > 0.0 && init_var.is_finite()) {
            return Err(PilqrError::InvalidParameter(format!(
                "init_var must be > 0, got {init_var}"
            )));
        }
        let (t_len, du) = actions.shape();
        let gain = vec![DMatrix::zeros(du, dim_x); t_len];
        let bias = (0..t_len).map(|t| actions.row(t).transpose()).collect();
        let cov = vec![DMatrix::identity(du, du) * init_var; t_len];
        Self::new(gain, bias, cov)
    }

    /// GPS's `init_lqr`: the controller that LQR finds for a guessed double-integrator model
    /// (positions in the first dU state entries, velocities in the next dU) and a stiffness
    /// cost that holds `x0`; its covariance is the inverse action Hessian, so `init_var` sets
    /// the exploration noise.
    pub fn init_lqr(
        params: &InitLqrParams,
        x0: &DVector<f64>,
        dim_u: usize,
        horizon: usize,
    ) -> Result<Self> {
        let dx = x0.len();
        if dim_u == 0 || dx < 2 * dim_u {
            return Err(dim_err(
                "init_lqr state (positions + velocities)",
                format!(">= {}", 2 * dim_u),
                dx,
            ));
        }
        if horizon == 0 {
            return Err(dim_err("init_lqr horizon", ">= 1", 0));
        }
        if !all_finite_v(x0) {
            return Err(PilqrError::NonFinite("init_lqr x0".into()));
        }
        for (name, v) in [
            ("init_var", params.init_var),
            ("dt", params.dt),
            ("stiffness", params.stiffness),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(PilqrError::InvalidParameter(format!(
                    "init_lqr {name} must be > 0, got {v}"
                )));
            }
        }
        let gains = match &params.init_gains {
            Some(g) if g.len() != dim_u => return Err(dim_err("init_gains", dim_u, g.len())),
            Some(g) => g.clone(),
            None => vec![1.0; dim_u],
        };
        let acc = match &params.init_acc {
            Some(a) if a.len() != dim_u => return Err(dim_err("init_acc", dim_u, a.len())),
            Some(a) => a.clone(),
            None => vec![0.0; dim_u],
        };
        let dt = params.dt;
        let n = dx + dim_u;
        // Guessed dynamics: q' = q + dt q̇ + dt² g u, q̇' = q̇ + dt g u; other states unmodelled.
        let mut fd = DMatrix::<f64>::zeros(dx, n);
        let mut fc = DVector::<f64>::zeros(dx);
        for i in 0..dim_u {
            fd[(i, i)] = 1.0;
            fd[(i, dim_u + i)] = dt;
            fd[(i, dx + i)] = dt * dt * gains[i];
            fd[(dim_u + i, dim_u + i)] = 1.0;
            fd[(dim_u + i, dx + i)] = dt * gains[i];
            fc[i] = acc[i] * dt * dt;
            fc[dim_u + i] = acc[i] * dt;
        }
        let mut ltt = DMatrix::<f64>::zeros(n, n);
        for i in 0..dim_u {
            ltt[(i, i)] = params.stiffness;
            ltt[(dim_u + i, dim_u + i)] = params.stiffness * params.stiffness_vel;
            ltt[(dx + i, dx + i)] = 1.0;
        }
        ltt /= params.init_var;
        let mut xu0 = DVector::<f64>::zeros(n);
        xu0.rows_mut(0, dx).copy_from(x0);
        let lt = -(&ltt * xu0);

        let mut gain = vec![DMatrix::zeros(dim_u, dx); horizon];
        let mut bias = vec![DVector::zeros(dim_u); horizon];
        let mut cov = vec![DMatrix::zeros(dim_u, dim_u); horizon];
        let mut vxx = DMatrix::<f64>::zeros(dx, dx);
        let mut vx = DVector::<f64>::zeros(dx);
        for t in (0..horizon).rev() {
            let w = if t == horizon - 1 {
                params.final_weight
            } else {
                1.0
            };
            let mut qtt = &ltt * w + fd.transpose() * &vxx * &fd;
            symmetrize(&mut qtt);
            let qt = &lt * w + fd.transpose() * (&vx + &vxx * &fc);
            let quu = qtt.view((dx, dx), (dim_u, dim_u)).into_owned();
            let c = cholesky(&quu).ok_or_else(|| {
                PilqrError::NotPositiveDefinite(format!("init_lqr action Hessian at step {t}"))
            })?;
            let qux = qtt.view((dx, 0), (dim_u, dx)).into_owned();
            let qu = qt.rows(dx, dim_u).into_owned();
            gain[t] = -c.solve(&qux);
            bias[t] = -c.solve(&qu);
            let mut s = c.inverse();
            symmetrize(&mut s);
            cov[t] = s;
            let qxu = qtt.view((0, dx), (dx, dim_u));
            vxx = qtt.view((0, 0), (dx, dx)) + qxu * &gain[t];
            symmetrize(&mut vxx);
            vx = qt.rows(0, dx) + qxu * &bias[t];
        }
        Self::new(gain, bias, cov)
    }
}

/// Parameters of [`LinearGaussianController::init_lqr`], defaults as in GPS's `INIT_LG_LQR`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct InitLqrParams {
    /// Scale of the initial action covariance (the cost is divided by it).
    pub init_var: f64,
    /// Weight on holding the initial positions.
    pub stiffness: f64,
    /// Velocity weight relative to `stiffness`.
    pub stiffness_vel: f64,
    /// Multiplier of the cost at the last step.
    pub final_weight: f64,
    /// Time step of the guessed double-integrator model.
    pub dt: f64,
    /// Per-action acceleration offsets of the guessed model (zeros when absent).
    pub init_acc: Option<Vec<f64>>,
    /// Per-action gains of the guessed model (ones when absent).
    pub init_gains: Option<Vec<f64>>,
}

impl Default for InitLqrParams {
    fn default() -> Self {
        Self {
            init_var: 1.0,
            stiffness: 1.0,
            stiffness_vel: 0.5,
            final_weight: 1.0,
            dt: 0.05,
            init_acc: None,
            init_gains: None,
        }
    }
}

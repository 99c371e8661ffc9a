//! Trajectory optimisers sharing one interface: LQR under a per-step KL bound (GPS
//! `traj_opt_lqr_python.py` with `cons_per_step`), PI² (`traj_opt_pi2.py`) and PILQR, which
//! takes the LQR step and then a PI² step on the cost the quadratic model cannot explain
//! (`traj_opt_pilqr.py`).

use nalgebra::{DMatrix, DMatrixView, DVector};
use serde::{Deserialize, Serialize};

use crate::controller::LinearGaussianController;
use crate::dynamics::{InitialState, LinearDynamics};
use crate::error::{PilqrError, Result, dim_err};
use crate::linalg::{all_finite_m, all_finite_v, cholesky, logsumexp, symmetrize};
use crate::sample::SampleList;

/// What the LQR step needs: fitted dynamics, the initial-state distribution and the cost's
/// quadratic model l ≈ cc + cvᵀ y + ½ yᵀ Cm y in y = [x; u] (averaged over the samples).
#[derive(Debug, Clone)]
pub struct TrajInfo {
    pub dynamics: LinearDynamics,
    pub x0: InitialState,
    pub cc: Vec<f64>,
    pub cv: Vec<DVector<f64>>,
    pub cm: Vec<DMatrix<f64>>,
}

impl TrajInfo {
    fn check(&self, ctrl: &LinearGaussianController) -> Result<()> {
        let t_len = ctrl.horizon();
        let (dx, du) = (ctrl.dim_x(), ctrl.dim_u());
        if self.dynamics.horizon() != t_len
            || self.cc.len() != t_len
            || self.cv.len() != t_len
            || self.cm.len() != t_len
        {
            return Err(dim_err(
                "trajectory info horizon",
                t_len,
                self.dynamics.horizon(),
            ));
        }
        if self.dynamics.dim_x() != dx || self.dynamics.dim_u() != du || self.x0.mean.len() != dx {
            return Err(dim_err(
                "trajectory info dimensions",
                format!("dX={dx} dU={du}"),
                format!("dX={} dU={}", self.dynamics.dim_x(), self.dynamics.dim_u()),
            ));
        }
        Ok(())
    }
}

/// Per-step state means and covariances.
pub type StateMarginals = (Vec<DVector<f64>>, Vec<DMatrix<f64>>);

/// State marginals N(mean_t, cov_t) of a controller under the fitted dynamics.
pub fn forward(ctrl: &LinearGaussianController, info: &TrajInfo) -> Result<StateMarginals> {
    info.check(ctrl)?;
    let (t_len, dx, du) = (ctrl.horizon(), ctrl.dim_x(), ctrl.dim_u());
    let mut mu = Vec::with_capacity(t_len);
    let mut sig = Vec::with_capacity(t_len);
    let mut m = info.x0.mean.clone();
    let mut s = info.x0.cov.clone();
    for t in 0..t_len {
        mu.push(m.clone());
        sig.push(s.clone());
        if t + 1 < t_len {
            let f = info.dynamics.fm(t);
            let fx = f.columns(0, dx);
            let fu = f.columns(dx, du);
            let a = fx + fu * ctrl.gain(t);
            let u_mean = ctrl.gain(t) * &m + ctrl.bias(t);
            let next_m = fx * &m + fu * u_mean + info.dynamics.fv(t);
            let fu_l = fu * ctrl.chol(t);
            let mut next_s =
                &a * &s * a.transpose() + &fu_l * fu_l.transpose() + info.dynamics.dyn_cov(t);
            symmetrize(&mut next_s);
            m = next_m;
            s = next_s;
        }
    }
    Ok((mu, sig))
}

/// The quadratic cost model's prediction of every sample's per-step cost (N×T) when its
/// noise is replayed through the fitted dynamics under `ctrl` (GPS `approximated_cost`).
///
/// Each sample is replayed from its own first state, not from the fitted initial mean: the
/// residual c − ĉ is meant to hold only what the quadratic model and the linear dynamics
/// miss, and a replay from the mean would add the cost of the difference in starts, which
/// grows with the spread of the initial states and would make PI² weight samples and the
/// step-size rule judge the model by where they started rather than by what it explains.
pub fn approximated_cost(
    samples: &SampleList,
    ctrl: &LinearGaussianController,
    info: &TrajInfo,
) -> Result<DMatrix<f64>> {
    info.check(ctrl)?;
    let (t_len, dx, du) = (ctrl.horizon(), ctrl.dim_x(), ctrl.dim_u());
    if samples.horizon() != t_len || samples.dim_x() != dx || samples.dim_u() != du {
        return Err(dim_err(
            "samples for approximated cost",
            format!("T={t_len} dX={dx} dU={du}"),
            format!(
                "T={} dX={} dU={}",
                samples.horizon(),
                samples.dim_x(),
                samples.dim_u()
            ),
        ));
    }
    let mut out = DMatrix::zeros(samples.len(), t_len);
    let mut y = DVector::<f64>::zeros(dx + du);
    for (i, s) in samples.samples().iter().enumerate() {
        let mut x: DVector<f64> = s.x().row(0).transpose();
        for t in 0..t_len {
            let eps = s.noise().row(t).transpose();
            let u = ctrl.gain(t) * &x + ctrl.bias(t) + ctrl.chol(t) * eps;
            y.rows_mut(0, dx).copy_from(&x);
            y.rows_mut(dx, du).copy_from(&u);
            out[(i, t)] = info.cc[t] + 0.5 * y.dot(&(&info.cm[t] * &y)) + y.dot(&info.cv[t]);
            if t + 1 < t_len {
                x = info.dynamics.predict(t, &x, &u);
            }
        }
    }
    Ok(out)
}

/// Hyper-parameters of the KL-constrained LQR step (GPS `TRAJ_OPT_LQR` and the DGD constants).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LqrParams {
    /// First increment of η_t when the action Hessian is not positive definite.
    pub del0: f64,
    /// Lower end of the η bracket.
    pub min_eta: f64,
    /// Upper end of the η bracket; reaching it on a Cholesky failure is an error.
    pub max_eta: f64,
    /// Geometric bracketing iterations of the dual search.
    pub max_bracket_iterations: usize,
    /// Adam iterations on η when bracketing has not converged.
    pub max_adam_iterations: usize,
    /// Adam learning rate (on log η, so a relative step: 0.05 where GPS has 0.005 on η
    /// itself, see [`lqr_update`]), β1, β2, ε.
    pub adam_lr: f64,
    pub adam_beta1: f64,
    pub adam_beta2: f64,
    pub adam_eps: f64,
    /// Converged when |KL_t − ε_t| < tolerance · ε_t at every step.
    pub kl_tolerance: f64,
}

impl Default for LqrParams {
    fn default() -> Self {
        Self {
            del0: 1e-4,
            min_eta: 1e-8,
            max_eta: 1e16,
            max_bracket_iterations: 20,
            max_adam_iterations: 200,
            adam_lr: 0.05,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            kl_tolerance: 0.1,
        }
    }
}

/// LQR backward pass with per-step dual variables η_t against `prev`:
/// maximises −cost/η_t + log p̄(u|x) per step, i.e. A = Quu/η + Σ̄⁻¹, a = qu/η − Σ̄⁻¹k̄,
/// B = Qux/η − Σ̄⁻¹K̄; Σ = A⁻¹, k = −A⁻¹a, K = −A⁻¹B. A failed Cholesky of A at step t
/// raises η_t (δ from `del0`, doubling) and restarts the pass. Returns the controller and
/// the (possibly raised) η.
pub fn backward(
    prev: &LinearGaussianController,
    info: &TrajInfo,
    eta: &[f64],
    params: &LqrParams,
) -> Result<(LinearGaussianController, Vec<f64>)> {
    info.check(prev)?;
    let (t_len, dx, du) = (prev.horizon(), prev.dim_x(), prev.dim_u());
    if eta.len() != t_len {
        return Err(dim_err("η", t_len, eta.len()));
    }
    let mut eta = eta.to_vec();
    let mut ws = LqrWorkspace::new(t_len, dx, du);
    ws.backward(prev, info, &mut eta, params)?;
    Ok((ws.controller()?, eta))
}

/// Cholesky factor of the small symmetric matrix `a` into the lower triangle of `l`; `false`
/// when `a` has a non-finite entry or a pivot that is not a finite positive number (the
/// same acceptance as [`cholesky`]).
///
/// Hand-written because the dual search factorises a dU×dU matrix at every step of every
/// evaluation (up to 220 × T times per iteration) and nalgebra's `Cholesky::new` takes an
/// owned copy each time; this one works in a reused buffer. nalgebra factorising in place in a
/// reused buffer (`new_unchecked`, `unpack_dirty`, `solve_mut`) was tried: the same factor bit
/// for bit, but its generic loops cost 11 % more instructions in the backward pass (3 % of a
/// `bench pilqr` iteration, counted with callgrind).
fn small_cholesky(a: &DMatrix<f64>, l: &mut DMatrix<f64>) -> bool {
    let n = a.nrows();
    if !a.iter().all(|v| v.is_finite()) {
        return false;
    }
    l.fill(0.0);
    for j in 0..n {
        let mut d = a[(j, j)];
        for k in 0..j {
            d -= l[(j, k)] * l[(j, k)];
        }
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let d = d.sqrt();
        l[(j, j)] = d;
        for i in j + 1..n {
            let mut s = a[(i, j)];
            for k in 0..j {
                s -= l[(i, k)] * l[(j, k)];
            }
            l[(i, j)] = s / d;
        }
    }
    true
}

/// Overwrites the columns of `b` (column-major, n rows) by A⁻¹ b for A = L Lᵀ with `l` from
/// [`small_cholesky`].
fn small_chol_solve(l: &DMatrix<f64>, b: &mut [f64]) {
    let n = l.nrows();
    for col in b.chunks_exact_mut(n) {
        for i in 0..n {
            let mut s = col[i];
            for k in 0..i {
                s -= l[(i, k)] * col[k];
            }
            col[i] = s / l[(i, i)];
        }
        for i in (0..n).rev() {
            let mut s = col[i];
            for k in i + 1..n {
                s -= l[(k, i)] * col[k];
            }
            col[i] = s / l[(i, i)];
        }
    }
}

/// Everything one evaluation of the dual search produces, in buffers reused across
/// evaluations: the backward pass's controller terms, the factor of each step's action
/// Hessian, and the forward pass's state marginals.
///
/// The dual search runs up to 20 + 200 backward/forward/KL evaluations per iteration on
/// small matrices (dU×dU, (dX+dU)², T of each); building a [`LinearGaussianController`]
/// (with its own factorisations and checks) and allocating every temporary per step cost
/// more than the arithmetic at dX = 4, so the controller is built once, for the iterate the
/// search returns.
struct LqrWorkspace {
    gain: Vec<DMatrix<f64>>,
    bias: Vec<DVector<f64>>,
    cov: Vec<DMatrix<f64>>,
    /// log det Σ_t = −2 Σ log diag L_A for A = Σ_t⁻¹.
    logdet_cov: Vec<f64>,
    mu: Vec<DVector<f64>>,
    sig: Vec<DMatrix<f64>>,
    kl: Vec<f64>,
    // Scratch of the backward pass.
    qtt: DMatrix<f64>,
    qt: DVector<f64>,
    ftv: DMatrix<f64>,
    vxx: DMatrix<f64>,
    vx: DVector<f64>,
    a: DMatrix<f64>,
    l: DMatrix<f64>,
    k: DVector<f64>,
    big_k: DMatrix<f64>,
    quu_k: DMatrix<f64>,
    quu_kv: DVector<f64>,
    qxu_k: DMatrix<f64>,
    // Scratch of the forward pass and the KL.
    cl: DMatrix<f64>,
    ss: DMatrix<f64>,
    fu_s: DMatrix<f64>,
    xm: DVector<f64>,
    dk_gain: DMatrix<f64>,
    dk: DVector<f64>,
    pm: DVector<f64>,
    gs: DMatrix<f64>,
}

impl LqrWorkspace {
    fn new(t_len: usize, dx: usize, du: usize) -> Self {
        let n = dx + du;
        Self {
            gain: vec![DMatrix::zeros(du, dx); t_len],
            bias: vec![DVector::zeros(du); t_len],
            cov: vec![DMatrix::zeros(du, du); t_len],
            logdet_cov: vec![0.0; t_len],
            mu: vec![DVector::zeros(dx); t_len],
            sig: vec![DMatrix::zeros(dx, dx); t_len],
            kl: vec![0.0; t_len],
            qtt: DMatrix::zeros(n, n),
            qt: DVector::zeros(n),
            ftv: DMatrix::zeros(n, dx),
            vxx: DMatrix::zeros(dx, dx),
            vx: DVector::zeros(dx),
            a: DMatrix::zeros(du, du),
            l: DMatrix::zeros(du, du),
            k: DVector::zeros(du),
            big_k: DMatrix::zeros(du, dx),
            quu_k: DMatrix::zeros(du, dx),
            quu_kv: DVector::zeros(du),
            qxu_k: DMatrix::zeros(dx, dx),
            cl: DMatrix::zeros(dx, dx),
            ss: DMatrix::zeros(dx, dx),
            fu_s: DMatrix::zeros(dx, du),
            xm: DVector::zeros(du),
            dk_gain: DMatrix::zeros(du, dx),
            dk: DVector::zeros(du),
            pm: DVector::zeros(du),
            gs: DMatrix::zeros(du, dx),
        }
    }

    /// The backward pass of [`backward`] into the buffers; `eta` is raised in place where
    /// an action Hessian is not positive definite.
    fn backward(
        &mut self,
        prev: &LinearGaussianController,
        info: &TrajInfo,
        eta: &mut [f64],
        params: &LqrParams,
    ) -> Result<()> {
        let (t_len, dx, du) = (prev.horizon(), prev.dim_x(), prev.dim_u());
        let mut del = vec![params.del0; t_len];
        'restart: loop {
            self.vxx.fill(0.0);
            self.vx.fill(0.0);
            for t in (0..t_len).rev() {
                self.qtt.copy_from(&info.cm[t]);
                self.qt.copy_from(&info.cv[t]);
                if t + 1 < t_len {
                    let f = info.dynamics.fm(t);
                    if dx > 5 {
                        // Fᵀ as a strided view: one blocked product rather than `gemm_tr`'s
                        // dot per entry, which is slow at dX = 80. Only where nalgebra takes
                        // its blocked kernel (every dimension > 5): its small-size fallback
                        // assumes unit row stride, which the view does not have.
                        let ft =
                            DMatrixView::from_slice_with_strides(f.as_slice(), dx + du, dx, dx, 1);
                        self.ftv.gemm(1.0, &ft, &self.vxx, 0.0);
                    } else {
                        self.ftv.gemm_tr(1.0, f, &self.vxx, 0.0);
                    }
                    self.qtt.gemm(1.0, &self.ftv, f, 1.0);
                    self.qt.gemv_tr(1.0, f, &self.vx, 1.0);
                    self.qt.gemv(1.0, &self.ftv, info.dynamics.fv(t), 1.0);
                }
                symmetrize(&mut self.qtt);
                let inv_eta = 1.0 / eta[t];
                let ipc = prev.inv_cov(t);
                // A = Quu/η + Σ̄⁻¹ (symmetric since both terms are).
                self.a.copy_from(&self.qtt.view((dx, dx), (du, du)));
                self.a *= inv_eta;
                self.a += ipc;
                symmetrize(&mut self.a);
                if !small_cholesky(&self.a, &mut self.l) {
                    eta[t] += del[t];
                    del[t] *= 2.0;
                    if eta[t] >= params.max_eta {
                        return Err(PilqrError::NotPositiveDefinite(format!(
                            "LQR action Hessian at step {t} even for η = {:.3e} (check that dynamics and cost are well conditioned)",
                            eta[t]
                        )));
                    }
                    continue 'restart;
                }
                // k = −A⁻¹(qu/η − Σ̄⁻¹k̄), K = −A⁻¹(Qux/η − Σ̄⁻¹K̄).
                self.k.copy_from(&self.qt.rows(dx, du));
                self.k.gemv(1.0, ipc, prev.bias(t), -inv_eta);
                small_chol_solve(&self.l, self.k.as_mut_slice());
                self.big_k.copy_from(&self.qtt.view((dx, 0), (du, dx)));
                self.big_k.gemm(1.0, ipc, prev.gain(t), -inv_eta);
                small_chol_solve(&self.l, self.big_k.as_mut_slice());
                // Σ = A⁻¹.
                let s = &mut self.cov[t];
                s.fill_with_identity();
                small_chol_solve(&self.l, s.as_mut_slice());
                symmetrize(s);
                self.logdet_cov[t] = -2.0 * self.l.diagonal().iter().map(|v| v.ln()).sum::<f64>();
                let quu = self.qtt.view((dx, dx), (du, du));
                let qxu = self.qtt.view((0, dx), (dx, du));
                // Vxx = Qxx + KᵀQuuK + QxuK + (QxuK)ᵀ; Vx = qx + Kᵀqu + KᵀQuu k + Qxu k.
                self.quu_k.gemm(1.0, &quu, &self.big_k, 0.0);
                self.qxu_k.gemm(1.0, &qxu, &self.big_k, 0.0);
                self.vxx.copy_from(&self.qtt.view((0, 0), (dx, dx)));
                self.vxx.gemm_tr(1.0, &self.big_k, &self.quu_k, 1.0);
                for j in 0..dx {
                    for i in 0..dx {
                        self.vxx[(i, j)] += self.qxu_k[(i, j)] + self.qxu_k[(j, i)];
                    }
                }
                symmetrize(&mut self.vxx);
                self.quu_kv.gemv(1.0, &quu, &self.k, 0.0);
                self.quu_kv += self.qt.rows(dx, du);
                self.vx.copy_from(&self.qt.rows(0, dx));
                self.vx.gemv_tr(1.0, &self.big_k, &self.quu_kv, 1.0);
                self.vx.gemv(1.0, &qxu, &self.k, 1.0);
                if !all_finite_m(&self.big_k) || !all_finite_v(&self.k) || !all_finite_m(s) {
                    return Err(PilqrError::NonFinite(format!("controller step {t}")));
                }
                self.gain[t].copy_from(&self.big_k);
                self.bias[t].copy_from(&self.k);
            }
            return Ok(());
        }
    }
}

impl LqrWorkspace {
    /// State marginals of the controller in the buffers under the fitted dynamics (as
    /// [`forward`], with Fu Σ Fuᵀ for (Fu L)(Fu L)ᵀ).
    fn forward(&mut self, info: &TrajInfo) {
        let t_len = self.gain.len();
        let (du, dx) = self.gain[0].shape();
        self.mu[0].copy_from(&info.x0.mean);
        self.sig[0].copy_from(&info.x0.cov);
        for t in 0..t_len - 1 {
            let f = info.dynamics.fm(t);
            let fx = f.columns(0, dx);
            let fu = f.columns(dx, du);
            let (mu_now, mu_next) = self.mu.split_at_mut(t + 1);
            let (sig_now, sig_next) = self.sig.split_at_mut(t + 1);
            let (m, s) = (&mu_now[t], &sig_now[t]);
            let (next_m, next_s) = (&mut mu_next[0], &mut sig_next[0]);
            // A = Fx + Fu K.
            self.cl.copy_from(&fx);
            self.cl.gemm(1.0, &fu, &self.gain[t], 1.0);
            // E[u] = K m + k; m' = Fx m + Fu E[u] + f.
            self.xm.copy_from(&self.bias[t]);
            self.xm.gemv(1.0, &self.gain[t], m, 1.0);
            next_m.copy_from(info.dynamics.fv(t));
            next_m.gemv(1.0, &fx, m, 1.0);
            next_m.gemv(1.0, &fu, &self.xm, 1.0);
            // S' = A S Aᵀ + Fu Σ Fuᵀ + W.
            next_s.copy_from(info.dynamics.dyn_cov(t));
            self.ss.gemm(1.0, &self.cl, s, 0.0);
            if dx > 5 {
                // Aᵀ as a strided view: the blocked product for S A Aᵀ at dX = 80.
                let cl_t = DMatrixView::from_slice_with_strides(self.cl.as_slice(), dx, dx, dx, 1);
                next_s.gemm(1.0, &self.ss, &cl_t, 1.0);
            } else {
                for j in 0..dx {
                    for i in 0..dx {
                        let mut v = 0.0;
                        for k in 0..dx {
                            v += self.ss[(i, k)] * self.cl[(j, k)];
                        }
                        next_s[(i, j)] += v;
                    }
                }
            }
            self.fu_s.gemm(1.0, &fu, &self.cov[t], 0.0);
            for j in 0..dx {
                for i in 0..dx {
                    let mut v = 0.0;
                    for k in 0..du {
                        v += self.fu_s[(i, k)] * fu[(j, k)];
                    }
                    next_s[(i, j)] += v;
                }
            }
            symmetrize(next_s);
        }
    }

    /// Per-step KL to `prev` under the marginals in the buffers (as
    /// [`LinearGaussianController::kl_divergence`]); `prev_logdet[t]` = log det Σ̄_t.
    fn kl(&mut self, prev: &LinearGaussianController, prev_logdet: &[f64]) {
        let (du, dx) = self.gain[0].shape();
        for (t, prev_ld) in prev_logdet.iter().enumerate() {
            let p = prev.inv_cov(t);
            self.dk_gain.copy_from(prev.gain(t));
            self.dk_gain -= &self.gain[t];
            self.dk.copy_from(prev.bias(t));
            self.dk -= &self.bias[t];
            self.dk.gemv(1.0, &self.dk_gain, &self.mu[t], 1.0);
            self.pm.gemv(1.0, p, &self.dk, 0.0);
            let quad = self.dk.dot(&self.pm);
            // tr(P Σ) and tr(P G S Gᵀ) for G = K̄ − K.
            self.gs.gemm(1.0, &self.dk_gain, &self.sig[t], 0.0);
            let mut tr_cov = 0.0;
            let mut tr_state = 0.0;
            for j in 0..du {
                for i in 0..du {
                    let mut gsg = 0.0;
                    for k in 0..dx {
                        gsg += self.gs[(i, k)] * self.dk_gain[(j, k)];
                    }
                    tr_cov += p[(j, i)] * self.cov[t][(i, j)];
                    tr_state += p[(j, i)] * gsg;
                }
            }
            let kl = 0.5 * (prev_ld - self.logdet_cov[t] - du as f64 + tr_cov + quad + tr_state);
            self.kl[t] = kl.max(0.0);
        }
    }

    /// One evaluation of the dual search: backward pass (raising `eta` where needed), state
    /// marginals and per-step KL.
    fn evaluate(
        &mut self,
        prev: &LinearGaussianController,
        info: &TrajInfo,
        eta: &mut [f64],
        params: &LqrParams,
        prev_logdet: &[f64],
    ) -> Result<()> {
        self.backward(prev, info, eta, params)?;
        self.forward(info);
        self.kl(prev, prev_logdet);
        Ok(())
    }

    /// The controller in the buffers.
    fn controller(&self) -> Result<LinearGaussianController> {
        LinearGaussianController::new(self.gain.clone(), self.bias.clone(), self.cov.clone())
    }
}

/// Result of one trajectory-optimiser update.
#[derive(Debug, Clone)]
pub struct UpdateResult {
    /// The new controller.
    pub controller: LinearGaussianController,
    /// Per-step LQR dual variables (carried into the next iteration); empty for PI² alone.
    pub eta: Vec<f64>,
    /// Per-step KL of the LQR controller to the previous one; empty for PI² alone.
    pub kl_lqr: Vec<f64>,
    /// Per-step KL bound ε_t the LQR step aimed for; empty for PI² alone.
    pub kl_bound: Vec<f64>,
    /// Whether every |KL_t − ε_t| ended within tolerance.
    pub dual_converged: bool,
    /// Per-step PI² temperatures; empty for LQR alone.
    pub temperature: Vec<f64>,
}

/// How far one evaluation of the dual search is from meeting its bounds.
///
/// Step t is *met* when |KL_t − ε_t| < tolerance · ε_t, or when its η is at `min_eta` and
/// KL_t < ε_t: the bound is then inactive, since even the least constrained step stays that
/// close to the previous controller. An iterate is ranked by the summed relative miss beyond
/// the tolerance over all steps, then by how many steps exceed their bound (infeasible).
/// The miss comes first because an iterate that undershoots every bound (η = 1 on the point
/// mass: KL a fifth of the bound) is feasible but barely moves the controller.
#[derive(Debug, Clone, Copy, PartialEq)]
struct DualScore {
    infeasible: usize,
    excess: f64,
}

impl DualScore {
    fn better_than(&self, other: &Self) -> bool {
        (self.excess, self.infeasible) < (other.excess, other.infeasible)
    }
    fn all_met(&self) -> bool {
        self.infeasible == 0 && self.excess == 0.0
    }
}

fn step_met(kl: f64, eps: f64, eta: f64, params: &LqrParams) -> bool {
    (kl - eps).abs() < params.kl_tolerance * eps || (eta <= params.min_eta && kl < eps)
}

fn dual_score(kl: &[f64], kl_bound: &[f64], eta: &[f64], params: &LqrParams) -> DualScore {
    let mut score = DualScore {
        infeasible: 0,
        excess: 0.0,
    };
    for ((&k, &e), &n) in kl.iter().zip(kl_bound).zip(eta) {
        if step_met(k, e, n, params) {
            continue;
        }
        if k > e * (1.0 + params.kl_tolerance) {
            score.infeasible += 1;
        }
        score.excess += ((k - e).abs() / e - params.kl_tolerance).max(0.0);
    }
    score
}

/// The KL-constrained LQR step: dual search on η_t so that KL_t ≈ ε_t at every step, first by
/// geometric bracketing, then by Adam if bracketing has not converged.
///
/// Three deviations from GPS's rule (REFERENCES.md §4), because GPS's Adam adds steps of
/// `adam_lr` = 0.005 to η, which assumes η of order 1: on the point mass the bracketed η are
/// ~1e-4, so one Adam step moved every η 20× and the last iterate missed most bounds.
/// - Adam works on log η (with the relative violation (KL − ε)/ε as its gradient), so its
///   step is a relative change of about `adam_lr` whatever the scale of η. It covers the
///   last step too, which GPS leaves to the bracketing alone.
/// - Steps whose bound is met (see [`DualScore`]) are frozen: neither bracketing nor Adam
///   moves them while they stay met, so converged steps are not dragged along by the others.
///   A bracket that has closed on a stale end (the coupling through the backward and
///   forward passes moves every step's KL when other η change) is reopened 10× wider, and
///   a step whose bound stays above its KL descends onto `min_eta` itself.
/// - When neither phase meets every bound, the best evaluated iterate is returned (smallest
///   summed miss, then fewest infeasible steps), not the last.
pub fn lqr_update(
    prev: &LinearGaussianController,
    info: &TrajInfo,
    eta0: &[f64],
    kl_bound: &[f64],
    params: &LqrParams,
) -> Result<UpdateResult> {
    let t_len = prev.horizon();
    if kl_bound.len() != t_len {
        return Err(dim_err("KL bound", t_len, kl_bound.len()));
    }
    info.check(prev)?;
    if eta0.len() != t_len {
        return Err(dim_err("η", t_len, eta0.len()));
    }
    let mut ws = LqrWorkspace::new(t_len, prev.dim_x(), prev.dim_u());
    let prev_logdet: Vec<f64> = (0..t_len)
        .map(|t| 2.0 * prev.chol(t).diagonal().iter().map(|d| d.ln()).sum::<f64>())
        .collect();
    let mut eta: Vec<f64> = eta0
        .iter()
        .map(|e| e.clamp(params.min_eta, params.max_eta))
        .collect();
    let mut lo = vec![params.min_eta; t_len];
    let mut hi = vec![params.max_eta; t_len];
    let finish = |ws: &LqrWorkspace, used_eta: Vec<f64>, dual_converged: bool| {
        Ok(UpdateResult {
            controller: ws.controller()?,
            eta: used_eta,
            kl_lqr: ws.kl.clone(),
            kl_bound: kl_bound.to_vec(),
            dual_converged,
            temperature: Vec::new(),
        })
    };
    let mut best: Option<(DualScore, Vec<f64>)> = None;
    // Records the iterate in `ws` (evaluated with `eta`); true when every bound is met.
    let mut record = |ws: &LqrWorkspace, eta: &[f64]| {
        let score = dual_score(&ws.kl, kl_bound, eta, params);
        if best.as_ref().is_none_or(|(b, _)| score.better_than(b)) {
            best = Some((score, eta.to_vec()));
        }
        score.all_met()
    };
    for _ in 0..params.max_bracket_iterations {
        ws.evaluate(prev, info, &mut eta, params, &prev_logdet)?;
        if record(&ws, &eta) {
            return finish(&ws, eta, true);
        }
        let kl = &ws.kl;
        for t in 0..t_len {
            if step_met(kl[t], kl_bound[t], eta[t], params) {
                continue;
            }
            if kl[t] < kl_bound[t] {
                // η too big: the step stays too close to the previous controller.
                hi[t] = eta[t];
                if lo[t] >= 0.99 * hi[t] {
                    lo[t] = (0.1 * lo[t]).max(params.min_eta);
                }
                eta[t] = if lo[t] <= params.min_eta {
                    (0.1 * hi[t]).max(params.min_eta)
                } else {
                    (lo[t] * hi[t]).sqrt().max(0.1 * hi[t])
                };
            } else {
                lo[t] = eta[t];
                if hi[t] <= 1.01 * lo[t] {
                    hi[t] = (10.0 * hi[t]).min(params.max_eta);
                }
                eta[t] = (lo[t] * hi[t]).sqrt().min(10.0 * lo[t]);
            }
        }
    }
    // Adam on log η_t for the steps whose bound is not met.
    let mut m = vec![0.0; t_len];
    let mut v = vec![0.0; t_len];
    let mut moves = vec![0i32; t_len];
    for _ in 0..params.max_adam_iterations {
        ws.evaluate(prev, info, &mut eta, params, &prev_logdet)?;
        if record(&ws, &eta) {
            return finish(&ws, eta, true);
        }
        let kl = &ws.kl;
        for t in 0..t_len {
            if step_met(kl[t], kl_bound[t], eta[t], params) {
                continue;
            }
            moves[t] += 1;
            let con = (kl[t] - kl_bound[t]) / kl_bound[t];
            m[t] = params.adam_beta1 * m[t] + (1.0 - params.adam_beta1) * con;
            v[t] = params.adam_beta2 * v[t] + (1.0 - params.adam_beta2) * con * con;
            let b1c = 1.0 - params.adam_beta1.powi(moves[t]);
            let b2c = 1.0 - params.adam_beta2.powi(moves[t]);
            let step = params.adam_lr * (m[t] / b1c) / ((v[t] / b2c).sqrt() + params.adam_eps);
            eta[t] = (eta[t] * step.exp()).clamp(params.min_eta, params.max_eta);
        }
    }
    let mut used_eta = match best {
        Some((_, e)) => e,
        None => eta,
    };
    ws.evaluate(prev, info, &mut used_eta, params, &prev_logdet)?;
    finish(&ws, used_eta, false)
}

/// Hyper-parameters of the PI² step (GPS `TRAJ_OPT_PI2`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Pi2Params {
    /// KL bound between the sample weights and uniform weights, which sets the temperature.
    pub kl_threshold: f64,
    /// The new covariance is Σ_old · (tr(Σ_old⁻¹ Σ_w)/dU)^(1/damping): > 1 slows the shrinking
    /// of exploration noise. 0 disables damping (plain weighted covariance).
    pub covariance_damping: f64,
    /// Lower bound of the temperature.
    pub min_temperature: f64,
    /// First temperature increment when the new covariance is not positive definite.
    pub del0: f64,
}

impl Default for Pi2Params {
    fn default() -> Self {
        Self {
            kl_threshold: 1.0,
            covariance_damping: 2.0,
            min_temperature: 0.001,
            del0: 1e-4,
        }
    }
}

/// Cost-to-go S_{n,t} = Σ_{t' ≥ t} c_{n,t'}.
fn cost_to_go(costs: &DMatrix<f64>) -> DMatrix<f64> {
    let (n, t_len) = costs.shape();
    let mut s = DMatrix::zeros(n, t_len);
    for i in 0..n {
        let mut acc = 0.0;
        for t in (0..t_len).rev() {
            acc += costs[(i, t)];
            s[(i, t)] = acc;
        }
    }
    s
}

/// Temperature η ≥ min that minimises the REPS dual g(η) = η ε + max(−S) + η log mean exp((−S −
/// max)/η). g is convex in η with g′ increasing, so bisection on g′ in log η finds the same
/// minimiser GPS gets from L-BFGS-B, without a tolerance set by a generic optimiser.
pub fn pi2_temperature(costs_to_go: &[f64], kl_threshold: f64, min_temperature: f64) -> f64 {
    let z_max = costs_to_go
        .iter()
        .map(|s| -s)
        .fold(f64::NEG_INFINITY, f64::max);
    let z: Vec<f64> = costs_to_go.iter().map(|s| -s - z_max).collect();
    let n = z.len() as f64;
    let grad = |eta: f64| {
        let lse = logsumexp(z.iter().map(|v| v / eta));
        let weighted: f64 = z.iter().map(|v| (v / eta - lse).exp() * v).sum();
        kl_threshold + lse - n.ln() - weighted / eta
    };
    if grad(min_temperature) >= 0.0 || z.iter().all(|v| *v == 0.0) {
        return min_temperature;
    }
    let mut hi = min_temperature.max(10.0);
    let mut guard = 0;
    while grad(hi) < 0.0 && guard < 200 {
        hi *= 2.0;
        guard += 1;
    }
    let (mut lo_l, mut hi_l) = (min_temperature.ln(), hi.ln());
    for _ in 0..100 {
        let mid = 0.5 * (lo_l + hi_l);
        if grad(mid.exp()) < 0.0 {
            lo_l = mid;
        } else {
            hi_l = mid;
        }
    }
    (0.5 * (lo_l + hi_l)).exp()
}

/// PI² on the feed-forward terms: per step, soft-max weights exp(−S/η_t) over the samples'
/// feed-forward actions give the new mean; the weighted covariance, damped towards the old
/// one, the new covariance. Feedback gains are kept. A covariance that is not positive
/// definite (all weight on one sample) raises η_t (δ from `del0`, doubling) until it is.
///
/// `ffw[t]` is N×dU; `weight_costs` (N×T) weights the samples; temperatures are given per
/// step.
fn pi2_feedforward(
    ffw: &[DMatrix<f64>],
    weight_costs: &DMatrix<f64>,
    temperature: &[f64],
    old: &LinearGaussianController,
    params: &Pi2Params,
) -> Result<Pi2Step> {
    let t_len = old.horizon();
    let du = old.dim_u();
    let s = cost_to_go(weight_costs);
    let n = s.nrows();
    let mut means = Vec::with_capacity(t_len);
    let mut covs = Vec::with_capacity(t_len);
    let mut temps = temperature.to_vec();
    for t in 0..t_len {
        let mut del = params.del0;
        loop {
            let eta = temps[t];
            let z: Vec<f64> = (0..n).map(|i| -s[(i, t)]).collect();
            let zmax = z.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let e: Vec<f64> = z.iter().map(|v| ((v - zmax) / eta).exp()).collect();
            let tot: f64 = e.iter().sum();
            let p: Vec<f64> = e.iter().map(|v| v / tot).collect();
            let mut mean = DVector::<f64>::zeros(du);
            for (i, pi) in p.iter().enumerate() {
                mean.axpy(*pi, &ffw[t].row(i).transpose(), 1.0);
            }
            let mut cov = DMatrix::<f64>::zeros(du, du);
            for (i, pi) in p.iter().enumerate() {
                let d = ffw[t].row(i).transpose() - &mean;
                cov.ger(*pi, &d, &d, 1.0);
            }
            if params.covariance_damping > 0.0 {
                let mult = (old.inv_cov(t) * &cov).trace() / du as f64;
                cov = old.cov(t) * mult.powf(1.0 / params.covariance_damping);
            }
            symmetrize(&mut cov);
            let ok =
                cholesky(&cov).is_some_and(|c| c.l_dirty().diagonal().iter().all(|d| *d > 1e-150));
            if ok && mean.iter().all(|v| v.is_finite()) {
                means.push(mean);
                covs.push(cov);
                break;
            }
            temps[t] += del;
            del *= 2.0;
            if temps[t] >= 1e16 {
                return Err(PilqrError::NotPositiveDefinite(format!(
                    "PI² covariance at step {t}"
                )));
            }
        }
    }
    Ok(Pi2Step { means, covs, temps })
}

/// New feed-forward terms, covariances and the temperatures finally used.
struct Pi2Step {
    means: Vec<DVector<f64>>,
    covs: Vec<DMatrix<f64>>,
    temps: Vec<f64>,
}

/// Per-step PI² temperatures from the cost-to-go of `costs` (N×T).
pub fn pi2_temperatures(costs: &DMatrix<f64>, params: &Pi2Params) -> Vec<f64> {
    let s = cost_to_go(costs);
    (0..s.ncols())
        .map(|t| {
            pi2_temperature(
                &s.column(t).iter().copied().collect::<Vec<_>>(),
                params.kl_threshold,
                params.min_temperature,
            )
        })
        .collect()
}

/// PI² alone (GPS `AlgorithmTrajOptPI2`): the samples' own feed-forward actions u − K x,
/// weighted by their true cost.
pub fn pi2_update(
    prev: &LinearGaussianController,
    samples: &SampleList,
    costs: &DMatrix<f64>,
    params: &Pi2Params,
) -> Result<UpdateResult> {
    check_samples(prev, samples, costs)?;
    let ffw: Vec<DMatrix<f64>> = (0..prev.horizon())
        .map(|t| {
            let mut m = DMatrix::zeros(samples.len(), prev.dim_u());
            for (i, s) in samples.samples().iter().enumerate() {
                let u = s.u().row(t).transpose() - prev.gain(t) * s.x().row(t).transpose();
                m.set_row(i, &u.transpose());
            }
            m
        })
        .collect();
    let temps = pi2_temperatures(costs, params);
    let step = pi2_feedforward(&ffw, costs, &temps, prev, params)?;
    let gain = (0..prev.horizon()).map(|t| prev.gain(t).clone()).collect();
    Ok(UpdateResult {
        controller: LinearGaussianController::new(gain, step.means, step.covs)?,
        eta: Vec::new(),
        kl_lqr: Vec::new(),
        kl_bound: Vec::new(),
        dual_converged: true,
        temperature: step.temps,
    })
}

fn check_samples(
    prev: &LinearGaussianController,
    samples: &SampleList,
    costs: &DMatrix<f64>,
) -> Result<()> {
    if samples.horizon() != prev.horizon()
        || samples.dim_x() != prev.dim_x()
        || samples.dim_u() != prev.dim_u()
    {
        return Err(dim_err(
            "samples vs controller (T, dX, dU)",
            format!("{:?}", (prev.horizon(), prev.dim_x(), prev.dim_u())),
            format!(
                "{:?}",
                (samples.horizon(), samples.dim_x(), samples.dim_u())
            ),
        ));
    }
    if costs.shape() != (samples.len(), samples.horizon()) {
        return Err(dim_err(
            "sample costs",
            format!("{}x{}", samples.len(), samples.horizon()),
            format!("{:?}", costs.shape()),
        ));
    }
    if !costs.iter().all(|c| c.is_finite()) {
        return Err(PilqrError::NonFinite("sample costs".into()));
    }
    Ok(())
}

/// PILQR: the KL-constrained LQR step, then PI² on the residual cost c − ĉ, where ĉ is the
/// quadratic model's cost of each sample's noise replayed from its own start under the
/// previous controller ([`approximated_cost`]).
/// The PI² samples are the LQR controller's feed-forward actions k + L ε with each sample's ε
/// (`use_lqr_actions`), the temperature comes from the full cost, and K stays K_LQR.
pub fn pilqr_update(
    input: &UpdateInput<'_>,
    lqr: &LqrParams,
    pi2: &Pi2Params,
) -> Result<UpdateResult> {
    let UpdateInput {
        prev,
        samples,
        costs,
        eta,
        kl_bound,
        ..
    } = *input;
    let info = require_model(input)?;
    check_samples(prev, samples, costs)?;
    let lqr_res = lqr_update(prev, info, eta, kl_bound, lqr)?;
    let c_approx = approximated_cost(samples, prev, info)?;
    let residual = costs - c_approx;
    let temps = pi2_temperatures(costs, pi2);
    let ctrl = &lqr_res.controller;
    let ffw: Vec<DMatrix<f64>> = (0..ctrl.horizon())
        .map(|t| {
            let mut m = DMatrix::zeros(samples.len(), ctrl.dim_u());
            for (i, s) in samples.samples().iter().enumerate() {
                let u = ctrl.bias(t) + ctrl.chol(t) * s.noise().row(t).transpose();
                m.set_row(i, &u.transpose());
            }
            m
        })
        .collect();
    let step = pi2_feedforward(&ffw, &residual, &temps, ctrl, pi2)?;
    let gain = (0..ctrl.horizon()).map(|t| ctrl.gain(t).clone()).collect();
    Ok(UpdateResult {
        controller: LinearGaussianController::new(gain, step.means, step.covs)?,
        temperature: step.temps,
        ..lqr_res
    })
}

/// Everything an optimiser may use for one update.
#[derive(Clone, Copy)]
pub struct UpdateInput<'a> {
    /// The controller that drew the samples.
    pub prev: &'a LinearGaussianController,
    /// This iteration's samples.
    pub samples: &'a SampleList,
    /// Their true per-step costs (N×T).
    pub costs: &'a DMatrix<f64>,
    /// Fitted dynamics and cost model; `None` for model-free PI².
    pub info: Option<&'a TrajInfo>,
    /// Dual variables carried from the previous iteration.
    pub eta: &'a [f64],
    /// Per-step KL bound ε_t = kl_step_t · step_mult_t.
    pub kl_bound: &'a [f64],
}

/// The common interface of the trajectory optimisers.
pub trait TrajOptimizer: Send + Sync {
    /// Whether the optimiser needs fitted dynamics in [`UpdateInput::info`].
    fn needs_model(&self) -> bool;
    /// One update of the controller.
    fn update(&self, input: &UpdateInput<'_>) -> Result<UpdateResult>;
}

fn require_model<'a>(input: &UpdateInput<'a>) -> Result<&'a TrajInfo> {
    input
        .info
        .ok_or_else(|| PilqrError::InvalidParameter("this optimiser needs fitted dynamics".into()))
}

/// LQR under a per-step KL bound.
#[derive(Debug, Clone, Default)]
pub struct LqrKl(pub LqrParams);

impl TrajOptimizer for LqrKl {
    fn needs_model(&self) -> bool {
        true
    }
    fn update(&self, input: &UpdateInput<'_>) -> Result<UpdateResult> {
        check_samples(input.prev, input.samples, input.costs)?;
        lqr_update(
            input.prev,
            require_model(input)?,
            input.eta,
            input.kl_bound,
            &self.0,
        )
    }
}

/// Model-free PI².
#[derive(Debug, Clone, Default)]
pub struct Pi2(pub Pi2Params);

impl TrajOptimizer for Pi2 {
    fn needs_model(&self) -> bool {
        false
    }
    fn update(&self, input: &UpdateInput<'_>) -> Result<UpdateResult> {
        pi2_update(input.prev, input.samples, input.costs, &self.0)
    }
}

/// LQR step followed by PI² on the residual cost.
#[derive(Debug, Clone, Default)]
pub struct Pilqr {
    pub lqr: LqrParams,
    pub pi2: Pi2Params,
}

impl TrajOptimizer for Pilqr {
    fn needs_model(&self) -> bool {
        true
    }
    fn update(&self, input: &UpdateInput<'_>) -> Result<UpdateResult> {
        pilqr_update(input, &self.lqr, &self.pi2)
    }
}

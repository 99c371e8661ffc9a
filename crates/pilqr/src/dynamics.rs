//! Time-varying linear-Gaussian dynamics x_{t+1} = F_t [x_t; u_t] + f_t + w_t, fitted per step
//! by regression, optionally with a GMM prior pooled over all steps and iterations
//! (GPS `dynamics_lr_prior.py`, `dynamics_prior_gmm.py`).

use nalgebra::{DMatrix, DVector};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{PilqrError, Result, dim_err};
use crate::gmm::{Gmm, NiwPrior};
use crate::linalg::{all_finite_m, all_finite_v, cholesky, symmetrize};
use crate::sample::SampleList;

/// Fitted dynamics, one entry per step; the last step has no successor and stays zero.
#[derive(Debug, Clone)]
pub struct LinearDynamics {
    fm: Vec<DMatrix<f64>>,
    fv: Vec<DVector<f64>>,
    dyn_cov: Vec<DMatrix<f64>>,
}

impl LinearDynamics {
    /// Dynamics from F_t (dX×(dX+dU)), f_t and the noise covariance per step, checked.
    pub fn new(
        fm: Vec<DMatrix<f64>>,
        fv: Vec<DVector<f64>>,
        dyn_cov: Vec<DMatrix<f64>>,
    ) -> Result<Self> {
        let t_len = fm.len();
        if t_len == 0 || fv.len() != t_len || dyn_cov.len() != t_len {
            return Err(dim_err(
                "dynamics horizon",
                t_len.max(1),
                format!("{} / {}", fv.len(), dyn_cov.len()),
            ));
        }
        let (dx, n) = fm[0].shape();
        if n <= dx {
            return Err(dim_err("dynamics F columns", format!("> {dx}"), n));
        }
        for t in 0..t_len {
            if fm[t].shape() != (dx, n) || fv[t].len() != dx || dyn_cov[t].shape() != (dx, dx) {
                return Err(dim_err(
                    format!("dynamics step {t}"),
                    format!("{dx}x{n}"),
                    format!("{:?}", fm[t].shape()),
                ));
            }
            if !all_finite_m(&fm[t]) || !all_finite_v(&fv[t]) || !all_finite_m(&dyn_cov[t]) {
                return Err(PilqrError::NonFinite(format!("dynamics step {t}")));
            }
        }
        Ok(Self { fm, fv, dyn_cov })
    }
    /// F_t = [F_x F_u].
    pub fn fm(&self, t: usize) -> &DMatrix<f64> {
        &self.fm[t]
    }
    /// f_t.
    pub fn fv(&self, t: usize) -> &DVector<f64> {
        &self.fv[t]
    }
    /// Covariance of w_t.
    pub fn dyn_cov(&self, t: usize) -> &DMatrix<f64> {
        &self.dyn_cov[t]
    }
    /// Number of steps T.
    pub fn horizon(&self) -> usize {
        self.fm.len()
    }
    /// State dimension.
    pub fn dim_x(&self) -> usize {
        self.fm[0].nrows()
    }
    /// Action dimension.
    pub fn dim_u(&self) -> usize {
        self.fm[0].ncols() - self.fm[0].nrows()
    }
    /// Predicted next state.
    pub fn predict(&self, t: usize, x: &DVector<f64>, u: &DVector<f64>) -> DVector<f64> {
        let dx = self.dim_x();
        self.fm[t].columns(0, dx) * x + self.fm[t].columns(dx, self.dim_u()) * u + &self.fv[t]
    }
}

/// Gaussian initial-state distribution.
#[derive(Debug, Clone)]
pub struct InitialState {
    pub mean: DVector<f64>,
    pub cov: DMatrix<f64>,
}

/// Hyper-parameters of the GMM prior (GPS `DYN_PRIOR_GMM`, with the PILQR experiments' values).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct GmmPriorParams {
    /// Upper bound on the number of clusters.
    pub max_clusters: usize,
    /// Points per cluster that decide how many clusters the data supports.
    pub min_samples_per_cluster: usize,
    /// Trajectories kept across iterations for the GMM.
    pub max_samples: usize,
    /// Multiplier of the prior's pseudo-counts.
    pub strength: f64,
    /// EM iterations per update.
    pub max_em_iterations: usize,
}

impl Default for GmmPriorParams {
    fn default() -> Self {
        Self {
            max_clusters: 20,
            min_samples_per_cluster: 40,
            max_samples: 20,
            strength: 1.0,
            max_em_iterations: 100,
        }
    }
}

/// A dynamics prior: a GMM over (x_t, u_t, x_{t+1}) of the last `max_samples` trajectories,
/// refitted (warm-started) each iteration. Pooling all steps lets a handful of rollouts
/// constrain a per-step fit with more unknowns than rollouts.
#[derive(Debug, Clone)]
pub struct GmmPrior {
    params: GmmPriorParams,
    xs: Vec<DMatrix<f64>>,
    x0s: Vec<DVector<f64>>,
    gmm: Option<Gmm>,
    seed: u64,
    updates: u64,
}

impl GmmPrior {
    /// An empty prior; `seed` drives the random cluster initialisation.
    pub fn new(params: GmmPriorParams, seed: u64) -> Result<Self> {
        if params.max_clusters < 2 || params.min_samples_per_cluster == 0 || params.max_samples < 2
        {
            return Err(PilqrError::InvalidParameter(format!(
                "GMM prior needs max_clusters >= 2, min_samples_per_cluster >= 1, max_samples >= 2: {params:?}"
            )));
        }
        if params.strength.is_nan() || params.strength <= 0.0 {
            return Err(PilqrError::InvalidParameter(
                "GMM prior strength must be > 0".into(),
            ));
        }
        Ok(Self {
            params,
            xs: Vec::new(),
            x0s: Vec::new(),
            gmm: None,
            seed,
            updates: 0,
        })
    }

    /// Adds the samples to the buffer (dropping the oldest beyond `max_samples`) and refits
    /// the GMM. Fails when the buffer holds fewer points than D + 2, where the
    /// Normal-inverse-Wishart pseudo-count n0 would turn negative.
    pub fn update(&mut self, samples: &SampleList) -> Result<()> {
        let (t_len, dx, du) = (samples.horizon(), samples.dim_x(), samples.dim_u());
        if let Some(first) = self.xs.first()
            && first.shape() != (dx + du + dx, t_len - 1)
        {
            return Err(dim_err(
                "GMM prior data",
                format!("{:?}", first.shape()),
                format!("{:?}", (2 * dx + du, t_len - 1)),
            ));
        }
        for s in samples.samples() {
            let mut pts = DMatrix::<f64>::zeros(2 * dx + du, t_len - 1);
            for t in 0..t_len - 1 {
                let mut c = pts.column_mut(t);
                c.rows_mut(0, dx).copy_from(&s.x().row(t).transpose());
                c.rows_mut(dx, du).copy_from(&s.u().row(t).transpose());
                c.rows_mut(dx + du, dx)
                    .copy_from(&s.x().row(t + 1).transpose());
            }
            self.xs.push(pts);
            self.x0s.push(s.x().row(0).transpose());
        }
        let excess = self.xs.len().saturating_sub(self.params.max_samples);
        self.xs.drain(..excess);
        self.x0s.drain(..excess);
        let d = 2 * dx + du;
        let npts = self.xs.len() * (t_len - 1);
        if npts < d + 2 {
            return Err(PilqrError::TooFewSamples(format!(
                "the GMM prior over {d}-dimensional (x, u, x') points needs at least {} points \
                 (trajectories × (T−1)), got {npts}",
                d + 2
            )));
        }
        let data = DMatrix::from_fn(d, npts, |i, j| {
            self.xs[j / (t_len - 1)][(i, j % (t_len - 1))]
        });
        let k = (npts / self.params.min_samples_per_cluster).clamp(2, self.params.max_clusters);
        let mut rng =
            ChaCha8Rng::seed_from_u64(self.seed ^ self.updates.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        self.updates += 1;
        self.gmm = Some(Gmm::fit(
            self.gmm.as_ref(),
            &data,
            k.min(npts),
            self.params.max_em_iterations,
            &mut rng,
        )?);
        Ok(())
    }

    /// The fitted mixture, once [`GmmPrior::update`] has run.
    pub fn gmm(&self) -> Option<&Gmm> {
        self.gmm.as_ref()
    }

    /// Prior for one step's points (columns), scaled by the strength.
    fn eval(&self, pts: &DMatrix<f64>) -> Result<NiwPrior> {
        let gmm = self
            .gmm
            .as_ref()
            .ok_or_else(|| PilqrError::TooFewSamples("the GMM prior has not been fitted".into()))?;
        let mut p = gmm.inference(pts)?;
        p.n0 *= self.params.strength;
        p.m *= self.params.strength;
        p.phi *= p.m;
        Ok(p)
    }

    /// Prior on the initial state: the buffer's mean and diagonal variance with dX
    /// pseudo-counts (× strength).
    fn initial_state(&self) -> Option<NiwPrior> {
        let first = self.x0s.first()?;
        let n = self.x0s.len() as f64;
        let mean = self.x0s.iter().sum::<DVector<f64>>() / n;
        let var = self
            .x0s
            .iter()
            .map(|x| (x - &mean).map(|v| v * v))
            .sum::<DVector<f64>>()
            / n;
        let m = first.len() as f64 * self.params.strength;
        Some(NiwPrior {
            phi: DMatrix::from_diagonal(&var) * m,
            mu0: mean,
            m,
            n0: m,
        })
    }
}

/// Joint Gaussian MAP fit of one step's (x, u, x') points (columns) and conditioning on (x, u)
/// (GPS `gauss_fit_joint_prior`). `regularization` is added to the (x, u) block; if that block
/// is still singular, 10× larger multiples are tried before giving up.
fn conditional_fit(
    pts: &DMatrix<f64>,
    prior: Option<&NiwPrior>,
    dx: usize,
    du: usize,
    regularization: f64,
) -> Result<(DMatrix<f64>, DVector<f64>, DMatrix<f64>)> {
    let n = pts.ncols() as f64;
    let nxu = dx + du;
    let mean = pts.column_mean();
    let mut centred = pts.clone();
    for mut c in centred.column_iter_mut() {
        c -= &mean;
    }
    let mut empsig = &centred * centred.transpose() / n;
    symmetrize(&mut empsig);
    let mut sigma = match prior {
        Some(p) => {
            let diff = &mean - &p.mu0;
            let mut s = &empsig * n + &p.phi;
            s.ger(n * p.m / (n + p.m), &diff, &diff, 1.0);
            s / (n + p.n0)
        }
        None => empsig,
    };
    symmetrize(&mut sigma);
    let mut reg = regularization;
    for _ in 0..12 {
        let mut s_xu = sigma.view((0, 0), (nxu, nxu)).into_owned();
        for i in 0..nxu {
            s_xu[(i, i)] += reg;
        }
        if let Some(c) = cholesky(&s_xu) {
            let s_xu_y = sigma.view((0, nxu), (nxu, dx)).into_owned();
            let fm = c.solve(&s_xu_y).transpose();
            let fv = mean.rows(nxu, dx) - &fm * mean.rows(0, nxu);
            let mut w = sigma.view((nxu, nxu), (dx, dx)) - &fm * &s_xu * fm.transpose();
            symmetrize(&mut w);
            if all_finite_m(&fm) && all_finite_v(&fv) && all_finite_m(&w) {
                return Ok((fm, fv, w));
            }
        }
        reg = if reg > 0.0 { reg * 10.0 } else { 1e-8 };
    }
    Err(PilqrError::NotPositiveDefinite(
        "dynamics fit: the (x, u) covariance stays singular".into(),
    ))
}

fn step_points(samples: &SampleList, t: usize) -> DMatrix<f64> {
    let (dx, du) = (samples.dim_x(), samples.dim_u());
    let mut pts = DMatrix::<f64>::zeros(2 * dx + du, samples.len());
    for (i, s) in samples.samples().iter().enumerate() {
        let mut c = pts.column_mut(i);
        c.rows_mut(0, dx).copy_from(&s.x().row(t).transpose());
        c.rows_mut(dx, du).copy_from(&s.u().row(t).transpose());
        c.rows_mut(dx + du, dx)
            .copy_from(&s.x().row(t + 1).transpose());
    }
    pts
}

/// Fits the dynamics per step from the samples, with the GMM prior when given, by plain
/// (regularised) least squares otherwise. Needs at least 2 samples.
pub fn fit_dynamics(
    samples: &SampleList,
    prior: Option<&GmmPrior>,
    regularization: f64,
) -> Result<LinearDynamics> {
    if samples.len() < 2 {
        return Err(PilqrError::TooFewSamples(format!(
            "dynamics fit needs at least 2 samples, got {}",
            samples.len()
        )));
    }
    let (t_len, dx, du) = (samples.horizon(), samples.dim_x(), samples.dim_u());
    let fits = (0..t_len - 1)
        .into_par_iter()
        .map(|t| {
            let pts = step_points(samples, t);
            let p = prior.map(|p| p.eval(&pts)).transpose()?;
            conditional_fit(&pts, p.as_ref(), dx, du, regularization)
        })
        .collect::<Result<Vec<_>>>()?;
    let mut fm = Vec::with_capacity(t_len);
    let mut fv = Vec::with_capacity(t_len);
    let mut cov = Vec::with_capacity(t_len);
    for (a, b, c) in fits {
        fm.push(a);
        fv.push(b);
        cov.push(c);
    }
    fm.push(DMatrix::zeros(dx, dx + du));
    fv.push(DVector::zeros(dx));
    cov.push(DMatrix::zeros(dx, dx));
    LinearDynamics::new(fm, fv, cov)
}

/// Initial-state distribution: sample mean, diagonal variance floored at `min_var`, widened
/// by the prior's initial-state term when a prior is given (GPS `_update_dynamics`).
pub fn fit_initial_state(
    samples: &SampleList,
    prior: Option<&GmmPrior>,
    min_var: f64,
) -> InitialState {
    let n = samples.len() as f64;
    let x0: Vec<DVector<f64>> = samples
        .samples()
        .iter()
        .map(|s| s.x().row(0).transpose())
        .collect();
    let mean = x0.iter().sum::<DVector<f64>>() / n;
    let var = x0
        .iter()
        .map(|x| (x - &mean).map(|v| v * v))
        .sum::<DVector<f64>>()
        / n;
    let mut cov = DMatrix::from_diagonal(&var.map(|v| v.max(min_var)));
    if let Some(p) = prior.and_then(GmmPrior::initial_state) {
        let diff = &mean - &p.mu0;
        cov += &p.phi;
        cov.ger(n * p.m / (n + p.m) / (n + p.n0), &diff, &diff, 1.0);
    }
    InitialState { mean, cov }
}

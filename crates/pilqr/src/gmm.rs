//! Gaussian mixture fitted by EM, warm-started from its previous clusters (GPS `gmm.py`).
//!
//! Points are the columns of a D×N matrix so that the Mahalanobis distances of all points to
//! a cluster are one triangular-inverse × matrix product.

use nalgebra::{DMatrix, DMatrixView, DVector};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::error::{PilqrError, Result};
use crate::linalg::{cholesky, logsumexp, symmetrize};

/// Regularisation added to every cluster covariance after the M-step (as in GPS).
const SIGMA_REG: f64 = 1e-6;

/// Inverse of a lower-triangular matrix by recursive 2×2 blocking, so that most of the work
/// is matrix products (nalgebra's triangular solve is unblocked and dominates EM at D ≈ 160).
fn lower_triangular_inverse(l: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = l.nrows();
    if n <= 32 {
        return l.solve_lower_triangular(&DMatrix::identity(n, n));
    }
    let h = n / 2;
    let a_inv = lower_triangular_inverse(&l.view((0, 0), (h, h)).into_owned())?;
    let b_inv = lower_triangular_inverse(&l.view((h, h), (n - h, n - h)).into_owned())?;
    let c = l.view((h, 0), (n - h, h));
    let lower_left = -(&b_inv * c) * &a_inv;
    let mut out = DMatrix::zeros(n, n);
    out.view_mut((0, 0), (h, h)).copy_from(&a_inv);
    out.view_mut((h, h), (n - h, n - h)).copy_from(&b_inv);
    out.view_mut((h, 0), (n - h, h)).copy_from(&lower_left);
    Some(out)
}

/// One mixture component with its cached factorisation.
#[derive(Debug, Clone)]
struct Cluster {
    mu: DVector<f64>,
    sigma: DMatrix<f64>,
    /// L⁻¹ for Σ = L Lᵀ.
    l_inv: DMatrix<f64>,
    /// Σ log diag L = ½ log det Σ.
    half_logdet: f64,
}

impl Cluster {
    /// Factorises Σ. A covariance that round-off made indefinite gets growing multiples of
    /// the identity added (a documented fallback rather than a failed EM step).
    fn new(mu: DVector<f64>, mut sigma: DMatrix<f64>) -> Result<Self> {
        symmetrize(&mut sigma);
        let d = sigma.nrows();
        let mut jitter = SIGMA_REG;
        for _ in 0..20 {
            if let Some(c) = cholesky(&sigma) {
                let l = c.l();
                let half_logdet = l.diagonal().iter().map(|v| v.ln()).sum();
                let l_inv = lower_triangular_inverse(&l)
                    .ok_or_else(|| PilqrError::NotPositiveDefinite("GMM cluster factor".into()))?;
                return Ok(Self {
                    mu,
                    sigma,
                    l_inv,
                    half_logdet,
                });
            }
            if !sigma.iter().all(|v| v.is_finite()) {
                break;
            }
            for i in 0..d {
                sigma[(i, i)] += jitter;
            }
            jitter *= 10.0;
        }
        Err(PilqrError::NotPositiveDefinite(
            "GMM cluster covariance".into(),
        ))
    }
}

/// The M-step for one cluster: weighted mean and covariance (+ [`SIGMA_REG`]·I) of the
/// rows of `data_t` (points as rows, N×D). With the points as rows every step runs over
/// contiguous columns of N values: μ_d = w · x_d, the centred √w-scaled columns, and
/// Σ = Cᵀ C as one matrix product against a strided transposed view of C (no copied
/// transpose).
fn weighted_moments(data_t: &DMatrix<f64>, w: &[f64]) -> Result<Cluster> {
    let (n, d) = data_t.shape();
    let sw: Vec<f64> = w.iter().map(|v| v.sqrt()).collect();
    let mut mu = DVector::<f64>::zeros(d);
    let mut centred = DMatrix::<f64>::zeros(n, d);
    for (j, (c, x)) in centred
        .as_mut_slice()
        .chunks_exact_mut(n)
        .zip(data_t.as_slice().chunks_exact(n))
        .enumerate()
    {
        let m: f64 = x.iter().zip(w).map(|(a, b)| a * b).sum();
        mu[j] = m;
        for ((ci, xi), si) in c.iter_mut().zip(x).zip(&sw) {
            *ci = (xi - m) * si;
        }
    }
    let mut sigma = DMatrix::<f64>::zeros(d, d);
    if d > 5 {
        // Only where nalgebra takes its blocked kernel (every dimension > 5): its small-size
        // fallback assumes unit row stride, which the transposed view does not have.
        let ct = DMatrixView::from_slice_with_strides(centred.as_slice(), d, n, n, 1);
        sigma.gemm(1.0, &ct, &centred, 0.0);
    } else {
        sigma.gemm_tr(1.0, &centred, &centred, 0.0);
    }
    for i in 0..d {
        sigma[(i, i)] += SIGMA_REG;
    }
    Cluster::new(mu, sigma)
}

/// The mixture.
#[derive(Debug, Clone)]
pub struct Gmm {
    clusters: Vec<Cluster>,
    logmass: Vec<f64>,
    /// Number of points at the (re)initialisation; GPS sets the prior strength from it.
    n_init: usize,
}

/// Normal-inverse-Wishart prior parameters from [`Gmm::inference`].
#[derive(Debug, Clone)]
pub struct NiwPrior {
    pub mu0: DVector<f64>,
    pub phi: DMatrix<f64>,
    pub m: f64,
    pub n0: f64,
}

impl Gmm {
    /// Number of clusters.
    pub fn num_clusters(&self) -> usize {
        self.clusters.len()
    }

    /// Log observation probabilities log π_k N(x_n | k), N×K (a column per cluster) for
    /// the points as rows of `data_t` (N×D).
    ///
    /// All clusters are evaluated by one matrix product per block of points,
    /// Z = X [L₁⁻ᵀ … L_K⁻ᵀ] − 1 [L₁⁻¹μ₁; …]ᵀ, instead of one product per cluster: at D = 10
    /// the per-cluster products spent as long packing X as multiplying. Blocks of a fixed
    /// size run in parallel, so the result does not depend on the thread count.
    fn estep(&self, data_t: &DMatrix<f64>) -> DMatrix<f64> {
        const BLOCK: usize = 256;
        let (n, d) = data_t.shape();
        let k = self.clusters.len();
        let mut b = DMatrix::<f64>::zeros(d, k * d);
        let mut shift = DVector::<f64>::zeros(k * d);
        let mut c0 = Vec::with_capacity(k);
        for (j, (c, lm)) in self.clusters.iter().zip(&self.logmass).enumerate() {
            b.columns_mut(j * d, d).tr_copy_from(&c.l_inv);
            shift.rows_mut(j * d, d).copy_from(&(&c.l_inv * &c.mu));
            c0.push((
                -0.5 * d as f64 * (2.0 * std::f64::consts::PI).ln() - c.half_logdet,
                *lm,
            ));
        }
        let blocks: Vec<DMatrix<f64>> = (0..n.div_ceil(BLOCK))
            .into_par_iter()
            .map(|bi| {
                let r0 = bi * BLOCK;
                let nb = BLOCK.min(n - r0);
                let mut z = DMatrix::<f64>::from_fn(nb, k * d, |_, col| -shift[col]);
                z.gemm(1.0, &data_t.rows(r0, nb), &b, 1.0);
                let mut out = DMatrix::<f64>::zeros(nb, k);
                for (j, (o, zc)) in out
                    .as_mut_slice()
                    .chunks_exact_mut(nb)
                    .zip(z.as_slice().chunks_exact(nb * d))
                    .enumerate()
                {
                    for c in zc.chunks_exact(nb) {
                        for (oi, v) in o.iter_mut().zip(c) {
                            *oi += v * v;
                        }
                    }
                    for oi in o.iter_mut() {
                        *oi = c0[j].0 - 0.5 * *oi + c0[j].1;
                    }
                }
                out
            })
            .collect();
        let mut out = DMatrix::zeros(n, k);
        for (bi, blk) in blocks.iter().enumerate() {
            out.rows_mut(bi * BLOCK, blk.nrows()).copy_from(blk);
        }
        out
    }

    /// Per-point log Σ_k exp(logobs_nk) of an N×K [`Gmm::estep`] matrix, accumulated over
    /// the cluster columns in place of a gather of each point's strided row.
    fn point_logsumexp(logobs: &DMatrix<f64>) -> Vec<f64> {
        let n = logobs.nrows();
        let mut max = vec![f64::NEG_INFINITY; n];
        for c in logobs.column_iter() {
            for (m, v) in max.iter_mut().zip(c.iter()) {
                *m = m.max(*v);
            }
        }
        let mut sum = vec![0.0; n];
        for c in logobs.column_iter() {
            for ((s, v), m) in sum.iter_mut().zip(c.iter()).zip(&max) {
                *s += (v - m).exp();
            }
        }
        max.iter()
            .zip(sum)
            .map(|(m, s)| {
                if *m == f64::NEG_INFINITY {
                    f64::NEG_INFINITY
                } else {
                    m + s.ln()
                }
            })
            .collect()
    }

    /// Fits `k` clusters to the columns of `data` by EM (at most `max_iterations`). Warm
    /// starts from `previous` when it has `k` clusters; otherwise points are assigned to
    /// clusters at random with `rng`, as GPS does.
    pub fn fit(
        previous: Option<&Gmm>,
        data: &DMatrix<f64>,
        k: usize,
        max_iterations: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Gmm> {
        let (d, n) = data.shape();
        if k == 0 || n < k {
            return Err(PilqrError::TooFewSamples(format!(
                "GMM with {k} clusters needs at least {k} points, got {n}"
            )));
        }
        let mut gmm = match previous {
            Some(p) if p.clusters.len() == k && p.clusters[0].mu.len() == d => p.clone(),
            _ => Self::random_init(data, k, rng)?,
        };
        let data_t = data.transpose();
        let mut prev_ll = f64::NEG_INFINITY;
        for _ in 0..max_iterations {
            let logobs = gmm.estep(&data_t);
            let point_lse = Self::point_logsumexp(&logobs);
            let ll: f64 = point_lse.iter().sum();
            if !ll.is_finite() {
                return Err(PilqrError::NonFinite("GMM log-likelihood".into()));
            }
            if ll < prev_ll {
                break;
            }
            // GPS compares with 1e-5·prevll, which never holds for a negative likelihood; the
            // magnitude is what was meant.
            if (ll - prev_ll).abs() < 1e-5 * prev_ll.abs() {
                break;
            }
            prev_ll = ll;
            // Posterior responsibilities log w_nk (in place), then per-cluster normalised
            // weights.
            let mut logw = logobs;
            for mut c in logw.column_iter_mut() {
                for (v, l) in c.iter_mut().zip(&point_lse) {
                    *v -= l;
                }
            }
            let cluster_lse: Vec<f64> = logw
                .column_iter()
                .map(|c| logsumexp(c.iter().copied()))
                .collect();
            let total = logsumexp(cluster_lse.iter().copied());
            gmm.logmass = cluster_lse.iter().map(|v| v - total).collect();
            let small = 1e-4 / k as f64;
            let logmass = &gmm.logmass;
            let logw = &logw;
            gmm.clusters = (0..k)
                .into_par_iter()
                .map(|j| {
                    let w: Vec<f64> = if logmass[j].exp() < small {
                        // Reboot a dying cluster on all points equally.
                        vec![1.0 / n as f64; n]
                    } else {
                        logw.column(j)
                            .iter()
                            .map(|v| (v - cluster_lse[j]).exp())
                            .collect()
                    };
                    weighted_moments(&data_t, &w)
                })
                .collect::<Result<Vec<_>>>()?;
        }
        Ok(gmm)
    }

    fn random_init(data: &DMatrix<f64>, k: usize, rng: &mut ChaCha8Rng) -> Result<Gmm> {
        let (d, n) = data.shape();
        let assign: Vec<usize> = (0..n).map(|_| rng.random_range(0..k)).collect();
        let global_mu = data.column_mean();
        let mut clusters = Vec::with_capacity(k);
        for j in 0..k {
            let idx: Vec<usize> = (0..n).filter(|&i| assign[i] == j).collect();
            // An empty random cluster starts at the global mean (GPS would produce NaN).
            let mu = if idx.is_empty() {
                global_mu.clone()
            } else {
                idx.iter()
                    .map(|&i| data.column(i).into_owned())
                    .sum::<DVector<f64>>()
                    / idx.len() as f64
            };
            let mut sigma = DMatrix::<f64>::zeros(d, d);
            for &i in &idx {
                let diff = data.column(i) - &mu;
                sigma.ger(1.0, &diff, &diff, 1.0);
            }
            sigma /= k as f64;
            for i in 0..d {
                sigma[(i, i)] += 2e-6;
            }
            clusters.push(Cluster::new(mu, sigma)?);
        }
        Ok(Gmm {
            clusters,
            logmass: vec![-(k as f64).ln(); k],
            n_init: n,
        })
    }

    /// The prior for a set of query points (columns of `pts`): moments of the mixture
    /// weighted by the points' average responsibilities, with m = 1 and
    /// n0 = (N_fit − 2 − D)/N_fit as in GPS (before the strength multiplier).
    pub fn inference(&self, pts: &DMatrix<f64>) -> NiwPrior {
        let logobs = self.estep(&pts.transpose());
        let k = self.clusters.len();
        let npts = pts.ncols() as f64;
        let mut post = logobs;
        let point_lse = Self::point_logsumexp(&post);
        for mut c in post.column_iter_mut() {
            for (v, l) in c.iter_mut().zip(&point_lse) {
                *v -= l;
            }
        }
        let logwts: Vec<f64> = (0..k)
            .map(|j| logsumexp(post.column(j).iter().copied()) - npts.ln())
            .collect();
        let w: Vec<f64> = logwts.iter().map(|v| v.exp()).collect();
        let d = self.clusters[0].mu.len();
        let mut mu = DVector::<f64>::zeros(d);
        for (c, wj) in self.clusters.iter().zip(&w) {
            mu.axpy(*wj, &c.mu, 1.0);
        }
        let mut phi = DMatrix::<f64>::zeros(d, d);
        for (c, wj) in self.clusters.iter().zip(&w) {
            phi += &c.sigma * *wj;
            let diff = &c.mu - &mu;
            phi.ger(*wj, &diff, &diff, 1.0);
        }
        let n = self.n_init as f64;
        NiwPrior {
            mu0: mu,
            phi,
            m: 1.0,
            n0: (n - 2.0 - d as f64) / n,
        }
    }
}

//! Gaussian mixture fitted by EM, warm-started from its previous clusters (GPS `gmm.py`).
//!
//! The fit takes the points as the columns of a D×N matrix and works on its transpose, the
//! points as rows, so that every per-dimension pass runs over a contiguous column of N
//! values. Each EM iteration is a few large matrix products and flat passes: the E-step
//! evaluates all clusters with one product per block of points and takes one exp per
//! (point, cluster); the M-step forms all means and covariances from the normalised
//! weights with one or two products (see [`MStep`]). Nothing of size N is allocated per
//! iteration except the E-step's per-block results.

use nalgebra::{DMatrix, DMatrixView, DVector};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::error::{PilqrError, Result};
use crate::linalg::{cholesky, exp_nonpositive, symmetrize};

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

/// out = aᵀ b for column-major a (N×P) and b (N×Q), without a copied transpose: a strided
/// transposed view of a where nalgebra takes its blocked kernel (every dimension > 5; its
/// small-size fallback assumes unit row stride, which the view does not have), its
/// dot-product `gemm_tr` otherwise.
fn gemm_at_b(out: &mut DMatrix<f64>, a: &DMatrix<f64>, b: &DMatrix<f64>) {
    let (n, p) = a.shape();
    if n > 5 && p > 5 && b.ncols() > 5 {
        let at = DMatrixView::from_slice_with_strides(a.as_slice(), p, n, n, 1);
        out.gemm(1.0, &at, b, 0.0);
    } else {
        out.gemm_tr(1.0, a, b, 0.0);
    }
}

/// The covariance half of the M-step for one cluster with mean `mu`: Σ = Cᵀ C (+
/// [`SIGMA_REG`]·I) for the centred, √w-scaled points C (the rows of `data_t`, N×D). With
/// the points as rows each column of C is a contiguous run of N values. `w` is overwritten
/// by √w and `centred` (N×D) is scratch, both reused across EM iterations so that the
/// M-step allocates nothing of size N.
fn weighted_covariance(
    data_t: &DMatrix<f64>,
    mu: DVector<f64>,
    w: &mut [f64],
    centred: &mut DMatrix<f64>,
) -> Result<Cluster> {
    let (n, d) = data_t.shape();
    for v in w.iter_mut() {
        *v = v.sqrt();
    }
    for ((c, x), m) in centred
        .as_mut_slice()
        .chunks_exact_mut(n)
        .zip(data_t.as_slice().chunks_exact(n))
        .zip(mu.iter())
    {
        for ((ci, xi), si) in c.iter_mut().zip(x).zip(w.iter()) {
            *ci = (xi - m) * si;
        }
    }
    let mut sigma = DMatrix::<f64>::zeros(d, d);
    gemm_at_b(&mut sigma, centred, centred);
    for i in 0..d {
        sigma[(i, i)] += SIGMA_REG;
    }
    Cluster::new(mu, sigma)
}

/// Largest dimension for which the M-step uses [`MomentData`]: its pairwise products take
/// N·D(D+1)/2 values, which at D = 164 is more memory traffic than the per-cluster products
/// it replaces.
const MAX_MOMENT_DIM: usize = 32;

/// How an EM run forms the covariances, chosen by the dimension.
enum MStep {
    /// D ≤ [`MAX_MOMENT_DIM`]: two products for all clusters.
    Moments(MomentData),
    /// Larger D: one centred product per cluster (D×D outputs large enough for the blocked
    /// kernel), in parallel, each with its N×D scratch.
    Centred(Vec<DMatrix<f64>>),
}

impl MStep {
    fn new(data_t: &DMatrix<f64>, k: usize) -> Self {
        let (n, d) = data_t.shape();
        if d <= MAX_MOMENT_DIM {
            MStep::Moments(MomentData::new(data_t))
        } else {
            MStep::Centred(vec![DMatrix::zeros(n, d); k])
        }
    }

    /// Means and covariances for the normalised weights w (N×K, a column per cluster);
    /// `w` may be overwritten.
    fn run(&mut self, data_t: &DMatrix<f64>, w: &mut DMatrix<f64>) -> Result<Vec<Cluster>> {
        match self {
            MStep::Moments(m) => m.mstep(w),
            MStep::Centred(scratch) => {
                let (n, d) = data_t.shape();
                let mut means = DMatrix::<f64>::zeros(w.ncols(), d);
                gemm_at_b(&mut means, w, data_t);
                w.as_mut_slice()
                    .par_chunks_exact_mut(n)
                    .zip(scratch.par_iter_mut())
                    .enumerate()
                    .map(|(j, (wj, c))| {
                        weighted_covariance(data_t, means.row(j).transpose(), wj, c)
                    })
                    .collect()
            }
        }
    }
}

/// The data an EM run reads in every M-step, computed once: the points centred on their
/// global mean and their pairwise products.
struct MomentData {
    /// x̄, the global mean (D).
    mean: DVector<f64>,
    /// y_n = x_n − x̄ as rows (N×D).
    y: DMatrix<f64>,
    /// y_ni y_nj for j ≤ i, one column per pair in row-major lower-triangle order
    /// (N×D(D+1)/2).
    products: DMatrix<f64>,
}

impl MomentData {
    fn new(data_t: &DMatrix<f64>) -> Self {
        let (n, d) = data_t.shape();
        let mean = data_t.row_mean().transpose();
        let mut y = data_t.clone();
        for (mut c, m) in y.column_iter_mut().zip(mean.iter()) {
            c.add_scalar_mut(-m);
        }
        let mut products = DMatrix::<f64>::zeros(n, d * (d + 1) / 2);
        let mut cols = products.as_mut_slice().chunks_exact_mut(n);
        for i in 0..d {
            for j in 0..=i {
                if let Some(c) = cols.next() {
                    for ((v, a), b) in c.iter_mut().zip(y.column(i).iter()).zip(y.column(j).iter())
                    {
                        *v = a * b;
                    }
                }
            }
        }
        Self { mean, y, products }
    }

    /// The M-step for the normalised weights w (N×K, a column per cluster): every cluster's
    /// mean and covariance (+ [`SIGMA_REG`]·I) from two products against the precomputed
    /// data, ν = Wᵀ Y and M = Wᵀ [y_i y_j], as Σ_k = M_k − ν_k ν_kᵀ and μ_k = x̄ + ν_k.
    ///
    /// This is GPS's formula (weighted outer products minus μμᵀ) on globally centred
    /// points. A per-cluster centred product would cost K products with D×D outputs, which
    /// at D = 10 are mostly packing; the global centring keeps the cancellation to about
    /// ε‖ν_k‖², and the 1e-6 regularisation bounds its effect on Σ_k.
    fn mstep(&self, w: &DMatrix<f64>) -> Result<Vec<Cluster>> {
        let (k, d) = (w.ncols(), self.y.ncols());
        // Transposed (data on the left): the faster orientation for the blocked kernel.
        let mut nu = DMatrix::<f64>::zeros(d, k);
        gemm_at_b(&mut nu, &self.y, w);
        let mut moments = DMatrix::<f64>::zeros(self.products.ncols(), k);
        gemm_at_b(&mut moments, &self.products, w);
        (0..k)
            .into_par_iter()
            .map(|j| {
                let mut sigma = DMatrix::<f64>::zeros(d, d);
                let mut p = 0;
                for a in 0..d {
                    for b in 0..=a {
                        let v = moments[(p, j)] - nu[(a, j)] * nu[(b, j)];
                        sigma[(a, b)] = v;
                        sigma[(b, a)] = v;
                        p += 1;
                    }
                    sigma[(a, a)] += SIGMA_REG;
                }
                Cluster::new(&self.mean + nu.column(j), sigma)
            })
            .collect()
    }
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

    /// The E-step for the points as rows of `data_t` (N×D): fills `out` (N×K, a column per
    /// cluster) with the shifted terms p_nk = exp(log π_k N(x_n | k) − max_k′ …) and
    /// `point_sum` with Σ_k p_nk, and returns the log-likelihood Σ_n (max_n + log Σ_k p_nk)
    /// (−∞ or NaN where a point has no finite term). One exp per entry: the
    /// responsibilities and the cluster weights follow from p by division
    /// ([`Gmm::normalise_points`]).
    ///
    /// All clusters are evaluated by one matrix product per block of points,
    /// Z = X [L₁⁻ᵀ … L_K⁻ᵀ] − 1 [L₁⁻¹μ₁; …]ᵀ, instead of one product per cluster: at D = 10
    /// the per-cluster products spent as long packing X as multiplying. Blocks of a fixed
    /// size run in parallel, each from its product to its exps while Z is in cache, so the
    /// result does not depend on the thread count.
    fn estep(&self, data_t: &DMatrix<f64>, out: &mut DMatrix<f64>, point_sum: &mut [f64]) -> f64 {
        const BLOCK: usize = 256;
        let (n, d) = data_t.shape();
        let k = self.clusters.len();
        let mut b = DMatrix::<f64>::zeros(d, k * d);
        let mut shift = DVector::<f64>::zeros(k * d);
        let mut c0 = Vec::with_capacity(k);
        for (j, (c, lm)) in self.clusters.iter().zip(&self.logmass).enumerate() {
            b.columns_mut(j * d, d).tr_copy_from(&c.l_inv);
            shift.rows_mut(j * d, d).copy_from(&(&c.l_inv * &c.mu));
            c0.push(-0.5 * d as f64 * (2.0 * std::f64::consts::PI).ln() - c.half_logdet + lm);
        }
        let blocks: Vec<(DMatrix<f64>, Vec<f64>, f64)> = (0..n.div_ceil(BLOCK))
            .into_par_iter()
            .map(|bi| {
                let r0 = bi * BLOCK;
                let nb = BLOCK.min(n - r0);
                let mut z = DMatrix::<f64>::zeros(nb, k * d);
                z.gemm(1.0, &data_t.rows(r0, nb), &b, 0.0);
                let mut terms = DMatrix::<f64>::zeros(nb, k);
                for ((o, zc), (sc, c)) in terms
                    .as_mut_slice()
                    .chunks_exact_mut(nb)
                    .zip(z.as_slice().chunks_exact(nb * d))
                    .zip(shift.as_slice().chunks_exact(d).zip(&c0))
                {
                    // The shift L⁻¹μ is subtracted here rather than preloaded into z, which
                    // would cost a pass of stores over the whole block.
                    for (col, s) in zc.chunks_exact(nb).zip(sc) {
                        for (oi, v) in o.iter_mut().zip(col) {
                            let e = v - s;
                            *oi += e * e;
                        }
                    }
                    for oi in o.iter_mut() {
                        *oi = c - 0.5 * *oi;
                    }
                }
                let mut max = vec![f64::NEG_INFINITY; nb];
                for col in terms.as_slice().chunks_exact(nb) {
                    for (m, v) in max.iter_mut().zip(col) {
                        *m = m.max(*v);
                    }
                }
                let mut sum = vec![0.0; nb];
                for col in terms.as_mut_slice().chunks_exact_mut(nb) {
                    for ((v, m), s) in col.iter_mut().zip(&max).zip(sum.iter_mut()) {
                        *v = exp_nonpositive(*v - m);
                        *s += *v;
                    }
                }
                let ll = max.iter().zip(&sum).map(|(m, s)| m + s.ln()).sum();
                (terms, sum, ll)
            })
            .collect();
        let mut ll = 0.0;
        for (bi, (terms, sum, block_ll)) in blocks.iter().enumerate() {
            out.rows_mut(bi * BLOCK, terms.nrows()).copy_from(terms);
            point_sum[bi * BLOCK..bi * BLOCK + sum.len()].copy_from_slice(sum);
            ll += block_ll;
        }
        ll
    }

    /// Responsibilities r_nk = p_nk / Σ_k p_nk in place, and each cluster's total Σ_n r_nk.
    fn normalise_points(terms: &mut DMatrix<f64>, point_sum: &[f64]) -> Vec<f64> {
        terms
            .column_iter_mut()
            .map(|mut c| {
                let mut total = 0.0;
                for (v, s) in c.iter_mut().zip(point_sum) {
                    *v /= s;
                    total += *v;
                }
                total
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
        let mut terms = DMatrix::<f64>::zeros(n, k);
        let mut point_sum = vec![0.0; n];
        let mut mstep = MStep::new(&data_t, k);
        let mut prev_ll = f64::NEG_INFINITY;
        for _ in 0..max_iterations {
            let ll = gmm.estep(&data_t, &mut terms, &mut point_sum);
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
            // Posterior responsibilities r_nk, the cluster masses, then per cluster the
            // normalised weights w_nk = r_nk / Σ_n r_nk (in place, column by column).
            let mass = Self::normalise_points(&mut terms, &point_sum);
            let total: f64 = mass.iter().sum();
            gmm.logmass = mass.iter().map(|m| (m / total).ln()).collect();
            let small = 1e-4 / k as f64;
            for (w, m) in terms.as_mut_slice().chunks_exact_mut(n).zip(&mass) {
                if m / total < small {
                    // Reboot a dying cluster on all points equally.
                    w.fill(1.0 / n as f64);
                } else {
                    for v in w.iter_mut() {
                        *v /= m;
                    }
                }
            }
            gmm.clusters = mstep.run(&data_t, &mut terms)?;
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
    pub fn inference(&self, pts: &DMatrix<f64>) -> Result<NiwPrior> {
        let npts = pts.ncols();
        let mut terms = DMatrix::<f64>::zeros(npts, self.clusters.len());
        let mut point_sum = vec![0.0; npts];
        if !self
            .estep(&pts.transpose(), &mut terms, &mut point_sum)
            .is_finite()
        {
            return Err(PilqrError::NonFinite("GMM prior at a step's points".into()));
        }
        let w: Vec<f64> = Self::normalise_points(&mut terms, &point_sum)
            .iter()
            .map(|m| m / npts as f64)
            .collect();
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
        Ok(NiwPrior {
            mu0: mu,
            phi,
            m: 1.0,
            n0: (n - 2.0 - d as f64) / n,
        })
    }
}

//! Wider starts: several local controllers, each learned by PILQR on the starts around its own
//! centre, and one global policy distilled from them, as guided policy search does.
//!
//! The paper learns one time-varying linear-Gaussian controller per start region (10 cm
//! around the demonstration's). Over a wider region one such controller has to serve states
//! its fitted dynamics describe poorly. Here the wide region is cut into `controllers` cells
//! (k-means over the object placements the region's starts give), a local controller is
//! learned around each cell's centre (objects within `radius` of it), and a global policy
//! u_t = K_t x_t + k_t is fitted to the local controllers' mean actions at the states of their
//! own last rollouts by ridge regression (GPS's supervised step, with a time-varying linear
//! policy for the network). The global policy is a [`LinearGaussianController`], so it runs,
//! saves and evaluates like any learned controller. The alternative of running the local
//! controller whose start looked most like the held-out one ([`nearest_local`]) needs all of
//! them at run time and is kept as a comparison.
//!
//! Measured on Block-on-Block with the segmentation, 20 cm starts, validation split, 10 seeds
//! × 20 starts, 3 updates: one controller 90 ± 21 % (45 rollouts, worst seed 30 %) and
//! 91 ± 13 % (180 rollouts, worst 65 %); 4 local controllers of 10 cm, 3 × 15 rollouts each,
//! distilled 90 ± 9 % (180 rollouts, worst 80 %), nearest local 90 ± 6 % (worst 85 %); at
//! 10 cm one controller gives 96 ± 6 % (docs/DESIGN.md, "Wider starts").

use crate::agent::{HELD_OUT_BIT, ImitationAgent, RolloutRecord, Split, TEST_BIT, run_mean};
use crate::error::{ImitateError, Result};
use crate::learn::{IterationRecord, learn_keeping_samples};
use crate::robot::{Observation, Robot, StartRegion, Verdict};
use crate::run::{RunSpec, setup, task_options_of};
use dreamitate_core::Episode;
use dreamitate_embed::state::BlockKind;
use dreamitate_pilqr::algorithm::rollout_seed;
use dreamitate_pilqr::{LinearGaussianController, SampleList};
use dreamitate_sim::tasks::{DEFAULT_START_RADIUS, MAX_START_RADIUS, Task, TaskKind, TaskOptions};
use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Widens the task's own start distribution (objects within 10 cm of nominal) so that it
/// covers `region`, when the region is wider than that and `options` leave the task's radius
/// unset: the simulator's starts are drawn around nominal and then kept when they lie in the
/// region, so a 20 cm region around the demonstration's start would otherwise hold only the
/// task's 10 cm. Regions of at most 10 cm (every default run) leave `options` as they are.
pub fn widen_task_starts(
    kind: TaskKind,
    region: &StartRegion,
    options: &mut TaskOptions,
) -> Result<()> {
    if region.radius <= DEFAULT_START_RADIUS || options.start_radius.is_some() {
        return Ok(());
    }
    let task = Task::new(kind, options).map_err(ImitateError::Config)?;
    let off = region
        .centres
        .iter()
        .zip(&task.nominal)
        .map(|(c, n)| (c[0] - n[0]).hypot(c[1] - n[1]))
        .fold(0.0, f64::max);
    options.start_radius = Some((region.radius + off).min(MAX_START_RADIUS));
    Ok(())
}

/// Whether a simulated robot with these task options needs [`VisibleStarts`]: only where
/// the task's starts were widened past the paper's 10 cm, so every default run draws its
/// starts as before.
pub fn needs_visible_starts(options: &TaskOptions) -> bool {
    options
        .start_radius
        .is_some_and(|r| r > DEFAULT_START_RADIUS)
}

/// Fewest pixels of each task object some view must show at a start ([`VisibleStarts`]): a
/// fifth of what the default view shows of a 5 cm cube at its nearest (~200–300).
pub const MIN_START_PIXELS: usize = 40;

/// Start numbers [`VisibleStarts`] tries before giving up on one.
const MAX_VISIBLE_TRIES: u64 = 100;

/// A simulated robot whose starts show every task object to some camera: a start whose first
/// frame does not (in a wide region the held object, lifted between camera and anchor, can
/// hide the anchor completely, and an episode cannot begin without a first estimate of every
/// object) is replaced by the next of a sequence derived from its number, as an experimenter
/// sets a scene up again that the camera cannot see. The replacement keeps the number's
/// held-out and test bits, so the splits stay disjoint. The check reads the simulator's
/// segmentation, as the start region reads its poses: it chooses set-ups, it never feeds
/// perception or the learner.
pub struct VisibleStarts {
    inner: Box<dyn Robot>,
    labels: Vec<String>,
}

impl VisibleStarts {
    pub fn new(inner: Box<dyn Robot>, labels: Vec<String>) -> Self {
        Self { inner, labels }
    }

    fn all_visible(&mut self) -> Result<bool> {
        let obs = self.inner.observe()?;
        Ok(self.labels.iter().all(|label| {
            obs.views.iter().any(|v| {
                v.segmentation.as_ref().is_some_and(|seg| {
                    seg.labels.iter().any(|(&id, l)| {
                        l == label && seg.image.mask_of(id).area() >= MIN_START_PIXELS
                    })
                })
            })
        }))
    }
}

impl Robot for VisibleStarts {
    fn reset(&mut self, start: u64) -> Result<()> {
        let split_bits = HELD_OUT_BIT | TEST_BIT;
        for attempt in 0..MAX_VISIBLE_TRIES {
            let s = if attempt == 0 {
                start
            } else {
                (rollout_seed(start, VISIBLE_SEED, attempt) & !split_bits) | (start & split_bits)
            };
            self.inner.reset(s)?;
            if self.all_visible()? {
                // Again from the start, so the episode's first frame is its first observation.
                return self.inner.reset(s);
            }
        }
        Err(ImitateError::Robot(format!(
            "no start derived from {start} shows every task object in {MAX_VISIBLE_TRIES} tries"
        )))
    }

    fn observe(&mut self) -> Result<Observation> {
        self.inner.observe()
    }

    fn apply(&mut self, action: [f64; 4]) -> Result<[f64; 4]> {
        self.inner.apply(action)
    }

    fn grasp(&mut self) -> Result<()> {
        self.inner.grasp()
    }

    fn release(&mut self) -> Result<()> {
        self.inner.release()
    }

    fn verdict(&self) -> Option<Verdict> {
        self.inner.verdict()
    }

    fn true_centres(&self) -> Option<Vec<[f64; 3]>> {
        self.inner.true_centres()
    }
}

/// Mixed into the start numbers [`VisibleStarts`] tries after the first.
const VISIBLE_SEED: u64 = 0x5649_5349_424c_4521;

/// How many local controllers, over which local regions (`learn --local-controllers`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LocalConfig {
    /// Local controllers (cells of the wide start region).
    pub controllers: usize,
    /// Each local controller's starts put every object within this radius of its cell's
    /// centre (metres).
    pub radius: f64,
    /// Ridge weight of the global policy's fit, relative to the number of rows, on
    /// standardised states: it keeps the fit defined where the locals' states span fewer
    /// directions than the state has entries (joint angles that move together).
    pub ridge: f64,
}

impl Default for LocalConfig {
    fn default() -> Self {
        Self {
            controllers: 4,
            radius: 0.10,
            ridge: 1e-3,
        }
    }
}

impl LocalConfig {
    /// Refuses settings that leave nothing to learn or no region to learn it in.
    pub fn validate(&self) -> Result<()> {
        if self.controllers == 0 {
            return Err(ImitateError::Config(
                "--local-controllers must be at least 1".into(),
            ));
        }
        if !(self.radius.is_finite() && self.radius > 0.0 && self.radius <= MAX_START_RADIUS) {
            return Err(ImitateError::Config(format!(
                "the local start radius must be within (0, {MAX_START_RADIUS}] metres, got {}",
                self.radius
            )));
        }
        if !(self.ridge.is_finite() && self.ridge >= 0.0) {
            return Err(ImitateError::Config(format!(
                "the distillation's ridge weight must be finite and >= 0, got {}",
                self.ridge
            )));
        }
        Ok(())
    }
}

/// Placements drawn to find the cells' centres.
const CENTRE_DRAWS: usize = 400;
/// Lloyd iterations of the k-means over the placements.
const KMEANS_ROUNDS: usize = 50;
/// Mixed into the learning seed for the placements the cells are found from.
const CENTRE_SEED: u64 = 0x5749_4445_5354_4152;

/// Centres of `k` cells of `region`: k-means (k-means++ seeded from `seed`) over the object
/// placements of `CENTRE_DRAWS` of the region's starts, each placement all objects' (x, y).
/// The placements are the experimenter's set-ups, as the start region itself is; no learner
/// sees them.
pub fn local_centres(
    kind: TaskKind,
    options: &TaskOptions,
    region: &StartRegion,
    k: usize,
    seed: u64,
) -> Result<Vec<Vec<[f64; 2]>>> {
    if k == 0 {
        return Err(ImitateError::Config("need at least one local cell".into()));
    }
    let task = Task::new(kind, options).map_err(ImitateError::Config)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ CENTRE_SEED);
    let mut points: Vec<Vec<f64>> = Vec::with_capacity(CENTRE_DRAWS);
    let mut tries = 0usize;
    while points.len() < CENTRE_DRAWS {
        tries += 1;
        if tries > 200 * CENTRE_DRAWS {
            return Err(ImitateError::Config(format!(
                "too few starts lie within {} m of {:?}",
                region.radius, region.centres
            )));
        }
        let s = task.sample_start(rng.random());
        let xy: Vec<[f64; 2]> = s
            .poses
            .iter()
            .map(|p| [p.translation.x, p.translation.y])
            .collect();
        if xy
            .iter()
            .zip(&region.centres)
            .all(|(p, c)| (p[0] - c[0]).hypot(p[1] - c[1]) <= region.radius)
        {
            points.push(xy.iter().flatten().copied().collect());
        }
    }
    let centres = kmeans(&points, k, &mut rng);
    Ok(centres
        .into_iter()
        .map(|c| c.chunks(2).map(|p| [p[0], p[1]]).collect())
        .collect())
}

fn dist2(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum()
}

fn nearest(centres: &[Vec<f64>], p: &[f64]) -> usize {
    (0..centres.len())
        .min_by(|&i, &j| dist2(&centres[i], p).total_cmp(&dist2(&centres[j], p)))
        .unwrap_or(0)
}

/// Lloyd's k-means from a k-means++ seeding; an emptied cell keeps its centre.
fn kmeans(points: &[Vec<f64>], k: usize, rng: &mut ChaCha8Rng) -> Vec<Vec<f64>> {
    let mut centres = vec![points[rng.random_range(0..points.len())].clone()];
    while centres.len() < k {
        let d: Vec<f64> = points
            .iter()
            .map(|p| dist2(&centres[nearest(&centres, p)], p))
            .collect();
        let total: f64 = d.iter().sum();
        let mut pick = rng.random::<f64>() * total;
        let mut chosen = points.len() - 1;
        for (i, di) in d.iter().enumerate() {
            if pick < *di {
                chosen = i;
                break;
            }
            pick -= di;
        }
        centres.push(points[chosen].clone());
    }
    for _ in 0..KMEANS_ROUNDS {
        let mut sum = vec![vec![0.0; points[0].len()]; k];
        let mut count = vec![0usize; k];
        for p in points {
            let c = nearest(&centres, p);
            count[c] += 1;
            for (s, v) in sum[c].iter_mut().zip(p) {
                *s += v;
            }
        }
        for c in 0..k {
            if count[c] > 0 {
                centres[c] = sum[c].iter().map(|s| s / count[c] as f64).collect();
            }
        }
    }
    centres
}

/// The global policy fitted to local controllers' mean actions at their samples' states:
/// per step t, K_t and k_t minimise Σ ‖K_t x + k_t − (K_t^i x + k_t^i)‖² over the states x of
/// every local controller i's samples, plus `ridge`·rows·‖K_t‖² on standardised states; Σ_t
/// is the mean of the locals' Σ_t (the exploration they learned with).
pub fn distil(
    locals: &[(&LinearGaussianController, &SampleList)],
    ridge: f64,
) -> Result<LinearGaussianController> {
    let Some((first, _)) = locals.first() else {
        return Err(ImitateError::Config(
            "distillation needs at least one local controller".into(),
        ));
    };
    let (t_len, dx, du) = (first.horizon(), first.dim_x(), first.dim_u());
    for (c, s) in locals {
        if (c.horizon(), c.dim_x(), c.dim_u()) != (t_len, dx, du)
            || s.horizon() != t_len
            || s.dim_x() != dx
            || s.is_empty()
        {
            return Err(ImitateError::Config(
                "local controllers and their samples must share horizon and dimensions".into(),
            ));
        }
    }
    if !(ridge.is_finite() && ridge >= 0.0) {
        return Err(ImitateError::Config(format!(
            "ridge weight must be finite and >= 0, got {ridge}"
        )));
    }
    let zero = DVector::zeros(du);
    let mut gains = Vec::with_capacity(t_len);
    let mut biases = Vec::with_capacity(t_len);
    let mut covs = Vec::with_capacity(t_len);
    for t in 0..t_len {
        let mut xs: Vec<DVector<f64>> = Vec::new();
        let mut us: Vec<DVector<f64>> = Vec::new();
        let mut cov = DMatrix::zeros(du, du);
        for (c, s) in locals {
            for sample in s.samples() {
                let x = sample.x().row(t).transpose();
                us.push(c.act(t, &x, &zero)?);
                xs.push(x);
            }
            cov += c.cov(t);
        }
        let (k, b) = ridge_fit(&xs, &us, ridge)?;
        gains.push(k);
        biases.push(b);
        covs.push(cov / locals.len() as f64);
    }
    Ok(LinearGaussianController::new(gains, biases, covs)?)
}

/// Least squares u ≈ K x + k over the rows, with `ridge`·n·‖K‖² on the states standardised
/// per entry (an entry that does not vary gets no gain: its value goes into k).
fn ridge_fit(
    xs: &[DVector<f64>],
    us: &[DVector<f64>],
    ridge: f64,
) -> Result<(DMatrix<f64>, DVector<f64>)> {
    let n = xs.len();
    let (dx, du) = (xs[0].len(), us[0].len());
    let mean_x = xs.iter().fold(DVector::zeros(dx), |a, x| a + x) / n as f64;
    let mean_u = us.iter().fold(DVector::zeros(du), |a, u| a + u) / n as f64;
    let scale = DVector::from_fn(dx, |i, _| {
        let v = xs.iter().map(|x| (x[i] - mean_x[i]).powi(2)).sum::<f64>() / n as f64;
        if v.sqrt() > 1e-12 { v.sqrt() } else { 0.0 }
    });
    let z = DMatrix::from_fn(n, dx, |r, c| {
        if scale[c] > 0.0 {
            (xs[r][c] - mean_x[c]) / scale[c]
        } else {
            0.0
        }
    });
    let y = DMatrix::from_fn(n, du, |r, c| us[r][c] - mean_u[c]);
    // Entries that never vary get a unit diagonal so the system stays solvable; their rows of
    // z are zero, so their gains come out zero.
    let mut a = z.transpose() * &z;
    for i in 0..dx {
        a[(i, i)] += if scale[i] > 0.0 {
            ridge * n as f64
        } else {
            1.0
        };
    }
    let rhs = z.transpose() * &y;
    let w = a
        .clone()
        .cholesky()
        .map(|c| c.solve(&rhs))
        .or_else(|| a.lu().solve(&rhs))
        .ok_or_else(|| {
            ImitateError::Config(
                "the local controllers' states do not determine a global policy; \
                 give a ridge weight > 0"
                    .into(),
            )
        })?;
    // Back from standardised states: K = wᵀ diag(1/scale), k = ū − K x̄.
    let k = DMatrix::from_fn(du, dx, |r, c| {
        if scale[c] > 0.0 {
            w[(c, r)] / scale[c]
        } else {
            0.0
        }
    });
    let b = mean_u - &k * mean_x;
    Ok((k, b))
}

/// One local controller: its cell's centre, what it learned and the rollouts it learned from.
pub struct Local {
    pub centre: Vec<[f64; 2]>,
    pub spec: RunSpec,
    pub controller: LinearGaussianController,
    pub records: Vec<IterationRecord>,
    pub samples: Vec<SampleList>,
    /// φ's spatial entries of its last iteration's first states, averaged: where its starts
    /// put the objects as perception saw them (what [`nearest_local`] compares with).
    pub start_phi: DVector<f64>,
}

/// What [`learn_wide`] gives: the local controllers and the distilled global policy.
pub struct Wide {
    pub locals: Vec<Local>,
    pub global: LinearGaussianController,
    /// Training rollouts of all local controllers together.
    pub rollouts: usize,
}

/// Mixed into the learning seed of local controller `i`.
fn local_seed(seed: u64, i: usize) -> u64 {
    seed.wrapping_add((i as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

/// φ's spatial entries of a state.
fn spatial_part(layout: &crate::state::StateLayout, x: &DVector<f64>) -> DVector<f64> {
    let p = layout.phi_start();
    DVector::from_iterator(
        layout
            .phi_kinds
            .iter()
            .filter(|k| **k == BlockKind::Spatial)
            .count(),
        layout
            .phi_kinds
            .iter()
            .enumerate()
            .filter(|(_, k)| **k == BlockKind::Spatial)
            .map(|(i, _)| x[p + i]),
    )
}

/// Learns `local.controllers` local controllers over `spec`'s start region (each with
/// `spec.learn`'s budget, on starts within `local.radius` of its cell's centre) and distils
/// the global policy from their last iteration's rollouts. `progress` sees each local's
/// iteration records with the local's index.
pub fn learn_wide(
    spec: &RunSpec,
    local: &LocalConfig,
    progress: &mut dyn FnMut(usize, &IterationRecord),
) -> Result<Wide> {
    local.validate()?;
    let episode = Episode::open(&spec.demo)?;
    let demo_xy = crate::demo::start_xy(episode.meta(), &episode.meta().labels);
    let centres_xy = spec.start_xy.clone().or(demo_xy).ok_or_else(|| {
        ImitateError::Config(
            "local controllers need the demonstration's object placements (a simulated \
             demonstration, or the run's start_xy)"
                .into(),
        )
    })?;
    let region = StartRegion {
        centres: centres_xy,
        radius: spec.start_radius,
    };
    let mut options = spec
        .options
        .clone()
        .unwrap_or_else(|| task_options_of(&episode));
    widen_task_starts(spec.task, &region, &mut options)?;
    let centres = local_centres(
        spec.task,
        &options,
        &region,
        local.controllers,
        spec.learn.seed,
    )?;
    let mut locals = Vec::with_capacity(centres.len());
    let mut rollouts = 0;
    for (i, centre) in centres.into_iter().enumerate() {
        let mut learn = spec.learn.clone();
        learn.seed = local_seed(spec.learn.seed, i);
        let lspec = RunSpec {
            start_xy: Some(centre.clone()),
            start_radius: local.radius,
            options: Some(options.clone()),
            learn,
            ..spec.clone()
        };
        let mut s = setup(&lspec)?;
        let (cost, init) = s.problem(&lspec.learn, lspec.learn.seed)?;
        let (controller, records, samples) =
            learn_keeping_samples(&s.agent, cost, init, &lspec.learn, &mut |r| progress(i, r))?;
        rollouts += records.iter().map(|r| r.rollouts).sum::<usize>();
        let last = samples.last().ok_or_else(|| {
            ImitateError::Config("a local controller needs at least one iteration".into())
        })?;
        let firsts: Vec<DVector<f64>> = last
            .samples()
            .iter()
            .map(|x| spatial_part(&s.layout, &x.x().row(0).transpose()))
            .collect();
        let start_phi = firsts
            .iter()
            .fold(DVector::zeros(firsts[0].len()), |a, v| a + v)
            / firsts.len() as f64;
        locals.push(Local {
            centre,
            spec: lspec,
            controller,
            records,
            samples,
            start_phi,
        });
    }
    let pairs: Vec<(&LinearGaussianController, &SampleList)> = locals
        .iter()
        .filter_map(|l| l.samples.last().map(|s| (&l.controller, s)))
        .collect();
    let global = distil(&pairs, local.ridge)?;
    Ok(Wide {
        locals,
        global,
        rollouts,
    })
}

/// Runs, from each of the first `count` starts of `split`, the mean of the local controller
/// whose starts' φ (spatial entries, as perceived at the first step) lies nearest the start's
/// own: the comparison to the distilled policy that keeps every local controller.
pub fn nearest_local(
    agent: &ImitationAgent,
    locals: &[Local],
    count: usize,
    split: Split,
) -> Result<Vec<RolloutRecord>> {
    if locals.is_empty() {
        return Err(ImitateError::Config("no local controllers".into()));
    }
    (0..count as u64)
        .into_par_iter()
        .map(|i| {
            let start = split.start(i);
            let mut a = agent.clone();
            let x0 = spatial_part(agent.layout(), &a.reset_to(start)?);
            let k = (0..locals.len())
                .min_by(|&p, &q| {
                    (&locals[p].start_phi - &x0)
                        .norm()
                        .total_cmp(&(&locals[q].start_phi - &x0).norm())
                })
                .unwrap_or(0);
            run_mean(agent, &locals[k].controller, start)
        })
        .collect()
}

/// Mean over the steps of a rollout of local controller `local`'s mean from `start` (on
/// `agent`, whose starts must be the local's) of ‖u_global − u_local‖ at the states the local
/// controller visits (metres and radians of the action): how closely the distilled policy
/// reproduces the local's actions on its own starts. Returns the gap and the mean ‖u_local‖,
/// the scale it is to be read against.
pub fn action_gap(
    agent: &ImitationAgent,
    local: &LinearGaussianController,
    global: &LinearGaussianController,
    start: u64,
) -> Result<(f64, f64)> {
    let mut a = agent.clone();
    let mut x = a.reset_to(start)?;
    let zero = DVector::zeros(local.dim_u());
    let (mut gap, mut size) = (0.0, 0.0);
    let steps = local.horizon().saturating_sub(1).max(1);
    for t in 0..local.horizon().saturating_sub(1) {
        let u = local.act(t, &x, &zero)?;
        gap += (global.act(t, &x, &zero)? - &u).norm();
        size += u.norm();
        x = a.step_with(&[u[0], u[1], u[2], u[3]])?;
    }
    Ok((gap / steps as f64, size / steps as f64))
}

/// Over every state of `samples` (a local controller's own rollouts), the mean of
/// ‖u_global − u_local‖ between the two controllers' mean actions, and the mean ‖u_local‖
/// it is to be read against: what the distillation fitted the global policy to.
pub fn sample_gap(
    local: &LinearGaussianController,
    global: &LinearGaussianController,
    samples: &SampleList,
) -> Result<(f64, f64)> {
    let zero = DVector::zeros(local.dim_u());
    let (mut gap, mut size, mut n) = (0.0, 0.0, 0usize);
    for s in samples.samples() {
        for t in 0..local.horizon().min(s.horizon()) {
            let x = s.x().row(t).transpose();
            let u = local.act(t, &x, &zero)?;
            gap += (global.act(t, &x, &zero)? - &u).norm();
            size += u.norm();
            n += 1;
        }
    }
    let n = n.max(1) as f64;
    Ok((gap / n, size / n))
}

/// The local controllers' iteration records merged per iteration (successes and rollouts
/// summed, costs and KL averaged, rollout records in local order): what an experiment's
/// per-update tables read for a run of local controllers.
pub fn merged_records(locals: &[Local]) -> Vec<IterationRecord> {
    let n = locals.iter().map(|l| l.records.len()).min().unwrap_or(0);
    (0..n)
        .map(|it| {
            let rs: Vec<&IterationRecord> = locals.iter().map(|l| &l.records[it]).collect();
            let k = rs.len() as f64;
            IterationRecord {
                iteration: it,
                mean_cost: rs.iter().map(|r| r.mean_cost).sum::<f64>() / k,
                std_cost: rs.iter().map(|r| r.std_cost).sum::<f64>() / k,
                successes: rs.iter().map(|r| r.successes).sum(),
                rollouts: rs.iter().map(|r| r.rollouts).sum(),
                kl_mean: rs.iter().map(|r| r.kl_mean).sum::<f64>() / k,
                model_error: None,
                seconds: rs.iter().map(|r| r.seconds).sum(),
                records: rs.iter().flat_map(|r| r.records.iter().cloned()).collect(),
            }
        })
        .collect()
}

/// What [`save_wide`] writes as [`WIDE_FILE`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WideSummary {
    pub controllers: usize,
    pub local_radius: f64,
    /// Each local cell's centre (every object's x, y).
    pub centres: Vec<Vec<[f64; 2]>>,
    /// Training rollouts of all local controllers together: the method's cost.
    pub rollouts: usize,
    /// Per local controller, the training success of its last iteration.
    pub local_last_success: Vec<f64>,
    /// Per local controller, the mean ‖u_global − u_local‖ and ‖u_local‖ along its mean's
    /// rollout from one of its own starts ([`action_gap`]).
    pub action_gap: Vec<[f64; 2]>,
    /// The same over the states of its last iteration's rollouts ([`sample_gap`]).
    #[serde(default)]
    pub sample_gap: Vec<[f64; 2]>,
    /// Held-out success of [`nearest_local`] on the same starts as the global policy's,
    /// where it was evaluated.
    pub nearest_local_success: Option<f64>,
}

/// The summary of a run of local controllers in its folder.
pub const WIDE_FILE: &str = "wide.json";
/// The held-out rollouts of [`nearest_local`] in a run folder.
pub const NEAREST_LOCAL_FILE: &str = "evaluation-nearest-local.json";

/// Start number (training side) of the start a local's action gap is measured from.
const GAP_START: u64 = 0x4741_5053;

/// Writes each local controller as a run folder `local-<i>` of `dir`, the held-out rollouts of
/// [`nearest_local`] on the first `count` starts of `split` (on `agent`, the wide region's) as
/// [`NEAREST_LOCAL_FILE`] where `evaluate` gives them, and the [`WideSummary`] as
/// [`WIDE_FILE`].
pub fn save_wide(
    dir: &std::path::Path,
    agent: &ImitationAgent,
    wide: &Wide,
    evaluate: Option<(usize, Split)>,
) -> Result<WideSummary> {
    let mut gaps = Vec::with_capacity(wide.locals.len());
    let mut in_sample = Vec::with_capacity(wide.locals.len());
    for (i, l) in wide.locals.iter().enumerate() {
        crate::run::save_run(
            &dir.join(format!("local-{i}")),
            &l.spec,
            &l.controller,
            &l.records,
        )?;
        let s = setup(&l.spec)?;
        let (g, u) = action_gap(&s.agent, &l.controller, &wide.global, GAP_START)?;
        gaps.push([g, u]);
        if let Some(last) = l.samples.last() {
            let (g, u) = sample_gap(&l.controller, &wide.global, last)?;
            in_sample.push([g, u]);
        }
    }
    let nearest_local_success = match evaluate {
        Some((count, split)) => {
            let nearest = nearest_local(agent, &wide.locals, count, split)?;
            dreamitate_core::io::write_json(&dir.join(NEAREST_LOCAL_FILE), &nearest)?;
            let passed = nearest
                .iter()
                .filter(|r| r.verdict.as_ref().is_some_and(|v| v.success))
                .count();
            Some(passed as f64 / count.max(1) as f64)
        }
        None => None,
    };
    let summary = WideSummary {
        controllers: wide.locals.len(),
        local_radius: wide.locals.first().map_or(0.0, |l| l.spec.start_radius),
        centres: wide.locals.iter().map(|l| l.centre.clone()).collect(),
        rollouts: wide.rollouts,
        local_last_success: wide
            .locals
            .iter()
            .map(|l| {
                l.records
                    .last()
                    .map_or(f64::NAN, IterationRecord::success_rate)
            })
            .collect(),
        action_gap: gaps,
        sample_gap: in_sample,
        nearest_local_success,
    };
    dreamitate_core::io::write_json(&dir.join(WIDE_FILE), &summary)?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use dreamitate_pilqr::Sample;

    fn controller(k: &DMatrix<f64>, b: &DVector<f64>, t_len: usize) -> LinearGaussianController {
        LinearGaussianController::new(
            vec![k.clone(); t_len],
            vec![b.clone(); t_len],
            vec![DMatrix::identity(k.nrows(), k.nrows()) * 1e-3; t_len],
        )
        .unwrap()
    }

    fn samples(rng: &mut ChaCha8Rng, centre: f64, n: usize, t_len: usize, dx: usize) -> SampleList {
        SampleList::new(
            (0..n)
                .map(|_| {
                    let x = DMatrix::from_fn(t_len, dx, |_, _| centre + rng.random::<f64>() - 0.5);
                    Sample::new(x, DMatrix::zeros(t_len, 2), DMatrix::zeros(t_len, 2)).unwrap()
                })
                .collect(),
        )
        .unwrap()
    }

    /// Local controllers that all follow one linear policy, on states around different
    /// centres: the distilled policy is that policy (to 1e-9 with no ridge).
    #[test]
    fn the_global_fit_is_exact_when_the_locals_agree() {
        let (t_len, dx) = (3, 4);
        let k = DMatrix::from_row_slice(2, dx, &[1.0, -2.0, 0.5, 0.0, 0.3, 0.0, -1.0, 2.0]);
        let b = DVector::from_row_slice(&[0.1, -0.2]);
        let c = controller(&k, &b, t_len);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (s1, s2) = (
            samples(&mut rng, -1.0, 4, t_len, dx),
            samples(&mut rng, 2.0, 4, t_len, dx),
        );
        let g = distil(&[(&c, &s1), (&c, &s2)], 0.0).unwrap();
        for t in 0..t_len {
            assert!((g.gain(t) - &k).abs().max() < 1e-9, "{}", g.gain(t));
            assert!((g.bias(t) - &b).abs().max() < 1e-9, "{}", g.bias(t));
            assert!((g.cov(t) - c.cov(t)).abs().max() < 1e-15);
        }
        // An entry that never varies gets no gain and the fit stays defined.
        let flat = SampleList::new(
            s1.samples()
                .iter()
                .map(|s| {
                    let mut x = s.x().clone();
                    x.column_mut(3).fill(0.7);
                    Sample::new(x, s.u().clone(), s.noise().clone()).unwrap()
                })
                .collect(),
        )
        .unwrap();
        let g = distil(&[(&c, &flat)], 0.0).unwrap();
        assert_eq!(g.gain(0)[(0, 3)], 0.0);
        let x = flat.samples()[0].x().row(1).transpose();
        let zero = DVector::zeros(2);
        let e = (g.act(1, &x, &zero).unwrap() - c.act(1, &x, &zero).unwrap()).norm();
        assert!(e < 1e-9, "{e}");
    }

    /// Two local controllers that disagree: the fit is the least-squares compromise, whose
    /// action at each local's mean state lies between the two locals' there.
    #[test]
    fn disagreeing_locals_are_averaged_and_bad_input_is_refused() {
        let (t_len, dx) = (2, 3);
        let k = DMatrix::zeros(2, dx);
        let a = controller(&k, &DVector::from_row_slice(&[1.0, 0.0]), t_len);
        let b = controller(&k, &DVector::from_row_slice(&[3.0, 0.0]), t_len);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let (sa, sb) = (
            samples(&mut rng, 0.0, 5, t_len, dx),
            samples(&mut rng, 0.0, 5, t_len, dx),
        );
        let g = distil(&[(&a, &sa), (&b, &sb)], 1e3).unwrap();
        // A heavy ridge leaves only the bias: the mean of the two locals' actions.
        assert!((g.bias(0)[0] - 2.0).abs() < 1e-3, "{}", g.bias(0));
        assert!(distil(&[], 0.0).is_err());
        assert!(distil(&[(&a, &sa)], f64::NAN).is_err());
        assert!(distil(&[(&a, &sa)], -1.0).is_err());
        let wrong = samples(&mut rng, 0.0, 2, t_len, dx + 1);
        assert!(distil(&[(&a, &wrong)], 0.0).is_err());
    }

    #[test]
    fn bad_local_settings_are_clear_errors() {
        let ok = LocalConfig::default();
        ok.validate().unwrap();
        let e = LocalConfig {
            controllers: 0,
            ..ok
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("at least 1"), "{e}");
        for r in [0.0, -0.1, f64::NAN, f64::INFINITY, 0.5] {
            let e = LocalConfig { radius: r, ..ok }.validate();
            assert!(e.is_err(), "radius {r}");
        }
        assert!(
            LocalConfig {
                ridge: f64::NAN,
                ..ok
            }
            .validate()
            .is_err()
        );
    }

    /// Cells of a 20 cm region: k distinct centres, each inside the region, and a region the
    /// task's starts never reach is an error rather than a hang.
    #[test]
    fn cells_split_the_wide_region_and_an_empty_one_is_an_error() {
        let options = TaskOptions {
            start_radius: Some(0.25),
            ..TaskOptions::default()
        };
        let task = Task::new(TaskKind::BlockOnBlock, &options).unwrap();
        let region = StartRegion {
            centres: task.nominal.clone(),
            radius: 0.2,
        };
        let c = local_centres(TaskKind::BlockOnBlock, &options, &region, 4, 0).unwrap();
        assert_eq!(c.len(), 4);
        for cell in &c {
            for (p, n) in cell.iter().zip(&region.centres) {
                assert!((p[0] - n[0]).hypot(p[1] - n[1]) <= 0.2);
            }
        }
        let flat: Vec<Vec<f64>> = c
            .iter()
            .map(|v| v.iter().flatten().copied().collect())
            .collect();
        for i in 0..4 {
            for j in 0..i {
                assert!(dist2(&flat[i], &flat[j]).sqrt() > 0.03, "{i} {j}");
            }
        }
        assert_eq!(
            local_centres(TaskKind::BlockOnBlock, &options, &region, 4, 0).unwrap(),
            c,
            "seeded"
        );
        let far = StartRegion {
            centres: vec![[5.0, 5.0]; 2],
            radius: 0.01,
        };
        assert!(local_centres(TaskKind::BlockOnBlock, &options, &far, 2, 0).is_err());
    }

    #[test]
    fn only_a_region_wider_than_the_tasks_widens_its_starts() {
        let task = Task::new(TaskKind::BlockOnBlock, &TaskOptions::default()).unwrap();
        let mut options = TaskOptions::default();
        let narrow = StartRegion {
            centres: task.nominal.clone(),
            radius: 0.1,
        };
        widen_task_starts(TaskKind::BlockOnBlock, &narrow, &mut options).unwrap();
        assert_eq!(options, TaskOptions::default());
        let shifted = StartRegion {
            centres: task.nominal.iter().map(|n| [n[0] + 0.03, n[1]]).collect(),
            radius: 0.2,
        };
        widen_task_starts(TaskKind::BlockOnBlock, &shifted, &mut options).unwrap();
        assert!((options.start_radius.unwrap() - 0.23).abs() < 1e-12);
        assert!(needs_visible_starts(&options));
        assert!(!needs_visible_starts(&TaskOptions::default()));
        // Options without a radius write no key, as before the field existed.
        let json = serde_json::to_value(TaskOptions::default()).unwrap();
        assert!(json.get("start_radius").is_none(), "{json}");
        for bad in [0.0, -0.1, f64::NAN, 0.5] {
            let o = TaskOptions {
                start_radius: Some(bad),
                ..TaskOptions::default()
            };
            let e = Task::new(TaskKind::BlockOnBlock, &o)
                .map(|_| ())
                .unwrap_err();
            assert!(e.contains("start radius"), "{bad}: {e}");
        }
    }
}

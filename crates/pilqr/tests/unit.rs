//! Checks of the building blocks against independent computations, and bad input.

use std::sync::Arc;

use dreamitate_pilqr::algorithm::{Agent, DynamicsParams, Hyperparams, Learner, Method, rollouts};
use dreamitate_pilqr::cost::{
    Cost, CostExpansion, QuadraticCost, SmoothL1Cost, SmoothL1Params, SumCost,
};
use dreamitate_pilqr::dynamics::{
    GmmPrior, GmmPriorParams, InitialState, LinearDynamics, fit_dynamics,
};
use dreamitate_pilqr::systems::{PointMass, point_mass_problem};
use dreamitate_pilqr::traj_opt::{LqrParams, TrajInfo, approximated_cost, backward};
use dreamitate_pilqr::{
    ControllerData, InitLqrParams, LinearGaussianController, PilqrError, Sample, SampleList,
};
use nalgebra::{DMatrix, DVector};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

fn random_matrix(r: usize, c: usize, scale: f64, rng: &mut ChaCha8Rng) -> DMatrix<f64> {
    DMatrix::from_fn(r, c, |_, _| scale * gauss(rng))
}

/// Central-difference check of lx, lu, lxx, luu, lux for one cost at random points.
fn check_derivatives(cost: &dyn Cost, t_len: usize, dx: usize, du: usize, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let x = random_matrix(t_len, dx, 1.0, &mut rng);
    let u = random_matrix(t_len, du, 1.0, &mut rng);
    let e = cost.eval(&x, &u).unwrap();
    let h = 1e-5;
    let eval = |x: &DMatrix<f64>, u: &DMatrix<f64>| -> CostExpansion { cost.eval(x, u).unwrap() };
    for t in 0..t_len {
        for i in 0..dx + du {
            let (mut xp, mut up, mut xm, mut um) = (x.clone(), u.clone(), x.clone(), u.clone());
            if i < dx {
                xp[(t, i)] += h;
                xm[(t, i)] -= h;
            } else {
                up[(t, i - dx)] += h;
                um[(t, i - dx)] -= h;
            }
            let (ep, em) = (eval(&xp, &up), eval(&xm, &um));
            let grad = (ep.l[t] - em.l[t]) / (2.0 * h);
            let analytic = if i < dx {
                e.lx[(t, i)]
            } else {
                e.lu[(t, i - dx)]
            };
            assert!(
                (grad - analytic).abs() < 1e-5 * (1.0 + grad.abs()),
                "gradient t={t} i={i}: {grad} vs {analytic}"
            );
            for j in 0..dx + du {
                let g = |e: &CostExpansion| {
                    if j < dx {
                        e.lx[(t, j)]
                    } else {
                        e.lu[(t, j - dx)]
                    }
                };
                let hess = (g(&ep) - g(&em)) / (2.0 * h);
                let analytic = match (i < dx, j < dx) {
                    (true, true) => e.lxx[t][(i, j)],
                    (false, false) => e.luu[t][(i - dx, j - dx)],
                    (true, false) => e.lux[t][(j - dx, i)],
                    (false, true) => e.lux[t][(i - dx, j)],
                };
                assert!(
                    (hess - analytic).abs() < 1e-4 * (1.0 + hess.abs()),
                    "Hessian t={t} ({i},{j}): {hess} vs {analytic}"
                );
            }
        }
    }
}

#[test]
fn cost_derivatives_match_finite_differences() {
    let (t_len, dx, du) = (3, 5, 2);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let target = random_matrix(t_len, 3, 1.0, &mut rng);
    let l1 = SmoothL1Cost::new(
        dx,
        du,
        vec![0, 2, 4],
        DVector::from_vec(vec![1.0, 0.5, 2.0]),
        target,
        DVector::from_vec(vec![1.0, 2.0, 0.5]),
        SmoothL1Params {
            alpha: 0.3,
            beta: 1.0,
            gamma: 0.1,
        },
    )
    .unwrap();
    check_derivatives(&l1, t_len, dx, du, 1);
    let q = random_matrix(dx, dx, 1.0, &mut rng);
    let q = &q * q.transpose();
    let r = DMatrix::identity(du, du) * 0.3;
    let quad = QuadraticCost::new(
        q,
        r,
        random_matrix(t_len, dx, 1.0, &mut rng),
        DVector::from_element(t_len, 1.5),
    )
    .unwrap();
    check_derivatives(&quad, t_len, dx, du, 2);
    let sum = SumCost::new(
        dx,
        du,
        vec![(2.0, Arc::new(l1) as Arc<dyn Cost>), (0.5, Arc::new(quad))],
    )
    .unwrap();
    check_derivatives(&sum, t_len, dx, du, 3);
}

#[test]
fn smooth_l1_value_is_the_papers_formula() {
    let c = SmoothL1Cost::new(
        2,
        1,
        vec![0, 1],
        DVector::from_vec(vec![1.0, 2.0]),
        DMatrix::from_row_slice(1, 2, &[0.5, -1.0]),
        DVector::from_element(1, 1.0),
        SmoothL1Params::default(),
    )
    .unwrap();
    let e = c
        .eval(
            &DMatrix::from_row_slice(1, 2, &[1.5, 0.0]),
            &DMatrix::zeros(1, 1),
        )
        .unwrap();
    let sq: f64 = 1.0 + 4.0; // Δ = (1·1.0, 2·1.0)
    let expected = 1e-3 * 0.5 * sq + (sq + 1e-6).sqrt();
    assert!((e.l[0] - expected).abs() < 1e-12);
}

/// A linear system x' = A x + B u + c with cost ½xᵀQx + qᵀx + ½uᵀRu, and its [`TrajInfo`].
struct Linear {
    info: TrajInfo,
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    c: DVector<f64>,
    q: DMatrix<f64>,
    qv: DVector<f64>,
    r: DMatrix<f64>,
}

fn linear_problem(t_len: usize, dx: usize, du: usize, seed: u64) -> Linear {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let a = DMatrix::identity(dx, dx) + random_matrix(dx, dx, 0.1, &mut rng);
    let b = random_matrix(dx, du, 0.5, &mut rng);
    let c = DVector::from_fn(dx, |_, _| 0.1 * gauss(&mut rng));
    let qh = random_matrix(dx, dx, 1.0, &mut rng);
    let q = &qh * qh.transpose() + DMatrix::identity(dx, dx);
    let qv = DVector::from_fn(dx, |_, _| gauss(&mut rng));
    let r = DMatrix::identity(du, du) * 0.5;
    let mut fm = DMatrix::zeros(dx, dx + du);
    fm.columns_mut(0, dx).copy_from(&a);
    fm.columns_mut(dx, du).copy_from(&b);
    let mut cm = DMatrix::zeros(dx + du, dx + du);
    cm.view_mut((0, 0), (dx, dx)).copy_from(&q);
    cm.view_mut((dx, dx), (du, du)).copy_from(&r);
    let mut cv = DVector::zeros(dx + du);
    cv.rows_mut(0, dx).copy_from(&qv);
    let dynamics = LinearDynamics::new(
        vec![fm; t_len],
        vec![c.clone(); t_len],
        vec![DMatrix::identity(dx, dx) * 1e-4; t_len],
    )
    .unwrap();
    let info = TrajInfo {
        dynamics,
        x0: InitialState {
            mean: DVector::from_element(dx, 0.5),
            cov: DMatrix::identity(dx, dx) * 0.01,
        },
        cc: vec![0.0; t_len],
        cv: vec![cv; t_len],
        cm: vec![cm; t_len],
    };
    Linear {
        info,
        a,
        b,
        c,
        q,
        qv,
        r,
    }
}

#[test]
fn lqr_without_kl_bound_equals_the_riccati_solution() {
    let (t_len, dx, du) = (15, 4, 2);
    let Linear {
        info,
        a,
        b,
        c,
        q,
        qv,
        r,
    } = linear_problem(t_len, dx, du, 5);
    let prev =
        LinearGaussianController::from_mean_actions(&DMatrix::zeros(t_len, du), dx, 1.0).unwrap();
    let (ctrl, _) = backward(&prev, &info, &vec![1e-12; t_len], &LqrParams::default()).unwrap();
    // Discrete-time Riccati recursion for the affine problem, written out independently.
    let mut p = DMatrix::<f64>::zeros(dx, dx);
    let mut pv = DVector::<f64>::zeros(dx);
    for t in (0..t_len).rev() {
        let (gain, ff) = if t == t_len - 1 {
            (DMatrix::zeros(du, dx), DVector::zeros(du))
        } else {
            let quu = &r + b.transpose() * &p * &b;
            let qux = b.transpose() * &p * &a;
            let qu = b.transpose() * (&pv + &p * &c);
            let inv = quu.try_inverse().unwrap();
            (-&inv * &qux, -&inv * &qu)
        };
        let max_k = (ctrl.gain(t) - &gain).abs().max();
        let max_ff = (ctrl.bias(t) - &ff).abs().max();
        assert!(
            max_k < 1e-6 && max_ff < 1e-6,
            "step {t}: |ΔK| {max_k:e}, |Δk| {max_ff:e}"
        );
        if t == t_len - 1 {
            p = q.clone();
            pv = qv.clone();
        } else {
            let quu = &r + b.transpose() * &p * &b;
            let qux = b.transpose() * &p * &a;
            let qu = b.transpose() * (&pv + &p * &c);
            let inv = quu.try_inverse().unwrap();
            let new_p = &q + a.transpose() * &p * &a - qux.transpose() * &inv * &qux;
            pv = &qv + a.transpose() * (&pv + &p * &c) - qux.transpose() * &inv * qu;
            p = new_p;
        }
    }
}

#[test]
fn kl_matches_the_gaussian_formula_and_vanishes_for_equal_controllers() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (t_len, dx, du) = (2, 3, 2);
    let mk = |rng: &mut ChaCha8Rng| {
        let l = random_matrix(du, du, 0.5, rng) + DMatrix::identity(du, du);
        LinearGaussianController::new(
            vec![random_matrix(du, dx, 1.0, rng); t_len],
            vec![random_matrix(du, 1, 1.0, rng).column(0).into_owned(); t_len],
            vec![&l * l.transpose(); t_len],
        )
        .unwrap()
    };
    let (p, q) = (mk(&mut rng), mk(&mut rng));
    let mu = vec![DVector::from_element(dx, 0.3); t_len];
    let sig = vec![DMatrix::identity(dx, dx) * 0.2; t_len];
    assert!(
        p.kl_divergence(&p, &mu, &sig)
            .unwrap()
            .iter()
            .all(|k| k.abs() < 1e-12)
    );
    // Monte-Carlo estimate of E_x KL(p(.|x) || q(.|x)) with the closed-form Gaussian KL.
    let kl = p.kl_divergence(&q, &mu, &sig).unwrap()[0];
    let qi = q.cov(0).clone().try_inverse().unwrap();
    let mut mc = 0.0;
    let n = 20000;
    for _ in 0..n {
        let x = &mu[0]
            + sig[0].clone().cholesky().unwrap().l() * DVector::from_fn(dx, |_, _| gauss(&mut rng));
        let d = (q.gain(0) * &x + q.bias(0)) - (p.gain(0) * &x + p.bias(0));
        mc += 0.5
            * ((&qi * p.cov(0)).trace() - du as f64
                + d.dot(&(&qi * &d))
                + (q.cov(0).determinant() / p.cov(0).determinant()).ln());
    }
    mc /= n as f64;
    assert!(
        (kl - mc).abs() < 0.02 * mc.max(1.0),
        "KL {kl} vs Monte-Carlo {mc}"
    );
}

/// Samples of a random stable linear system with process noise `w_std`, random actions.
fn linear_samples(
    n: usize,
    t_len: usize,
    dx: usize,
    du: usize,
    w_std: f64,
    sys_seed: u64,
    seed: u64,
) -> (SampleList, DMatrix<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(sys_seed);
    let a = DMatrix::identity(dx, dx) * 0.9 + random_matrix(dx, dx, 0.05, &mut rng);
    let b = random_matrix(dx, du, 0.5, &mut rng);
    let mut f = DMatrix::zeros(dx, dx + du);
    f.columns_mut(0, dx).copy_from(&a);
    f.columns_mut(dx, du).copy_from(&b);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let samples = (0..n)
        .map(|_| {
            let mut x = DMatrix::zeros(t_len, dx);
            let u = random_matrix(t_len, du, 1.0, &mut rng);
            let mut xt = DVector::from_fn(dx, |_, _| gauss(&mut rng));
            for t in 0..t_len {
                x.set_row(t, &xt.transpose());
                let w = DVector::from_fn(dx, |_, _| w_std * gauss(&mut rng));
                xt = &a * &xt + &b * u.row(t).transpose() + w;
            }
            Sample::new(x, u.clone(), u).unwrap()
        })
        .collect();
    (SampleList::new(samples).unwrap(), f)
}

#[test]
fn dynamics_fit_recovers_a_linear_system() {
    let (samples, f) = linear_samples(100, 10, 4, 2, 1e-4, 1, 2);
    let ls = fit_dynamics(&samples, None, 1e-6).unwrap();
    let mut prior = GmmPrior::new(GmmPriorParams::default(), 0).unwrap();
    prior.update(&samples).unwrap();
    let gmm = fit_dynamics(&samples, Some(&prior), 1e-6).unwrap();
    for t in 0..9 {
        for d in [&ls, &gmm] {
            let err = (d.fm(t) - &f).abs().max();
            assert!(err < 1e-3, "step {t}: max |F − F_true| = {err:e}");
            assert!(d.fv(t).abs().max() < 1e-3);
        }
    }
}

#[test]
fn gmm_prior_beats_plain_regression_with_fewer_samples_than_states() {
    let (dx, du, t_len) = (12, 3, 40);
    let (train, _) = linear_samples(8, t_len, dx, du, 0.01, 4, 5);
    let (test, _) = linear_samples(50, t_len, dx, du, 0.01, 4, 6);
    let ls = fit_dynamics(&train, None, 1e-6).unwrap();
    let mut prior = GmmPrior::new(GmmPriorParams::default(), 0).unwrap();
    prior.update(&train).unwrap();
    let gmm = fit_dynamics(&train, Some(&prior), 1e-6).unwrap();
    let err = |d: &LinearDynamics| {
        let mut e = 0.0;
        for s in test.samples() {
            for t in 0..t_len - 1 {
                let pred = d.predict(t, &s.x().row(t).transpose(), &s.u().row(t).transpose());
                e += (pred - s.x().row(t + 1).transpose()).norm_squared();
            }
        }
        e / (test.len() * (t_len - 1)) as f64
    };
    let (e_ls, e_gmm) = (err(&ls), err(&gmm));
    println!("held-out squared error: least squares {e_ls:.4}, GMM prior {e_gmm:.4}");
    assert!(
        e_gmm < 0.5 * e_ls,
        "GMM prior {e_gmm} vs least squares {e_ls}"
    );
}

#[test]
fn init_lqr_holds_the_initial_state() {
    let x0 = DVector::from_vec(vec![0.3, -0.2, 0.0, 0.0, 1.0]);
    let c = LinearGaussianController::init_lqr(
        &InitLqrParams {
            init_var: 2.0,
            ..Default::default()
        },
        &x0,
        2,
        10,
    )
    .unwrap();
    for t in 0..10 {
        let u = c.act(t, &x0, &DVector::zeros(2)).unwrap();
        assert!(u.norm() < 1e-9, "step {t}: u = {u}");
        // The last action affects no costed state, so only earlier steps have feedback.
        if t < 9 {
            assert!(
                c.gain(t)[(0, 0)] < 0.0,
                "step {t}: position feedback must restore"
            );
        }
    }
    let far = DVector::from_vec(vec![1.3, -0.2, 0.0, 0.0, 1.0]);
    assert!(c.act(0, &far, &DVector::zeros(2)).unwrap()[0] < 0.0);
}

#[test]
fn same_seed_gives_the_same_controller_on_any_thread_count() {
    let learn = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let p = point_mass_problem().unwrap();
            let mut l = Learner::new(
                Hyperparams {
                    seed: 4,
                    ..Hyperparams::default()
                },
                p.cost,
                p.init,
            )
            .unwrap();
            for it in 0..2 {
                let s = rollouts(&p.agent, l.controller(), 20, 11, it).unwrap();
                l.iterate(&s).unwrap();
            }
            (0..100)
                .map(|t| l.controller().bias(t).clone())
                .collect::<Vec<_>>()
        })
    };
    assert_eq!(learn(1), learn(2));
}

#[test]
fn bad_samples_are_rejected_with_clear_errors() {
    let ok = || {
        (
            DMatrix::zeros(5, 3),
            DMatrix::zeros(5, 2),
            DMatrix::zeros(5, 2),
        )
    };
    let (x, u, n) = ok();
    let mut bad = x.clone();
    bad[(2, 1)] = f64::NAN;
    assert!(matches!(
        Sample::new(bad, u.clone(), n.clone()),
        Err(PilqrError::NonFinite(_))
    ));
    let mut bad_u = u.clone();
    bad_u[(0, 0)] = f64::INFINITY;
    assert!(matches!(
        Sample::new(x.clone(), bad_u, n.clone()),
        Err(PilqrError::NonFinite(_))
    ));
    assert!(matches!(
        Sample::new(x.clone(), DMatrix::zeros(4, 2), n.clone()),
        Err(PilqrError::Dimension { .. })
    ));
    let s = Sample::new(x.clone(), u.clone(), n.clone()).unwrap();
    assert!(matches!(
        s.clone().with_cost(DVector::from_element(5, f64::NAN)),
        Err(PilqrError::NonFinite(_))
    ));
    assert!(matches!(
        s.clone().with_cost(DVector::zeros(4)),
        Err(PilqrError::Dimension { .. })
    ));
    let other = Sample::new(DMatrix::zeros(5, 4), u, n).unwrap();
    assert!(matches!(
        SampleList::new(vec![s, other]),
        Err(PilqrError::Dimension { .. })
    ));
    assert!(matches!(
        SampleList::new(vec![]),
        Err(PilqrError::TooFewSamples(_))
    ));
}

#[test]
fn bad_iterations_are_errors_and_leave_the_learner_usable() {
    let p = point_mass_problem().unwrap();
    let mut l = Learner::new(Hyperparams::default(), p.cost, p.init).unwrap();
    // Wrong state dimension.
    let wrong = SampleList::new(vec![
        Sample::new(
            DMatrix::zeros(100, 3),
            DMatrix::zeros(100, 2),
            DMatrix::zeros(100, 2)
        )
        .unwrap();
        3
    ])
    .unwrap();
    assert!(matches!(
        l.iterate(&wrong),
        Err(PilqrError::Dimension { .. })
    ));
    // A single sample.
    let one = rollouts(&p.agent, l.controller(), 1, 0, 0).unwrap();
    assert!(matches!(l.iterate(&one), Err(PilqrError::TooFewSamples(_))));
    // Measured costs that are non-finite cannot enter; finite ones are used.
    let good = rollouts(&p.agent, l.controller(), 20, 0, 0).unwrap();
    let stats = l.iterate(&good).unwrap();
    assert!(stats.mean_cost.is_finite());
    assert_eq!(l.iteration(), 1);
}

#[test]
fn too_few_samples_for_the_prior_is_an_error() {
    // Two 3-step trajectories give 4 points for a 22-dimensional GMM.
    let (samples, _) = linear_samples(2, 3, 10, 2, 0.01, 1, 1);
    let mut prior = GmmPrior::new(GmmPriorParams::default(), 0).unwrap();
    assert!(matches!(
        prior.update(&samples),
        Err(PilqrError::TooFewSamples(_))
    ));
}

#[test]
fn singular_data_gives_a_regularised_finite_fit() {
    // Identical trajectories with constant actions: the (x, u) covariance is zero.
    let s = Sample::new(
        DMatrix::from_element(6, 3, 0.5),
        DMatrix::from_element(6, 2, 0.1),
        DMatrix::zeros(6, 2),
    )
    .unwrap();
    let samples = SampleList::new(vec![s; 4]).unwrap();
    let d = fit_dynamics(&samples, None, 1e-6).unwrap();
    assert!((0..6).all(|t| d.fm(t).iter().all(|v| v.is_finite())));
    let d0 = fit_dynamics(&samples, None, 0.0).unwrap();
    assert!((0..6).all(|t| d0.fm(t).iter().all(|v| v.is_finite())));
}

#[test]
fn non_positive_definite_covariance_and_nan_cost_are_errors() {
    let bad = LinearGaussianController::new(
        vec![DMatrix::zeros(1, 2)],
        vec![DVector::zeros(1)],
        vec![DMatrix::from_element(1, 1, -1.0)],
    );
    assert!(matches!(bad, Err(PilqrError::NotPositiveDefinite(_))));
    let nan_gain = LinearGaussianController::new(
        vec![DMatrix::from_element(1, 2, f64::NAN)],
        vec![DVector::zeros(1)],
        vec![DMatrix::identity(1, 1)],
    );
    assert!(matches!(nan_gain, Err(PilqrError::NonFinite(_))));

    /// A cost that is NaN away from the origin.
    struct NanCost;
    impl Cost for NanCost {
        fn eval(
            &self,
            x: &DMatrix<f64>,
            u: &DMatrix<f64>,
        ) -> dreamitate_pilqr::Result<CostExpansion> {
            let mut e = CostExpansion::zeros(x.nrows(), x.ncols(), u.ncols());
            e.l[0] = f64::NAN;
            Ok(e)
        }
    }
    let p = point_mass_problem().unwrap();
    let mut l = Learner::new(
        Hyperparams {
            method: Method::Pi2,
            ..Hyperparams::default()
        },
        NanCost,
        p.init,
    )
    .unwrap();
    let s = rollouts(&p.agent, l.controller(), 5, 0, 0).unwrap();
    assert!(matches!(l.iterate(&s), Err(PilqrError::NonFinite(_))));
}

#[test]
fn exploding_agent_is_an_error_not_a_nan_sample() {
    /// A point mass whose state blows up to infinity.
    #[derive(Clone)]
    struct Exploding(PointMass);
    impl Agent for Exploding {
        fn dims(&self) -> (usize, usize) {
            (4, 2)
        }
        fn reset(&mut self, rng: &mut ChaCha8Rng) -> dreamitate_pilqr::Result<DVector<f64>> {
            self.0.reset(rng)
        }
        fn step(&mut self, u: &DVector<f64>) -> dreamitate_pilqr::Result<DVector<f64>> {
            Ok(self.0.step(u)?.map(|v| v * 1e300 * 1e300))
        }
    }
    let p = point_mass_problem().unwrap();
    let agent = Exploding(p.agent.clone());
    assert!(matches!(
        rollouts(&agent, &p.init, 3, 0, 0),
        Err(PilqrError::NonFinite(_))
    ));
}

#[test]
fn controller_from_mean_actions_replays_them() {
    let actions = DMatrix::from_row_slice(3, 2, &[1.0, -1.0, 0.5, 0.0, -0.2, 2.0]);
    let c = LinearGaussianController::from_mean_actions(&actions, 4, 0.25).unwrap();
    for t in 0..3 {
        let u = c
            .act(t, &DVector::from_element(4, 7.0), &DVector::zeros(2))
            .unwrap();
        assert_eq!(u, actions.row(t).transpose());
        assert!((c.chol(t)[(0, 0)] - 0.5).abs() < 1e-12);
    }
    assert!(matches!(
        LinearGaussianController::from_mean_actions(&actions, 4, 0.0),
        Err(PilqrError::InvalidParameter(_))
    ));
    assert!(matches!(
        c.act(0, &DVector::zeros(3), &DVector::zeros(2)),
        Err(PilqrError::Dimension { .. })
    ));
}

#[test]
fn measured_sample_costs_override_the_cost_model() {
    let p = point_mass_problem().unwrap();
    let mut l = Learner::new(Hyperparams::default(), p.cost, p.init).unwrap();
    let s = rollouts(&p.agent, l.controller(), 10, 0, 0).unwrap();
    let measured: Vec<Sample> = s
        .samples()
        .iter()
        .map(|x| {
            x.clone()
                .with_cost(DVector::from_element(100, 0.01))
                .unwrap()
        })
        .collect();
    let stats = l.iterate(&SampleList::new(measured).unwrap()).unwrap();
    assert!(
        (stats.mean_cost - 1.0).abs() < 1e-9,
        "mean cost {}",
        stats.mean_cost
    );
}

#[test]
fn controller_round_trips_through_json_and_bad_files_are_clear_errors() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (t_len, dx, du) = (4, 3, 2);
    let cov = |rng: &mut ChaCha8Rng| {
        let a = random_matrix(du, du, 1.0, rng);
        &a * a.transpose() + DMatrix::identity(du, du) * 0.1
    };
    let c = LinearGaussianController::new(
        (0..t_len)
            .map(|_| random_matrix(du, dx, 1.0, &mut rng))
            .collect(),
        (0..t_len)
            .map(|_| random_matrix(du, 1, 1.0, &mut rng).column(0).into_owned())
            .collect(),
        (0..t_len).map(|_| cov(&mut rng)).collect(),
    )
    .unwrap();
    let json = serde_json::to_string(&c).unwrap();
    let back: LinearGaussianController = serde_json::from_str(&json).unwrap();
    assert_eq!(
        (back.horizon(), back.dim_x(), back.dim_u()),
        (t_len, dx, du)
    );
    let close = |a: &DMatrix<f64>, b: &DMatrix<f64>| {
        a.iter()
            .zip(b.iter())
            .all(|(x, y)| (x - y).abs() <= 1e-15 * x.abs().max(1.0))
    };
    for t in 0..t_len {
        assert!(close(c.gain(t), back.gain(t)), "K_{t}");
        assert!(close(c.cov(t), back.cov(t)), "Σ_{t}");
        assert!(close(c.chol(t), back.chol(t)), "L_{t}");
        assert!((c.bias(t) - back.bias(t)).amax() <= 1e-15 * c.bias(t).amax().max(1.0));
    }
    // The stored form names its fields and stores matrices row-major.
    let data: ControllerData = serde_json::from_str(&json).unwrap();
    assert_eq!((data.dim_x, data.dim_u, data.gain.len()), (dx, du, t_len));
    assert_eq!(data.gain[1][1], c.gain(1)[(0, 1)]);

    let load = |d: &ControllerData| {
        serde_json::from_str::<LinearGaussianController>(&serde_json::to_string(d).unwrap())
            .map(|_| ())
            .map_err(|e| e.to_string())
    };
    let mut short_gain = data.clone();
    short_gain.gain[2].pop();
    let err = load(&short_gain).unwrap_err();
    assert!(err.contains("dimension mismatch in stored K_2"), "{err}");
    let mut wrong_du = data.clone();
    wrong_du.dim_u = 3;
    assert!(load(&wrong_du).unwrap_err().contains("dimension mismatch"));
    let mut missing_step = data.clone();
    missing_step.cov.pop();
    assert!(
        load(&missing_step)
            .unwrap_err()
            .contains("controller horizon")
    );
    let mut indefinite = data.clone();
    indefinite.cov[3] = vec![1.0, 2.0, 2.0, 1.0];
    let err = load(&indefinite).unwrap_err();
    assert!(err.contains("positive-definite"), "{err}");
    // JSON has no NaN: a NaN written as null fails to parse; built directly it is rejected.
    let mut nan = data.clone();
    nan.bias[0][1] = f64::NAN;
    assert!(load(&nan).is_err());
    assert!(matches!(
        LinearGaussianController::try_from(nan),
        Err(PilqrError::NonFinite(_))
    ));
}

#[test]
fn singular_data_with_the_gmm_prior_gives_a_finite_fit() {
    // Identical trajectories with constant actions: every GMM cluster and every step's
    // (x, u) covariance is singular but for the regularisation.
    let s = Sample::new(
        DMatrix::from_element(30, 3, 0.5),
        DMatrix::from_element(30, 2, 0.1),
        DMatrix::zeros(30, 2),
    )
    .unwrap();
    let samples = SampleList::new(vec![s; 4]).unwrap();
    let mut prior = GmmPrior::new(GmmPriorParams::default(), 0).unwrap();
    prior.update(&samples).unwrap();
    let d = fit_dynamics(&samples, Some(&prior), 1e-6).unwrap();
    for t in 0..29 {
        assert!(d.fm(t).iter().all(|v| v.is_finite()), "F_{t}");
        let x = DVector::from_element(3, 0.5);
        let u = DVector::from_element(2, 0.1);
        assert!((d.predict(t, &x, &u) - &x).amax() < 1e-6, "step {t}");
    }
}

#[test]
fn prior_rejects_samples_of_another_shape() {
    let (a, _) = linear_samples(6, 10, 3, 2, 0.01, 1, 1);
    let (b, _) = linear_samples(6, 10, 4, 2, 0.01, 1, 1);
    let mut prior = GmmPrior::new(GmmPriorParams::default(), 0).unwrap();
    prior.update(&a).unwrap();
    assert!(matches!(
        prior.update(&b),
        Err(PilqrError::Dimension { .. })
    ));
    // The prior is still usable with the original shape.
    prior.update(&a).unwrap();
}

/// Rollouts of `ctrl` on the exact linear system x' = A x + B u + c from starts far apart
/// (each entry of sample i is offset by 3·(i − 2.5) from the fitted mean 0.5).
fn spread_start_samples(
    ctrl: &LinearGaussianController,
    lin: &Linear,
    n: usize,
    seed: u64,
) -> SampleList {
    let (t_len, dx, du) = (ctrl.horizon(), ctrl.dim_x(), ctrl.dim_u());
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let samples = (0..n)
        .map(|i| {
            let mut xt = DVector::from_fn(dx, |j, _| {
                0.5 + 3.0 * (i as f64 - 2.5) * (j + 1) as f64 / dx as f64
            });
            let noise = random_matrix(t_len, du, 1.0, &mut rng);
            let mut x = DMatrix::zeros(t_len, dx);
            let mut u = DMatrix::zeros(t_len, du);
            for t in 0..t_len {
                let ut = ctrl.act(t, &xt, &noise.row(t).transpose()).unwrap();
                x.set_row(t, &xt.transpose());
                u.set_row(t, &ut.transpose());
                xt = &lin.a * &xt + &lin.b * &ut + &lin.c;
            }
            Sample::new(x, u, noise).unwrap()
        })
        .collect();
    SampleList::new(samples).unwrap()
}

#[test]
fn approximated_cost_replays_each_sample_from_its_own_start() {
    // The model is the system itself and the cost exactly quadratic, so replaying a sample's
    // noise from its own first state retraces it and the model's cost is the true cost: the
    // residual PI² weighs is zero. A replay from the fitted mean start (0.5 in every entry)
    // is off by the cost of the difference in starts, several units here.
    let (t_len, dx, du) = (12, 4, 2);
    let lin = linear_problem(t_len, dx, du, 7);
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let ctrl = LinearGaussianController::new(
        vec![random_matrix(du, dx, 0.1, &mut rng); t_len],
        vec![random_matrix(du, 1, 0.5, &mut rng).column(0).into_owned(); t_len],
        vec![DMatrix::identity(du, du) * 0.3; t_len],
    )
    .unwrap();
    let samples = spread_start_samples(&ctrl, &lin, 6, 9);
    let approx = approximated_cost(&samples, &ctrl, &lin.info).unwrap();
    let info = &lin.info;
    for (i, s) in samples.samples().iter().enumerate() {
        for t in 0..t_len {
            let mut y = DVector::zeros(dx + du);
            y.rows_mut(0, dx).copy_from(&s.x().row(t).transpose());
            y.rows_mut(dx, du).copy_from(&s.u().row(t).transpose());
            let want = info.cc[t] + 0.5 * y.dot(&(&info.cm[t] * &y)) + y.dot(&info.cv[t]);
            assert!(
                (approx[(i, t)] - want).abs() < 1e-8 * (1.0 + want.abs()),
                "sample {i} step {t}: model {} vs true {want}",
                approx[(i, t)]
            );
        }
    }
    // Samples of another state dimension are a clear error, not a replay of the wrong size.
    let (other, _) = linear_samples(3, t_len, dx + 1, du, 0.0, 1, 2);
    assert!(matches!(
        approximated_cost(&other, &ctrl, info),
        Err(PilqrError::Dimension { .. })
    ));
}

#[test]
fn step_size_rule_trusts_an_exact_model_whatever_the_starts() {
    // A linear point mass with starts spread 1 m around the origin, a quadratic cost and a
    // plain least-squares fit: the model explains the cost exactly, so the 'res_percent'
    // rule must double every step's multiplier (ratio < 0.05) on the second iteration.
    // Replaying every sample from the mean start made the spread of the starts look like a
    // model error and halved them instead.
    let t_len = 30;
    let agent = PointMass::new(DVector::zeros(4), 0.05, 1.0).unwrap();
    let target = DMatrix::from_fn(t_len, 4, |_, j| [1.0, 0.5, 0.0, 0.0][j]);
    let q = DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 1.0, 0.0, 0.0]));
    let cost = QuadraticCost::new(
        q,
        DMatrix::identity(2, 2) * 1e-4,
        target,
        DVector::from_element(t_len, 1.0),
    )
    .unwrap();
    let init = LinearGaussianController::init_lqr(
        &InitLqrParams {
            init_var: 5.0,
            dt: agent.dt,
            ..Default::default()
        },
        &agent.x0,
        2,
        t_len,
    )
    .unwrap();
    let params = Hyperparams {
        dynamics: DynamicsParams {
            prior: None,
            ..Default::default()
        },
        ..Default::default()
    };
    let mut learner = Learner::new(params, cost, init).unwrap();
    for iteration in 0..2 {
        let samples = rollouts(&agent, learner.controller(), 20, 3, iteration).unwrap();
        let stats = learner.iterate(&samples).unwrap();
        let want = if iteration == 0 { 1.0 } else { 2.0 };
        assert!(
            stats.step_mult.iter().all(|m| *m == want),
            "iteration {iteration}: step multipliers {:?}",
            stats.step_mult
        );
    }
}

//! The learning checks of the issue on the built-in systems. Curves are printed (run with
//! `--nocapture` to see them).

use dreamitate_pilqr::algorithm::{Hyperparams, IterationStats, Learner, Method, run_iteration};
use dreamitate_pilqr::systems::{Problem, arm_problem, disc_problem, point_mass_problem};
use dreamitate_pilqr::traj_opt::LqrParams;
use dreamitate_pilqr::{Agent, Cost};

fn run<A: Agent, C: Cost>(
    p: Problem<A, C>,
    method: Method,
    n: usize,
    batches: usize,
    seed: u64,
) -> (Vec<IterationStats>, Vec<f64>) {
    let params = Hyperparams {
        method,
        seed,
        ..Hyperparams::default()
    };
    let mut learner = Learner::new(params, p.cost, p.init).expect("learner");
    let mut stats = Vec::new();
    let mut dist = Vec::new();
    for _ in 0..batches {
        let (s, samples) = run_iteration(&mut learner, &p.agent, n, seed).expect("iteration");
        dist.push((p.goal_distance)(&samples));
        stats.push(s);
    }
    (stats, dist)
}

fn costs(stats: &[IterationStats]) -> Vec<f64> {
    stats.iter().map(|s| s.mean_cost).collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn point_mass_cost_falls_tenfold_in_five_iterations() {
    // Six batches of 20 rollouts: the sixth is drawn after five updates.
    let (stats, dist) = run(point_mass_problem().unwrap(), Method::Pilqr, 20, 6, 3);
    let c = costs(&stats);
    println!("point mass PILQR mean cost per batch: {c:.3?}, final distance {dist:.3?}");
    assert!(
        c[5] * 10.0 <= c[0],
        "cost fell only {:.1}x: {c:?}",
        c[0] / c[5]
    );
}

/// Checks every step's KL after the dual search against its bound ε_t: within 10 % where the
/// bound is active. A step is *inactive* when its η ended at the smallest allowed value
/// (`LqrParams::min_eta`) with KL below the bound: even the least constrained LQR step stays
/// that close to the previous controller, so no η can reach the bound and none is needed.
fn assert_kl_meets_every_active_bound(stats: &[IterationStats], label: &str) {
    let min_eta = LqrParams::default().min_eta;
    for s in stats {
        let mut missed = Vec::new();
        for (t, ((kl, eps), eta)) in s.kl_lqr.iter().zip(&s.kl_bound).zip(&s.eta).enumerate() {
            let inactive = *eta <= min_eta && *kl < *eps;
            if !inactive && (kl - eps).abs() > 0.1 * eps {
                missed.push(format!(
                    "step {t}: KL {kl:.4} vs bound {eps:.4} at η {eta:.3e}"
                ));
            }
        }
        assert!(
            missed.is_empty(),
            "{label} iteration {}: {} of {} steps miss their bound by > 10 %: {}",
            s.iteration,
            missed.len(),
            s.kl_lqr.len(),
            missed
                .iter()
                .take(5)
                .cloned()
                .collect::<Vec<_>>()
                .join("; ")
        );
        assert!(
            s.dual_converged,
            "{label} iteration {} not converged",
            s.iteration
        );
    }
}

#[test]
fn kl_after_dual_search_is_within_ten_percent_of_the_bound() {
    let (stats, _) = run(arm_problem().unwrap(), Method::Lqr, 15, 3, 1);
    assert_kl_meets_every_active_bound(&stats, "arm");
}

#[test]
fn point_mass_kl_meets_every_active_bound_in_later_iterations() {
    // The case that failed with GPS's additive Adam steps: from the 2nd iteration on the
    // point mass's η are ~1e-4, far below Adam's step of 0.005.
    let (stats, _) = run(point_mass_problem().unwrap(), Method::Lqr, 20, 4, 1);
    assert_kl_meets_every_active_bound(&stats, "point mass");
}

#[test]
fn arm_cost_falls_every_iteration_and_reaches_the_goal() {
    let seeds = [1u64, 2];
    let runs: Vec<_> = seeds
        .iter()
        .map(|&s| run(arm_problem().unwrap(), Method::Pilqr, 15, 6, s))
        .collect();
    let avg: Vec<f64> = (0..6)
        .map(|i| runs.iter().map(|(st, _)| st[i].mean_cost).sum::<f64>() / seeds.len() as f64)
        .collect();
    let dist: Vec<f64> = (0..6)
        .map(|i| runs.iter().map(|(_, d)| d[i]).sum::<f64>() / seeds.len() as f64)
        .collect();
    println!(
        "arm PILQR mean cost per batch (avg of {} seeds): {avg:.3?}",
        seeds.len()
    );
    println!("arm final end-effector distance to goal: {dist:.3?}");
    for i in 1..avg.len() {
        assert!(avg[i] < avg[i - 1], "cost rose at batch {i}: {avg:?}");
    }
    // The goal counts as reached within 5 cm (arm reach 0.9 m, start 0.6 m away).
    assert!(
        dist[5] < 0.05,
        "end effector {:.3} m from the goal after 5 iterations",
        dist[5]
    );
}

#[test]
fn pi2_lowers_the_cost_and_pilqr_learns_fastest() {
    let seeds = [1u64, 2, 3];
    let batches = 10;
    let mut area = [Vec::new(), Vec::new(), Vec::new()];
    let mut last = [Vec::new(), Vec::new(), Vec::new()];
    for (k, m) in [Method::Pilqr, Method::Lqr, Method::Pi2]
        .into_iter()
        .enumerate()
    {
        for &seed in &seeds {
            let (stats, _) = run(disc_problem().unwrap(), m, 20, batches, seed);
            let c = costs(&stats);
            println!("disc {m:?} seed {seed}: {c:.2?}");
            area[k].push(c.iter().sum::<f64>());
            last[k].push(c[batches - 1]);
            if m == Method::Pi2 {
                assert!(
                    c[batches - 1] < 0.5 * c[0],
                    "PI² did not lower the cost: {c:?}"
                );
            }
        }
    }
    let (a, l) = (area.map(median), last.map(median));
    println!(
        "median area under the cost curve: PILQR {:.1}, LQR {:.1}, PI² {:.1}",
        a[0], a[1], a[2]
    );
    println!(
        "median final cost: PILQR {:.2}, LQR {:.2}, PI² {:.2}",
        l[0], l[1], l[2]
    );
    assert!(
        a[0] < a[1] && a[0] < a[2],
        "PILQR is not the fastest: {a:?}"
    );
    assert!(
        l[0] < l[1] && l[0] < l[2],
        "PILQR does not end lowest: {l:?}"
    );
}

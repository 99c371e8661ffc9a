//! Development aid: times the benchmark iteration (with the fit/optimise split) and prints
//! fingerprints of the dynamics fit (two prior updates on fixed rollouts of the initial
//! controller) and of the resulting controllers, so that an optimisation can be checked for
//! unchanged results. The dynamics fingerprint is the one to compare: the controllers
//! downstream of a dual search that has not converged amplify round-off.
//! `pilqr_prof [runs] [which: arm|pm|both]`.

use dreamitate_pilqr::algorithm::{Hyperparams, Learner, rollouts};
use dreamitate_pilqr::dynamics::{GmmPrior, GmmPriorParams, fit_dynamics};
use dreamitate_pilqr::systems::{arm_problem, point_mass_problem};
use dreamitate_pilqr::{Agent, Cost, LinearGaussianController};

fn fingerprint(c: &LinearGaussianController) -> String {
    let mut g = 0.0;
    let mut b = 0.0;
    let mut s = 0.0;
    for t in 0..c.horizon() {
        g += c.gain(t).iter().map(|v| v.abs()).sum::<f64>();
        b += c.bias(t).iter().sum::<f64>();
        s += c.cov(t).iter().sum::<f64>();
    }
    format!("gain {g:.12e} bias {b:.12e} cov {s:.12e}")
}

/// CPU seconds of this process so far (user + system, from /proc, in clock ticks of 10 ms):
/// on a shared machine a steadier measure than wall time for comparing two builds.
fn process_cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let fields: Vec<&str> = stat
        .rsplit_once(')')
        .map(|(_, rest)| rest.split_whitespace().collect())
        .unwrap_or_default();
    let tick = |i: usize| {
        fields
            .get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    (tick(11) + tick(12)) / 100.0
}

fn dynamics_fingerprint<A: Agent>(agent: &A, init: &LinearGaussianController, n: usize) -> String {
    let mut prior = GmmPrior::new(GmmPriorParams::default(), 0).unwrap();
    let first = rollouts(agent, init, n, 1, 0).unwrap();
    let second = rollouts(agent, init, n, 1, 1).unwrap();
    prior.update(&first).unwrap();
    prior.update(&second).unwrap();
    let dynamics = fit_dynamics(&second, Some(&prior), 1e-6).unwrap();
    let (mut f, mut b, mut c) = (0.0, 0.0, 0.0);
    for t in 0..dynamics.horizon() {
        f += dynamics.fm(t).iter().map(|v| v.abs()).sum::<f64>();
        b += dynamics.fv(t).iter().map(|v| v.abs()).sum::<f64>();
        c += dynamics.dyn_cov(t).iter().map(|v| v.abs()).sum::<f64>();
    }
    format!("F {f:.15e} f {b:.15e} W {c:.15e}")
}

fn run<A: Agent, C: Cost + Clone>(
    name: &str,
    agent: &A,
    cost: C,
    init: LinearGaussianController,
    n: usize,
    runs: usize,
) {
    println!("{name}: dynamics {}", dynamics_fingerprint(agent, &init, n));
    let mut learner = Learner::new(Hyperparams::default(), cost, init).unwrap();
    let warm = rollouts(agent, learner.controller(), n, 1, 0).unwrap();
    learner.iterate(&warm).unwrap();
    let samples = rollouts(agent, learner.controller(), n, 1, 1).unwrap();
    let mut walls = Vec::new();
    let cpu_start = process_cpu_seconds();
    for r in 0..runs {
        let mut l = learner.clone();
        let start = std::time::Instant::now();
        let st = l.iterate(&samples).unwrap();
        let w = start.elapsed().as_secs_f64() * 1e3;
        walls.push(w);
        if r == 0 {
            println!(
                "{name}: {} conv {} kl_mean {:.12e}",
                fingerprint(l.controller()),
                st.dual_converged,
                st.kl_mean
            );
        }
        println!(
            "{name}: wall {w:.1} ms fit {:.1} opt {:.1}",
            st.fit_ms, st.opt_ms
        );
    }
    let cpu_ms = (process_cpu_seconds() - cpu_start) * 1e3 / runs as f64;
    walls.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!(
        "{name}: median {:.1} ms, cpu {cpu_ms:.1} ms per run on {} threads",
        walls[walls.len() / 2],
        rayon::current_num_threads()
    );
    // A few more learning iterations for the fingerprint.
    let mut l = learner.clone();
    for it in 1..5u64 {
        let s = rollouts(agent, l.controller(), n, 1, it).unwrap();
        let st = l.iterate(&s).unwrap();
        println!(
            "{name}: it {it} cost {:.12e} conv {}",
            st.mean_cost, st.dual_converged
        );
    }
    println!("{name}: final {}", fingerprint(l.controller()));
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let runs = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(3);
    let which = args.get(2).cloned().unwrap_or_else(|| "both".into());
    if which != "pm" {
        let p = arm_problem().unwrap();
        run("arm", &p.agent, p.cost, p.init, 15, runs);
    }
    if which != "arm" {
        let p = point_mass_problem().unwrap();
        run("pm", &p.agent, p.cost, p.init, 20, runs);
    }
}

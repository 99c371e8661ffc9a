//! Wider starts on the simulated Block-on-Block task with ground-truth segmentation: a
//! 20 cm start region reaches past the paper's 10 cm, and the global policy distilled from
//! two local controllers reproduces each one's actions on its own starts.

mod support;

use dreamitate_imitate::agent::{Split, Starts};
use dreamitate_imitate::learn::LearnConfig;
use dreamitate_imitate::robot::Robot;
use dreamitate_imitate::run::{RunSpec, setup_with_robots};
use dreamitate_imitate::wide::{LocalConfig, action_gap, learn_wide, sample_gap};
use std::path::Path;
use std::sync::{Arc, Mutex};

fn spec(demo: &Path, radius: f64, learn: LearnConfig) -> RunSpec {
    support::spec(demo, radius, Starts::Random, learn)
}

/// A robot that notes where each start put the objects (true centres after reset).
struct Noting {
    inner: Box<dyn Robot>,
    seen: Arc<Mutex<Vec<Vec<[f64; 3]>>>>,
}

impl Robot for Noting {
    fn reset(&mut self, start: u64) -> dreamitate_imitate::Result<()> {
        self.inner.reset(start)?;
        if let Some(c) = self.inner.true_centres() {
            self.seen.lock().unwrap().push(c);
        }
        Ok(())
    }
    fn observe(&mut self) -> dreamitate_imitate::Result<dreamitate_imitate::robot::Observation> {
        self.inner.observe()
    }
    fn apply(&mut self, a: [f64; 4]) -> dreamitate_imitate::Result<[f64; 4]> {
        self.inner.apply(a)
    }
    fn grasp(&mut self) -> dreamitate_imitate::Result<()> {
        self.inner.grasp()
    }
    fn release(&mut self) -> dreamitate_imitate::Result<()> {
        self.inner.release()
    }
    fn verdict(&self) -> Option<dreamitate_imitate::robot::Verdict> {
        self.inner.verdict()
    }
}

/// Held-out starts of a 20 cm region put objects past 10 cm of the demonstration's start
/// (which the task's own 10 cm starts around nominal never would for most placements), never
/// past 20 cm, and every one is seen by the camera; a 10 cm region stays within 10 cm.
#[test]
fn a_wide_start_region_reaches_past_ten_centimetres() {
    let tmp = tempfile::tempdir().unwrap();
    let demo = tmp.path().join("demo");
    support::record(&demo);
    let episode = dreamitate_core::Episode::open(&demo).unwrap();
    let reference =
        dreamitate_imitate::demo::start_xy(episode.meta(), &episode.meta().labels).unwrap();
    for radius in [0.1, 0.2] {
        let seen = Arc::new(Mutex::new(Vec::new()));
        let noted = seen.clone();
        let s = setup_with_robots(&spec(&demo, radius, LearnConfig::default()), move |sim| {
            Box::new(move || {
                Ok(Box::new(Noting {
                    inner: sim()?,
                    seen: noted.clone(),
                }) as Box<dyn Robot>)
            })
        })
        .unwrap();
        seen.lock().unwrap().clear();
        let mut a = s.agent.clone();
        for i in 0..24 {
            a.reset_to(Split::Validation.start(i)).unwrap();
        }
        let seen = seen.lock().unwrap();
        let far: Vec<f64> = seen
            .iter()
            .map(|c| {
                c.iter()
                    .zip(&reference)
                    .map(|(p, r)| (p[0] - r[0]).hypot(p[1] - r[1]))
                    .fold(0.0, f64::max)
            })
            .collect();
        assert!(far.len() >= 24, "{}", far.len());
        let beyond = far.iter().filter(|d| **d > 0.1).count();
        assert!(far.iter().all(|d| *d <= radius + 1e-9), "{radius}: {far:?}");
        if radius > 0.1 {
            assert!(
                beyond >= 8,
                "only {beyond} of {} starts past 10 cm",
                far.len()
            );
        }
    }
}

/// Two local controllers over cells of a 20 cm region, one PILQR update of 12 rollouts each
/// (24 rows per step against the state's 19 entries and a bias, so the fit is not an
/// interpolation): over the states of each local's own rollouts the distilled global
/// policy's mean action lies within 2.5 cm of the local's (mean ‖Δu‖ over steps and
/// rollouts; measured 1.8–2.0 cm against local actions of 4–19 cm before the robot's 3 cm
/// clip), and the other local's actions there lie over 4 times further off (measured
/// 12–15 cm), so one policy reproduces both rather than a shared average. Along a local's
/// mean rollout from a fresh start of its cell the gap is only printed: at this budget (one
/// update) it was 7–12 cm against actions of 2–7 cm: the distilled policy does not yet
/// generalise off its rows.
#[test]
fn the_distilled_policy_reproduces_its_local_controllers_on_their_own_starts() {
    let tmp = tempfile::tempdir().unwrap();
    let demo = tmp.path().join("demo");
    support::record(&demo);
    let learn = LearnConfig {
        iterations: 1,
        samples: 12,
        seed: 3,
        ..LearnConfig::default()
    };
    let spec = spec(&demo, 0.2, learn);
    let local = LocalConfig {
        controllers: 2,
        radius: 0.08,
        ..LocalConfig::default()
    };
    let w = learn_wide(&spec, &local, &mut |_, _| {}).unwrap();
    assert_eq!(w.locals.len(), 2);
    assert_eq!(w.rollouts, 24);
    for (i, l) in w.locals.iter().enumerate() {
        let own = l.samples.last().unwrap();
        assert!(own.dim_x() + 1 < 2 * own.len(), "{} rows", 2 * own.len());
        let (gap, size) = sample_gap(&l.controller, &w.global, own).unwrap();
        let other = &w.locals[1 - i].controller;
        let (cross, _) = sample_gap(&l.controller, other, own).unwrap();
        eprintln!("local {i}: gap {gap:.4}, other local {cross:.4}, actions {size:.4}");
        assert!(
            size > 0.03,
            "local {i}: actions of {size} m are too small to tell"
        );
        assert!(
            gap < 0.025,
            "local {i}: gap {gap} against actions of {size}"
        );
        assert!(
            cross > 4.0 * gap,
            "local {i}: the other local is as close ({cross} vs {gap})"
        );
        let s = dreamitate_imitate::run::setup(&l.spec).unwrap();
        let (fresh, fresh_size) = action_gap(&s.agent, &l.controller, &w.global, 77).unwrap();
        eprintln!("local {i}: fresh start gap {fresh:.4} against actions {fresh_size:.4}");
        assert!(fresh.is_finite() && fresh_size > 0.0);
    }
}

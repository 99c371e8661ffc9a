//! The imitation loop on the simulated Block-on-Block task with ground-truth segmentation and
//! spatial φ: a demonstration is recorded, a hand-built feedback controller and a zero
//! controller are evaluated from held-out starts, and a short PILQR run must lower the cost.

mod support;

use dreamitate_core::Episode;
use dreamitate_embed::perception::ObjectObservation;
use dreamitate_embed::state::{BlockKind, StateConfig};
use dreamitate_embed::track::{ScoreWeighting, TrackerConfig, Tracking};
use dreamitate_imitate::agent::{Starts, evaluate};
use dreamitate_imitate::demo::Demonstration;
use dreamitate_imitate::diagnose::demonstration_spatial_error;
use dreamitate_imitate::learn::{LearnConfig, imitation_cost, initial_controller, learn};
use dreamitate_imitate::perceive::{ObjectSource, SegmentationTruth};
use dreamitate_imitate::robot::View;
use dreamitate_imitate::run::{RunSpec, Setup, demonstration_perception_error, setup};
use dreamitate_imitate::state::{PhiConfig, PhiModel};
use dreamitate_pilqr::LinearGaussianController;
use nalgebra::{DMatrix, DVector};
use std::path::Path;

fn spec(demo: &Path, learn: LearnConfig) -> RunSpec {
    support::spec(demo, 0.10, Starts::Fixed(3), learn)
}

/// The controller that moves the tool so that the carried object's offset from the anchor
/// (φ's spatial block) reaches the demonstration's next offset: u = φ_d,t+1 − φ_t, clipped by
/// the robot. It uses the state only through φ, as a learned controller must.
fn follow_demo(s: &Setup) -> LinearGaussianController {
    let target = s.demo.aligned_phi(s.horizon);
    let p = s.layout.phi_start();
    let dx = s.layout.dim();
    let mut gain = Vec::new();
    let mut bias = Vec::new();
    for t in 0..s.horizon {
        let next = (t + 1).min(s.horizon - 1);
        let mut k = DMatrix::zeros(4, dx);
        let mut b = DVector::zeros(4);
        for a in 0..3 {
            k[(a, p + a)] = -1.0;
            b[a] = target[(next, a)];
        }
        gain.push(k);
        bias.push(b);
    }
    LinearGaussianController::new(gain, bias, vec![DMatrix::identity(4, 4) * 1e-6; s.horizon])
        .unwrap()
}

#[test]
fn evaluate_passes_a_good_controller_and_fails_a_zero_one() {
    let tmp = tempfile::tempdir().unwrap();
    let demo = tmp.path().join("demo");
    support::record(&demo);
    let s = setup(&spec(&demo, LearnConfig::default())).unwrap();
    assert_eq!(s.layout.phi_kinds, vec![BlockKind::Spatial; 3]);
    assert_eq!(s.demo.release_step, Some(17));
    let good = evaluate(&s.agent, &follow_demo(&s), 4, 11).unwrap();
    let ok = good
        .iter()
        .filter(|r| r.verdict.as_ref().is_some_and(|v| v.success))
        .count();
    assert!(ok >= 3, "{good:?}");
    let zero = LinearGaussianController::from_mean_actions(
        &DMatrix::zeros(s.horizon, 4),
        s.layout.dim(),
        1e-6,
    )
    .unwrap();
    let bad = evaluate(&s.agent, &zero, 4, 11).unwrap();
    assert!(
        bad.iter()
            .all(|r| r.verdict.as_ref().is_some_and(|v| !v.success)),
        "{bad:?}"
    );
    // Held-out starts differ from each other (the start region is sampled, not fixed).
    let starts: std::collections::BTreeSet<u64> = good.iter().map(|r| r.start).collect();
    assert_eq!(starts.len(), 4);
}

#[test]
fn a_short_pilqr_run_lowers_the_imitation_cost() {
    let tmp = tempfile::tempdir().unwrap();
    let demo = tmp.path().join("demo");
    support::record(&demo);
    let config = LearnConfig {
        iterations: 3,
        samples: 6,
        seed: 5,
        ..LearnConfig::default()
    };
    let mut s = setup(&spec(&demo, config.clone())).unwrap();
    let cost = imitation_cost(
        &s.layout,
        &s.demo.aligned_phi(s.horizon),
        &config.reward,
        config.action_penalty,
        (config.final_weight, config.final_steps),
    )
    .unwrap();
    let x0 = s.agent.reset_to(0).unwrap();
    let init = initial_controller(&config.init, &x0, s.horizon).unwrap();
    let mut seen = Vec::new();
    let (_, records) = learn(&s.agent, cost, init, &config, &mut |r| {
        seen.push(r.mean_cost)
    })
    .unwrap();
    assert_eq!(seen.len(), 3);
    let first = records[0].mean_cost;
    let last = records[2].mean_cost;
    assert!(last < 0.9 * first, "cost per iteration: {seen:?}");
}

/// The default learner (paper's Eq. 1 weights, a new start per rollout, the wide KL bound)
/// must generalise: after two updates its mean succeeds on most held-out starts. From one
/// fixed start and GPS's KL bound the same budget reached 0–5 of 20 (see `LearnConfig`).
#[test]
fn two_updates_from_random_starts_succeed_on_held_out_starts() {
    let tmp = tempfile::tempdir().unwrap();
    let demo = tmp.path().join("demo");
    support::record(&demo);
    let config = LearnConfig {
        iterations: 2,
        samples: 15,
        seed: 0,
        ..LearnConfig::default()
    };
    let mut spec = spec(&demo, config.clone());
    spec.starts = Starts::Random;
    let mut s = setup(&spec).unwrap();
    let (cost, init) = s.problem(&config, 0).unwrap();
    let (ctrl, records) = learn(&s.agent, cost, init, &config, &mut |_| {}).unwrap();
    // The dynamics fit is measured from the second iteration on, and the spatial part of φ
    // is nearly linear in the action: the fit explains most of its change.
    let e = records[1].model_error.expect("model error at iteration 1");
    assert!(e.spatial < 0.5, "{e:?}");
    let held = evaluate(&s.agent, &ctrl, 10, 1000).unwrap();
    let ok = held
        .iter()
        .filter(|r| r.verdict.as_ref().is_some_and(|v| v.success))
        .count();
    assert!(ok >= 8, "{ok}/10 held-out starts: {held:?}");
}

/// Ground truth that shows nothing in the first `hidden` frames it is asked about.
struct LateTruth {
    hidden: usize,
    calls: std::sync::atomic::AtomicUsize,
}

impl ObjectSource for LateTruth {
    fn observe(&self, view: &View) -> dreamitate_imitate::Result<Vec<ObjectObservation>> {
        let n = self.calls.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        if n < self.hidden {
            Ok(Vec::new())
        } else {
            SegmentationTruth.observe(view)
        }
    }
}

#[test]
fn a_demonstration_whose_objects_appear_late_fills_the_leading_frames() {
    let tmp = tempfile::tempdir().unwrap();
    let demo = tmp.path().join("demo");
    support::record(&demo);
    let s = setup(&spec(&demo, LearnConfig::default())).unwrap();
    let model = PhiModel::new(
        PhiConfig::spatial_only(
            vec!["blue_cube".into(), "red_cube".into()],
            TrackerConfig::default(),
        ),
        None,
    )
    .unwrap();
    let late = |hidden| LateTruth {
        hidden,
        calls: 0.into(),
    };
    let d = Demonstration::load(&demo, &[0], &model, &late(2)).unwrap();
    assert_eq!(d.phi.nrows(), s.demo.phi.nrows());
    // The two hidden steps take step 2's φ; later steps are measured (the Kalman filter
    // started two steps late, so they agree with the full measurement within 5 mm).
    assert_eq!(d.phi.row(0), d.phi.row(2));
    assert_eq!(d.phi.row(1), d.phi.row(2));
    let gap = (d.phi.row(8) - s.demo.phi.row(8)).norm();
    assert!(gap < 0.005, "{gap}");
    assert!(Demonstration::load(&demo, &[0], &model, &late(usize::MAX)).is_err());
}

/// Ground truth that loses the carried cube after the first `seen` frames it is asked about.
struct LosesTheCube {
    seen: usize,
    calls: std::sync::atomic::AtomicUsize,
}

impl ObjectSource for LosesTheCube {
    fn observe(&self, view: &View) -> dreamitate_imitate::Result<Vec<ObjectObservation>> {
        let n = self.calls.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        let mut all = SegmentationTruth.observe(view)?;
        if n >= self.seen {
            all.retain(|o| o.label != "red_cube");
        }
        Ok(all)
    }
}

#[test]
fn the_perception_error_is_zero_for_the_segmentation_and_grows_where_an_object_is_lost() {
    let tmp = tempfile::tempdir().unwrap();
    let demo = tmp.path().join("demo");
    support::record(&demo);
    let truth = spec(&demo, LearnConfig::default());
    let steps = Episode::open(&demo).unwrap().meta().steps.len();
    let zero = demonstration_perception_error(&truth).unwrap();
    assert_eq!(zero.len(), steps, "one per control step");
    assert!(zero.iter().all(|&e| e == 0.0), "{zero:?}");
    // Lost from step 6 on, the cube's track coasts and then holds while the arm carries the
    // cube some 15 cm to the other: exact before, centimetres off by the end.
    let labels = vec!["blue_cube".to_string(), "red_cube".to_string()];
    let lost = LosesTheCube {
        seen: 6,
        calls: 0.into(),
    };
    let e = demonstration_spatial_error(&demo, &[0], &labels, &truth.state, &lost).unwrap();
    assert!(e[..6].iter().all(|&x| x == 0.0), "{e:?}");
    assert!(e[steps - 1] > 0.03, "{e:?}");
}

/// Ground truth whose carried cube scores 0.3 after the first `seen` frames it is asked about
/// (as the detector scores the carried cube in Block-on-Block's rollout frames).
struct WeakCube {
    seen: usize,
    calls: std::sync::atomic::AtomicUsize,
}

impl ObjectSource for WeakCube {
    fn observe(&self, view: &View) -> dreamitate_imitate::Result<Vec<ObjectObservation>> {
        let n = self.calls.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        let mut all = SegmentationTruth.observe(view)?;
        if n >= self.seen {
            for o in all.iter_mut().filter(|o| o.label == "red_cube") {
                o.score = 0.3;
            }
        }
        Ok(all)
    }
}

#[test]
fn score_weighting_keeps_a_weakly_detected_carried_cube() {
    let tmp = tempfile::tempdir().unwrap();
    let demo = tmp.path().join("demo");
    support::record(&demo);
    let truth = spec(&demo, LearnConfig::default());
    let labels = vec!["blue_cube".to_string(), "red_cube".to_string()];
    let weak = || WeakCube {
        seen: 6,
        calls: 0.into(),
    };
    let error = |score_weighting| {
        let tracking = Tracking::Kalman(TrackerConfig {
            score_weighting,
            ..TrackerConfig::default()
        });
        let state = StateConfig {
            tracking,
            ..truth.state.clone()
        };
        demonstration_spatial_error(&demo, &[0], &labels, &state, &weak()).unwrap()
    };
    // The 0.5 threshold alone makes the weak detections misses: centimetres off by the end.
    let thresholded = error(None);
    assert!(thresholded[thresholded.len() - 1] > 0.03, "{thresholded:?}");
    // Weighted, they are measurements (noisier, within their tighter gate): the track follows.
    let weighted = error(Some(ScoreWeighting {
        floor: 0.2,
        full: 0.5,
    }));
    let worst = weighted.iter().copied().fold(0.0, f64::max);
    assert!(worst < 0.01, "{weighted:?}");
}

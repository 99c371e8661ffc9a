//! Block-in-Bowl with full occlusion (beyond the paper): a moving screen hides the carried cube
//! completely from the camera for 7 observations in a row, and φ's centroid of it must come
//! through the gap from the tracker. Perception is the segmentation (ground truth masks), so
//! what is measured is the tracking alone; the truth it is compared with is the simulator's
//! pose of the cube.

use dreamitate_core::Episode;
use dreamitate_embed::track::{TrackerConfig, Tracking};
use dreamitate_imitate::perceive::SegmentationTruth;
use dreamitate_imitate::robot::{Segmentation, View};
use dreamitate_imitate::run::{PerceptionKind, task_options_of, tracker_for};
use dreamitate_imitate::state::{Grip, PhiConfig, PhiModel};
use dreamitate_sim::env::{Env, EnvConfig};
use dreamitate_sim::record::{RecordConfig, record_demo};
use dreamitate_sim::render::Renderer;
use dreamitate_sim::tasks::{FULL_OCCLUSION_WINDOW, Occlusion, TaskKind, TaskOptions};
use dreamitate_sim::views::default_view;
use nalgebra::Point3;

/// The cube's centre per observation, and per tracking the centroid φ gives it, with the
/// number of the cube's visible pixels; the same centres of the anchor (the bowl).
struct Tracked {
    truth: Vec<[f64; 3]>,
    phi: Vec<Vec<[f64; 3]>>,
    pixels: Vec<usize>,
    anchor_truth: Vec<[f64; 3]>,
    anchor_phi: Vec<Vec<[f64; 3]>>,
    anchor_pixels: Vec<usize>,
}

fn with(occlusion: Occlusion) -> EnvConfig {
    EnvConfig {
        options: TaskOptions {
            occlusion,
            ..TaskOptions::default()
        },
        ..EnvConfig::default()
    }
}

fn run(
    task: TaskKind,
    occlusion: Occlusion,
    seed: u64,
    policy: &dyn Fn(&Env) -> [f64; 4],
    trackings: &[Tracking],
) -> Tracked {
    let mut env = Env::new(task, with(occlusion)).unwrap();
    env.reset(seed).unwrap();
    let labels = env.task().labels();
    let held = env.task().held;
    let models: Vec<PhiModel> = trackings
        .iter()
        .map(|&t| {
            let mut c = PhiConfig::spatial_only(labels.clone(), TrackerConfig::default());
            c.state.tracking = t;
            PhiModel::new(c, None).unwrap()
        })
        .collect();
    let mut trackers: Vec<_> = models.iter().map(|m| m.tracker().unwrap()).collect();
    let camera = default_view(160, 120);
    let renderer = Renderer::default();
    let mut out = Tracked {
        truth: Vec::new(),
        phi: vec![Vec::new(); trackings.len()],
        pixels: Vec::new(),
        anchor_truth: Vec::new(),
        anchor_phi: vec![Vec::new(); trackings.len()],
        anchor_pixels: Vec::new(),
    };
    let centre = |world: &dreamitate_sim::world::World, i: usize| {
        let c = world.objects()[i].spec.shape.volume_centre();
        let p = world.object_pose(i) * Point3::new(c[0], c[1], c[2]);
        [p.x, p.y, p.z]
    };
    loop {
        let world = env.world();
        let r = world.render(&renderer, &camera);
        let id = world.objects()[held].instance_id;
        out.pixels.push(r.instance.mask_of(id).area());
        out.truth.push(centre(world, held));
        out.anchor_pixels
            .push(r.instance.mask_of(world.objects()[0].instance_id).area());
        out.anchor_truth.push(centre(world, 0));
        let view = View {
            camera,
            frame: r.frame,
            segmentation: Some(Segmentation {
                image: r.instance,
                labels: world.instances().clone(),
            }),
        };
        let s = env.robot_state();
        let t = s.ee_pose.translation.vector;
        let grip = Grip {
            tool: [t.x, t.y, t.z],
            holding: s.holding.is_some(),
        };
        for (k, m) in models.iter().enumerate() {
            let f = m
                .observe(
                    &mut trackers[k],
                    &SegmentationTruth,
                    std::slice::from_ref(&view),
                    Some(grip),
                )
                .unwrap();
            out.phi[k].push(f.centroids[held].expect("a spatial state has centroids"));
            out.anchor_phi[k].push(f.centroids[0].expect("a spatial state has centroids"));
        }
        if env.done() {
            return out;
        }
        let a = policy(&env);
        env.step(a).unwrap();
    }
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
}

/// Largest error of each tracking over the observations `hidden`.
fn hidden_errors(e: &Tracked, hidden: std::ops::RangeInclusive<usize>) -> Vec<f64> {
    e.phi
        .iter()
        .map(|phi| {
            hidden
                .clone()
                .map(|k| dist(phi[k], e.truth[k]))
                .fold(0.0, f64::max)
        })
        .collect()
}

/// The carried-object track (the tool's displacement moves the hidden cube; 3 mm of slip per
/// step; an object showing less than half its earlier pixels taken for hidden), the
/// constant-velocity track (the segmentation perception's default), and the paper's rule (no
/// tracking: the last estimate is kept).
fn trackings() -> [Tracking; 3] {
    [
        Tracking::Kalman(TrackerConfig {
            carried_std: Some(0.003),
            min_visible_fraction: Some(0.5),
            ..tracker_for(PerceptionKind::Gt)
        }),
        Tracking::Kalman(TrackerConfig {
            carried_std: None,
            ..tracker_for(PerceptionKind::Gt)
        }),
        Tracking::HoldLast,
    ]
}

#[test]
fn the_tracker_carries_the_fully_hidden_cube_through_the_gap() {
    let w = FULL_OCCLUSION_WINDOW;
    let demo = |e: &Env| dreamitate_sim::demo::scripted_action(e);
    let wander = |e: &Env| {
        let k = e.steps_done() as f64;
        [
            0.03 * (0.7 * k).cos(),
            0.03 * (0.4 * k).sin(),
            0.01 * (k - 6.0).signum(),
            0.1,
        ]
    };
    for (name, seed, policy) in [
        ("demonstration", 0, &demo as &dyn Fn(&Env) -> [f64; 4]),
        ("rollout", 17, &wander),
    ] {
        let e = run(
            TaskKind::BlockInBowl,
            Occlusion::Full,
            seed,
            policy,
            &trackings(),
        );
        assert!(
            e.pixels[w.first..=w.last].iter().all(|&p| p == 0),
            "{name}: {:?}",
            e.pixels
        );
        let moved = dist(e.truth[w.first - 1], e.truth[w.last]);
        let err = hidden_errors(&e, w.first..=w.last);
        eprintln!(
            "{name}: cube moved {:.1} mm while hidden; largest error carried {:.1} mm, \
             constant velocity {:.1} mm, hold {:.1} mm",
            moved * 1e3,
            err[0] * 1e3,
            err[1] * 1e3,
            err[2] * 1e3
        );
        // Measured (160×120, seeds 0 and 17): the cube moves 152 and 105 mm while hidden;
        // the carried track stays within 8.3 and 8.1 mm of it, the constant-velocity track
        // overshoots by up to 110 and 148 mm, the held estimate is 149 and 147 mm off.
        assert!(moved > 0.08, "{name}: the cube moved {moved} m");
        assert!(err[0] < 0.015, "{name}: carried track {} m off", err[0]);
        assert!(err[1] > 0.05, "{name}: constant velocity {} m off", err[1]);
        assert!(err[2] > 0.8 * moved, "{name}: held {} m off", err[2]);
        // Visible frames are measured alike by every tracking.
        for phi in &e.phi {
            assert!(dist(phi[0], e.truth[0]) < 0.01, "{name}");
        }
    }
}

#[test]
fn a_recorded_demonstration_hands_its_full_occlusion_to_the_rollouts() {
    let dir = tempfile::tempdir().unwrap();
    let s = record_demo(
        TaskKind::BlockInBowl,
        &with(Occlusion::Full),
        0,
        &RecordConfig::default(),
        &dir.path().join("demo"),
        &|_, _| {},
    )
    .unwrap();
    // The screen changes no physics: the demonstration still succeeds.
    assert_eq!(s.success, Some(true), "{:?}", s.detail);
    let episode = Episode::open(dir.path().join("demo")).unwrap();
    assert_eq!(task_options_of(&episode).occlusion, Occlusion::Full);
}

#[test]
fn a_hidden_placement_leaves_the_cube_at_the_release_and_the_bowl_where_it_was_seen() {
    // Observations 14–20: the last carry step, the descent, the release at step 17 and the
    // settled end. The gripper lets go, so no track is moved with the tool after the release.
    // The screen covers most of the bowl too: what it leaves of it is not taken for the bowl.
    let demo = |e: &Env| dreamitate_sim::demo::scripted_action(e);
    let e = run(
        TaskKind::BlockInBowl,
        Occlusion::FullLate,
        0,
        &demo,
        &trackings(),
    );
    assert!(e.pixels[14..=20].iter().all(|&p| p == 0), "{:?}", e.pixels);
    let most = e.anchor_pixels[..14].iter().copied().max().unwrap_or(0);
    eprintln!("bowl pixels {:?}", e.anchor_pixels);
    let err = hidden_errors(&e, 14..=20);
    let (phi, truth) = (e.phi[0][20], e.truth[20]);
    let xy = (phi[0] - truth[0]).hypot(phi[1] - truth[1]);
    let anchor: Vec<Vec<f64>> = e
        .anchor_phi
        .iter()
        .map(|a| {
            (0..a.len())
                .map(|k| dist(a[k], e.anchor_truth[k]))
                .collect()
        })
        .collect();
    // The cube's offset from the bowl, φ's spatial part, against the true one.
    let offset = |p: [f64; 3], q: [f64; 3]| [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
    let off_err: Vec<f64> = (0..e.truth.len())
        .map(|k| {
            let phi = offset(e.phi[0][k], e.anchor_phi[0][k]);
            let truth = offset(e.truth[k], e.anchor_truth[k]);
            (phi[0] - truth[0]).hypot(phi[1] - truth[1])
        })
        .collect();
    eprintln!(
        "placement hidden: largest error carried {:.1} mm (at the end {:.1} mm across, {:.1} mm \
         high), constant velocity {:.1} mm, hold {:.1} mm; bowl error per step (carried) {:?} mm; \
         φ's offset error across {:?} mm",
        err[0] * 1e3,
        xy * 1e3,
        (phi[2] - truth[2]) * 1e3,
        err[1] * 1e3,
        err[2] * 1e3,
        anchor[0]
            .iter()
            .map(|v| (v * 1e3).round())
            .collect::<Vec<_>>(),
        off_err
            .iter()
            .map(|v| (v * 1e3).round())
            .collect::<Vec<_>>(),
    );
    // Measured (seed 0): the bowl shows 153, 107, 90 and 90 of its 467 pixels over the descent
    // and 3 after the release. Taking those for the bowl put it 40–49 mm off over the descent
    // (taking only the 3 pixels for slivers: 97 mm after the release); taking none, the track
    // stays within 6 mm of it and φ's offset of the cube from it within 7 mm across. The cube's
    // own track still ends where it was let go: 7.3 mm across, 49 mm above where it settles.
    assert!(most > 300 && e.anchor_pixels[14..=20].iter().all(|&p| p * 2 < most));
    let worst = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    assert!(worst(&anchor[0]) < 0.012, "bowl {:?}", anchor[0]);
    assert!(worst(&off_err) < 0.012, "offset {off_err:?}");
    assert!(xy < 0.015, "carried track {xy} m across");
    assert!(
        (0.03..0.06).contains(&(phi[2] - truth[2])),
        "{phi:?} vs {truth:?}"
    );
    assert!(err[0] < 0.06 && err[2] > 0.06 && err[1] > 0.06, "{err:?}");
}

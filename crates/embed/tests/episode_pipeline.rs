//! End to end on a synthetic episode written with `EpisodeWriter`: ground-truth perception,
//! spatial φ over the episode, carried-over estimates, and per-step rewards.

use dreamitate_core::{
    BBox, Camera, DepthImage, EpisodeMeta, EpisodeWriter, Frame, FrameRecord, InstanceImage,
    Intrinsics, ObjectRecord, Pose, Rgb, RgbImage, StepRecord, ViewMeta,
};
use dreamitate_embed::centroid::{CentroidConfig, CentroidEstimator, CentroidFrame, PushBack};
use dreamitate_embed::perception::GroundTruth;
use dreamitate_embed::pipeline::{states_of_episode, step_rewards};
use dreamitate_embed::reward::RewardConfig;
use dreamitate_embed::state::StateConfig;
use dreamitate_embed::track::Tracking;
use std::path::Path;

const W: u32 = 64;
const H: u32 = 48;

/// Two fronto-parallel squares at 1 m; "b" slides right by `shift(i)` pixels per frame and is
/// missing from the instance image in frames listed in `hidden`.
fn write_episode(dir: &Path, n: usize, shift: impl Fn(usize) -> u32, hidden: &[usize]) {
    write_episode_with_decoy(dir, n, shift, hidden, &[]);
}

/// [`write_episode`], where in the frames listed in `decoy` the instance labelled "b" is a
/// third square at the far left (what a detector does when it puts a label on another
/// object) while the true "b" stays where it was.
fn write_episode_with_decoy(
    dir: &Path,
    n: usize,
    shift: impl Fn(usize) -> u32,
    hidden: &[usize],
    decoy: &[usize],
) {
    let camera = Camera {
        intrinsics: Intrinsics::from_fov_y(W, H, 60.0),
        pose: Pose::IDENTITY,
        depth_scale: 0.001,
    };
    let view = ViewMeta {
        name: "default".into(),
        camera,
        sensor: None,
    };
    let w = EpisodeWriter::create(dir, vec![view], false).unwrap();
    let mut meta = EpisodeMeta::new("synthetic", vec!["a".into(), "b".into()], vec![]);
    meta.instances.insert(1, "a".into());
    meta.instances.insert(2, "b".into());
    for i in 0..n {
        let bx = 30 + shift(i);
        let in_a = |x: u32, y: u32| (10..18).contains(&x) && (20..28).contains(&y);
        let in_b = |x: u32, y: u32| (bx..bx + 8).contains(&x) && (20..28).contains(&y);
        let in_decoy = |x: u32, y: u32| (0..6).contains(&x) && (20..28).contains(&y);
        let decoyed = decoy.contains(&i);
        let mut inst = InstanceImage::new(W, H);
        let mut depth = DepthImage::new(W, H);
        let rgb = RgbImage::from_fn(W, H, |x, y| Rgb([(x * 3) as u8, (y * 5) as u8, 90]));
        for y in 0..H {
            for x in 0..W {
                depth.set(x, y, 2.0);
                if in_a(x, y) {
                    inst.set(x, y, 1);
                    depth.set(x, y, 1.0);
                } else if in_b(x, y) {
                    if !hidden.contains(&i) && !decoyed {
                        inst.set(x, y, 2);
                    }
                    depth.set(x, y, 1.0);
                } else if decoyed && in_decoy(x, y) {
                    inst.set(x, y, 2);
                    depth.set(x, y, 1.0);
                }
            }
        }
        w.write_frame(0, i, &Frame::new(rgb, depth).unwrap(), Some(&inst))
            .unwrap();
        meta.steps.push(StepRecord {
            time: i as f64,
            joints: vec![],
            ee_pose: Pose::IDENTITY,
            gripper: 0.0,
            holding: None,
            grasping: None,
            action: None,
        });
        let rec = |label: &str, id, b: BBox| ObjectRecord {
            label: label.into(),
            instance_id: id,
            pose: Pose::IDENTITY,
            amodal_bbox: vec![Some(b)],
        };
        meta.frames.push(FrameRecord {
            time: i as f64,
            step: i,
            objects: vec![
                rec("a", 1, BBox::new(10.0, 20.0, 8.0, 8.0)),
                if decoyed {
                    rec("b", 2, BBox::new(0.0, 20.0, 6.0, 8.0))
                } else {
                    rec("b", 2, BBox::new(bx as f32, 20.0, 8.0, 8.0))
                },
            ],
        });
    }
    w.finish(meta).unwrap();
}

/// Spatial φ with the paper's keep-the-last rule (no track), so carried-over estimates are
/// exact copies.
fn spatial_config() -> StateConfig {
    StateConfig {
        appearance: false,
        spatial: true,
        centroid: CentroidConfig {
            frame: CentroidFrame::Camera,
            estimator: CentroidEstimator::Median,
            surface_offset_m: 0.0,
            push_back: PushBack::Fixed,
            ..Default::default()
        },
        min_score: 0.5,
        tracking: Tracking::HoldLast,
    }
}

#[test]
fn spatial_states_and_rewards_of_synthetic_episodes() {
    let tmp = tempfile::tempdir().unwrap();
    let (demo_dir, trial_dir) = (tmp.path().join("demo"), tmp.path().join("trial"));
    write_episode(&demo_dir, 6, |i| i as u32 * 2, &[]);
    // The trial lags one pixel per frame behind and loses "b" in frames 0 and 3.
    write_episode(&trial_dir, 6, |i| i as u32, &[0, 3]);
    let demo = dreamitate_core::Episode::open(&demo_dir).unwrap();
    let trial = dreamitate_core::Episode::open(&trial_dir).unwrap();
    let labels = vec!["a".to_string(), "b".to_string()];
    let cfg = spatial_config();
    let states = |ep: &dreamitate_core::Episode| {
        let gt = GroundTruth::new(ep.clone());
        states_of_episode(None, &ep.recording(), 0, &labels, &cfg, &gt).unwrap()
    };
    let (ds, ts) = (states(&demo), states(&trial));
    assert_eq!(ds.len(), 6);
    // x offset of b from a at 1 m: (centre pixel difference) / fx.
    let fx = demo.camera(0).unwrap().intrinsics.fx;
    for (i, s) in ds.iter().enumerate() {
        let expected = (30.0 + 2.0 * i as f64 - 10.0) / fx;
        let v = &s.state.blocks[0].values;
        assert!((v[0] - expected).abs() < 1e-9, "frame {i}: {v:?}");
        assert!(v[1].abs() < 1e-9 && v[2].abs() < 1e-9);
        assert_eq!(s.state.missing, vec![false, false]);
    }
    // Frame 0 of the trial is back-filled from frame 1, frame 3 keeps frame 2's estimate.
    assert_eq!(ts[0].state.missing, vec![false, true]);
    assert_eq!(ts[0].state.blocks, ts[1].state.blocks);
    assert_eq!(ts[3].state.missing, vec![false, true]);
    assert_eq!(ts[3].state.blocks, ts[2].state.blocks);

    let reward = RewardConfig::default();
    let self_r = step_rewards(&reward, &labels, &ds, &ds).unwrap();
    for r in &self_r {
        assert!((r.reward + 0.001 * 1e-5f64.sqrt()).abs() < 1e-12);
    }
    let r = step_rewards(&reward, &labels, &ds, &ts).unwrap();
    assert_eq!(r[3].trial_missing, vec!["b".to_string()]);
    // |lag| in pixels per step, with the carried-over estimates: 1, 1, 2, 4, 4, 5 — the reward
    // never rises and follows Eq. 1 of the lag.
    for (k, lag) in [1.0, 1.0, 2.0, 4.0, 4.0, 5.0].into_iter().enumerate() {
        let d: f64 = lag / fx;
        let expected = -10.0 * 0.5 * d * d - 0.001 * (d * d + 1e-5).sqrt();
        assert!(
            (r[k].reward - expected).abs() < 1e-12,
            "step {k}: {} vs {expected}",
            r[k].reward
        );
    }
}

/// A label put on another object about 30 px (0.75 m at 1 m) away for two frames: with the default
/// tracking those frames are misses (flagged, φ stays within a centimetre of where "b" is),
/// with the paper's rule φ follows the decoy.
#[test]
fn tracking_gates_out_a_decoy_over_an_episode() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("decoy");
    write_episode_with_decoy(&dir, 8, |_| 0, &[], &[4, 5]);
    let ep = dreamitate_core::Episode::open(&dir).unwrap();
    let labels = vec!["a".to_string(), "b".to_string()];
    let run = |cfg: &StateConfig| {
        let gt = GroundTruth::new(ep.clone());
        states_of_episode(None, &ep.recording(), 0, &labels, cfg, &gt).unwrap()
    };
    let paper = run(&spatial_config());
    let tracked = run(&StateConfig {
        tracking: StateConfig::default().tracking,
        ..spatial_config()
    });
    let x = |s: &dreamitate_embed::state::FrameState| s.state.blocks[0].values[0];
    for f in [4, 5] {
        assert_eq!(tracked[f].state.missing, vec![false, true], "frame {f}");
        assert!((x(&tracked[f]) - x(&tracked[3])).abs() < 0.01, "frame {f}");
        assert_eq!(paper[f].state.missing, vec![false, false]);
        assert!(x(&paper[f]) < x(&paper[3]) - 0.5, "frame {f}");
    }
    // The true "b" again: measured, where it was before the decoy.
    assert_eq!(tracked[6].state.missing, vec![false, false]);
    assert!((x(&tracked[6]) - x(&tracked[3])).abs() < 0.01);
}

/// A perception whose box for "a" has no area.
struct EmptyBox;

impl dreamitate_embed::perception::Perception for EmptyBox {
    fn observe(
        &self,
        frame: &Frame,
        _at: dreamitate_embed::perception::FrameRef,
    ) -> dreamitate_core::Result<Vec<dreamitate_embed::perception::ObjectObservation>> {
        Ok(vec![dreamitate_embed::perception::ObjectObservation {
            label: "a".into(),
            score: 1.0,
            bbox: BBox::new(3.0, 3.0, 0.0, 4.0),
            mask: dreamitate_core::Mask::from_fn(frame.width(), frame.height(), |x, y| {
                (x, y) == (3, 3)
            }),
        }])
    }
}

#[test]
fn a_box_that_cannot_be_cropped_is_named_with_its_frame_file_and_label() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ep");
    write_episode(&dir, 2, |_| 0, &[]);
    let rec = dreamitate_core::Episode::open(&dir).unwrap().recording();
    let err = dreamitate_embed::tube::object_tubes(
        &rec,
        &EmptyBox,
        &["a".to_string()],
        &dreamitate_embed::tube::CropConfig::default(),
        0.5,
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("000000.png") && err.contains("('a')") && err.contains("cannot crop"),
        "{err}"
    );
}

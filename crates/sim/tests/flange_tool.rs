//! An arm whose URDF ends at the flange (no gripper, no tool centre point) needs the built-in
//! gripper mounted with a tool offset before the scripted demonstrator can place anything:
//! without it IK puts the flange where the fingers should be.

use dreamitate_sim::demo;
use dreamitate_sim::env::{Env, EnvConfig};
use dreamitate_sim::robot::{Geom, Robot, ToolOffset, ToolSpec};
use dreamitate_sim::tasks::{Outcome, TaskKind};
use nalgebra::Isometry3;
use std::path::PathBuf;
use std::sync::Arc;

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/iiwa14_flange.urdf")
}

/// The shipped arm's tool centre point lies 0.115 m along link 7's z: the flange 0.045 m, then
/// the gripper's 0.07 m.
fn flange_tool() -> ToolSpec {
    ToolSpec {
        tcp_link: None,
        offset: Some("0,0,0.115".parse().unwrap()),
    }
}

/// Runs the demonstrator on block-on-block: outcome and the placed cube's final pose.
fn demonstrate(robot: Option<Arc<Robot>>, seed: u64) -> (Outcome, Isometry3<f64>) {
    let cfg = EnvConfig {
        robot,
        ..EnvConfig::default()
    };
    let mut env = Env::new(TaskKind::BlockOnBlock, cfg).unwrap();
    env.reset(seed).unwrap();
    let outcome = demo::run(&mut env, &mut |_| {}).unwrap();
    let placed = env.world().object_pose(1);
    (outcome, placed)
}

#[test]
fn a_bare_flange_arm_misplaces_and_the_tool_offset_fixes_it() {
    let bare = Arc::new(Robot::from_urdf_file(fixture(), None).unwrap());
    assert_eq!(bare.tip_link, "iiwa_link_7");
    let tooled = Arc::new(Robot::from_urdf_file_with_tool(fixture(), &flange_tool()).unwrap());
    for seed in 0..2 {
        let (reference, ref_pose) = demonstrate(None, seed);
        assert!(
            reference.success,
            "built-in arm, seed {seed}: {}",
            reference.detail
        );
        let (without, bare_pose) = demonstrate(Some(bare.clone()), seed);
        let (with, tool_pose) = demonstrate(Some(tooled.clone()), seed);
        let d_bare = bare_pose.translation.vector - ref_pose.translation.vector;
        let d_tool = tool_pose.translation.vector - ref_pose.translation.vector;
        println!(
            "seed {seed}: built-in: {}\n  bare flange: {} (xy {:.1} mm, z {:+.1} mm from the \
             built-in arm's cube)\n  with tool: {} (xy {:.1} mm, z {:+.1} mm)",
            reference.detail,
            without.detail,
            d_bare.xy().norm() * 1e3,
            d_bare.z * 1e3,
            with.detail,
            d_tool.xy().norm() * 1e3,
            d_tool.z * 1e3,
        );
        // Without the tool the cube is let go far above the lower cube.
        assert!(
            !without.success,
            "bare flange, seed {seed}: {}",
            without.detail
        );
        assert!(
            d_bare.z > 0.02,
            "seed {seed}: bare flange {:.1} mm high",
            d_bare.z * 1e3
        );
        assert!(with.success, "with the tool, seed {seed}: {}", with.detail);
        assert!(
            d_tool.norm() < 3e-3,
            "seed {seed}: {:.1} mm from the built-in arm's placement",
            d_tool.norm() * 1e3
        );
    }
}

#[test]
fn the_mounted_tool_reproduces_the_shipped_gripper() {
    let shipped = Robot::iiwa14();
    let tooled = Robot::from_urdf_file_with_tool(fixture(), &flange_tool()).unwrap();
    let base = Isometry3::translation(-0.55, 0.0, 0.0);
    let q = [0.3, 0.8, -0.2, -1.4, 0.4, 0.7, -0.9];
    let a = shipped.tip_pose(&base, &q);
    let b = tooled.tip_pose(&base, &q);
    assert!((a.translation.vector - b.translation.vector).norm() < 1e-9);
    assert!(a.rotation.angle_to(&b.rotation) < 1e-9);
    // The palm sits where the shipped gripper_base box does, in the last body.
    let palm = |r: &Robot, link: &str| {
        let s = r.bodies[7]
            .shapes
            .iter()
            .find(|s| s.link == link)
            .unwrap_or_else(|| panic!("no shape of '{link}'"));
        assert!(matches!(s.geom, Geom::Box { half } if (half[1] - 0.06).abs() < 1e-12));
        s.origin
    };
    let pa = palm(&shipped, "gripper_base");
    let pb = palm(&tooled, "iiwa_link_7+gripper");
    assert!((pa.translation.vector - pb.translation.vector).norm() < 1e-9);
    // Naming the tool centre point link of a URDF that models its gripper changes nothing;
    // a link that does not exist is refused by name.
    let named = ToolSpec {
        tcp_link: Some("tcp".into()),
        offset: None,
    };
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("arm.urdf");
    std::fs::write(&file, include_str!("../../../assets/iiwa14.urdf")).unwrap();
    let same = Robot::from_urdf_file_with_tool(&file, &named).unwrap();
    assert!((same.tip_pose(&base, &q).translation.vector - a.translation.vector).norm() < 1e-12);
    let missing = ToolSpec {
        tcp_link: Some("flange".into()),
        offset: None,
    };
    let err = Robot::from_urdf_file_with_tool(&file, &missing).unwrap_err();
    assert!(err.to_string().contains("'flange' does not exist"), "{err}");
}

#[test]
fn tool_offsets_parse_with_clear_errors() {
    let o: ToolOffset = " 0.01, -0.02 ,0.115".parse().unwrap();
    assert_eq!(o.0.as_slice(), &[0.01, -0.02, 0.115]);
    for (text, says) in [
        ("0,0", "three comma-separated numbers"),
        ("0,0,0.1,0", "got 4 field(s)"),
        ("0,x,0.1", "Y 'x' is not a finite number"),
        ("0,0,NaN", "Z 'NaN' is not a finite number"),
        ("0,0,115", "not millimetres"),
    ] {
        let err = text.parse::<ToolOffset>().unwrap_err().to_string();
        assert!(err.contains(says) && err.contains(text), "{text}: {err}");
    }
}

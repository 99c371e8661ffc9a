//! Imports of the committed fixtures (written by `tests/fixtures/make_fixtures.py` with the
//! Python `rosbags` package and Pillow, not by this crate) checked pixel by pixel against the
//! scene the script draws, and the refusals of broken recordings.

use dreamitate_core::{CoreError, Episode, Pose};
use dreamitate_import::{
    Format, GivenIntrinsics, ImportError, ImportOptions, ImportReport, Progress, Topics, import,
    list,
};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use std::path::{Path, PathBuf};

const W: u32 = 16;
const H: u32 = 12;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

/// The script's colour of frame `k` at `(x, y)`.
fn colour(k: usize, x: u32, y: u32) -> [u8; 3] {
    [16 * x as u8, 20 * y as u8, 40 * k as u8 + 10]
}

/// The script's depth of frame `k` in millimetres (0: no reading at (3, 4)).
fn depth_mm(k: usize, x: u32, y: u32) -> u32 {
    if (x, y) == (3, 4) {
        0
    } else {
        500 + 10 * x + 20 * y + 100 * k as u32
    }
}

fn options(topics: &str) -> ImportOptions {
    ImportOptions {
        topics: topics.parse().unwrap(),
        task: "pour".into(),
        labels: vec!["cup".into()],
        ..ImportOptions::default()
    }
}

fn run(input: &Path, opts: &ImportOptions) -> (tempfile::TempDir, PathBuf, ImportReport) {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("episode");
    let mut events = Vec::new();
    let report = import(input, &out, opts, &mut |p| events.push(p)).unwrap();
    assert!(
        events.contains(&Progress::Wrote {
            done: report.frames,
            total: report.frames
        }),
        "{events:?}"
    );
    (tmp, out, report)
}

/// Opens the written episode and checks every frame against the script's scene: colour
/// within `colour_tolerance` (0 for lossless sources), depth to the millimetre.
fn check_frames(out: &Path, source_frames: &[usize], colour_tolerance: i32) -> Episode {
    let ep = Episode::open(out).unwrap();
    assert_eq!(ep.num_frames(), source_frames.len());
    let cam = ep.camera(0).unwrap();
    assert_eq!((cam.intrinsics.width, cam.intrinsics.height), (W, H));
    assert!(ep.meta().frames.iter().all(|f| f.objects.is_empty()));
    assert!(ep.meta().instances.is_empty());
    for (i, &k) in source_frames.iter().enumerate() {
        let f = ep.frame(0, i).unwrap();
        assert!(ep.instance(0, i).unwrap().is_none());
        let mut worst = 0;
        for y in 0..H {
            for x in 0..W {
                let got = f.rgb().get_pixel(x, y).0;
                let want = colour(k, x, y);
                for c in 0..3 {
                    worst = worst.max((i32::from(got[c]) - i32::from(want[c])).abs());
                }
                let d = f.depth().get(x, y);
                let mm = depth_mm(k, x, y) as f32 * 1e-3;
                assert!((d - mm).abs() < 1e-5, "frame {i} ({x},{y}): {d} vs {mm}");
            }
        }
        assert!(
            worst <= colour_tolerance,
            "frame {i}: colour off by {worst}"
        );
    }
    ep
}

fn times(ep: &Episode) -> Vec<f64> {
    ep.meta().frames.iter().map(|f| f.time).collect()
}

fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < tol)
}

/// `world_from_optical` as the script publishes it at frame `k`: world -> camera_link drifts by
/// 1 mm a tenth of a second; camera_link -> optical is the usual body-to-optical rotation.
fn expected_camera_pose(k: usize) -> Isometry3<f64> {
    let link = Translation3::new(0.5 + 0.001 * k as f64, 0.0, 0.6);
    let optical = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(0.5, -0.5, 0.5, -0.5));
    Isometry3::from_parts(link, UnitQuaternion::identity())
        * Isometry3::from_parts(Translation3::identity(), optical)
}

fn pose_close(p: &Pose, q: &Isometry3<f64>) {
    let d = p.isometry().inverse() * q;
    assert!(d.translation.vector.norm() < 1e-9, "{p:?} vs {q}");
    assert!(d.rotation.angle() < 1e-9, "{p:?} vs {q}");
}

#[test]
fn rosbag_with_default_topics() {
    let (_tmp, out, report) = run(&fixture("camera.bag"), &options(""));
    assert_eq!(report.format, Format::Rosbag);
    assert_eq!(report.sources["colour"], "/camera/color/image_raw");
    assert_eq!(
        report.sources["depth"],
        "/camera/aligned_depth_to_color/image_raw"
    );
    assert_eq!(report.sources["camera_info"], "/camera/color/camera_info");
    assert_eq!(report.sources["joints"], "/joint_states");
    let ep = check_frames(&out, &[0, 1, 2, 3, 4], 0);
    let m = ep.meta();
    assert_eq!(m.task, "pour");
    assert_eq!(m.labels, vec!["cup".to_string()]);
    assert!(
        close(&times(&ep), &[0.0, 0.1, 0.2, 0.3, 0.4], 1e-6),
        "{:?}",
        times(&ep)
    );
    assert!((m.frame_rate_hz - 10.0).abs() < 1e-4);
    let k = ep.camera(0).unwrap().intrinsics;
    assert_eq!((k.fx, k.fy, k.cx, k.cy), (20.0, 21.0, 7.5, 5.5));
    // The camera pose is the tf chain at the first frame; the 4 mm drift is reported.
    pose_close(&ep.camera(0).unwrap().pose, &expected_camera_pose(0));
    assert_eq!(
        report.camera_pose.as_deref(),
        Some("tf world -> camera_color_optical_frame")
    );
    let (moved, turned) = report.camera_motion.unwrap();
    assert!(
        (moved - 0.004).abs() < 1e-9 && turned < 1e-6,
        "{moved} {turned}"
    );
    assert!(
        report.warnings.iter().any(|w| w.contains("4.0 mm")),
        "{:?}",
        report.warnings
    );
    // Joint states at 20 Hz from 20 ms before the first frame: frame k's nearest is 2k.
    assert_eq!(report.joints, vec!["joint1", "joint2", "joint3"]);
    assert_eq!(m.steps.len(), 5);
    for (k, s) in m.steps.iter().enumerate() {
        let j = 2.0 * k as f64;
        assert!(
            close(&s.joints, &[0.1 * j, -0.2 * j, 0.3], 1e-12),
            "{:?}",
            s.joints
        );
        assert_eq!(m.frames[k].step, k);
    }
}

#[test]
fn an_import_opens_as_a_recording_with_its_joints() {
    let (_tmp, out, _) = run(&fixture("camera.bag"), &options(""));
    let rec = dreamitate_core::Recording::open(&out).unwrap();
    assert_eq!(rec.num_frames(), 5);
    assert_eq!(rec.labels(), ["cup".to_string()]);
    let steps = &rec.meta().steps;
    assert!(close(&steps[2].joints, &[0.4, -0.8, 0.3], 1e-12));
    assert!(steps.iter().all(|s| !s.grasping));
    let f = rec.frame(0, 4).unwrap();
    assert_eq!(f.rgb().get_pixel(2, 1).0, colour(4, 2, 1));
}

#[test]
fn a_ros2_bag_folder_is_read_through_its_mcap_file() {
    let tmp = tempfile::tempdir().unwrap();
    let bag = tmp.path().join("rosbag2_run");
    std::fs::create_dir(&bag).unwrap();
    std::fs::copy(fixture("camera.mcap"), bag.join("rosbag2_run_0.mcap")).unwrap();
    let (_t, out, report) = run(&bag, &options(""));
    assert_eq!(report.format, Format::Mcap);
    check_frames(&out, &[0, 1, 2, 3, 4], 0);
}

#[test]
fn a_camera_frame_outside_the_tf_tree_leaves_the_pose_unknown() {
    // Without /tf_static the optical frame is not linked to camera_link.
    let (_tmp, out, report) = run(&fixture("camera.bag"), &options("tf=/tf"));
    assert_eq!(report.camera_pose, None);
    assert!(
        report
            .warnings
            .iter()
            .any(|w| w.contains("camera_color_optical_frame")),
        "{:?}",
        report.warnings
    );
    assert_eq!(
        Episode::open(&out).unwrap().camera(0).unwrap().pose,
        Pose::IDENTITY
    );
}

#[test]
fn compressed_bag_chunks() {
    for name in ["bz2.bag", "lz4.bag"] {
        let (_tmp, out, _) = run(&fixture(name), &options(""));
        check_frames(&out, &[0, 1], 0);
    }
}

#[test]
fn rosbag_bgr8_and_32fc1_in_both_byte_orders() {
    let (_tmp, out, _) = run(
        &fixture("camera.bag"),
        &options("colour=/camera/color/image_bgr,depth=/camera/depth_float/image"),
    );
    check_frames(&out, &[0, 1, 2, 3, 4], 0);
}

#[test]
fn resampling_keeps_the_frames_nearest_the_target_rate() {
    let mut o = options("");
    o.fps = Some(5.0);
    let (_tmp, out, report) = run(&fixture("camera.bag"), &o);
    assert_eq!((report.frames, report.associated), (3, 5));
    let ep = check_frames(&out, &[0, 2, 4], 0);
    assert!(close(&times(&ep), &[0.0, 0.2, 0.4], 1e-6));
    assert_eq!(ep.meta().frame_rate_hz, 5.0);
}

#[test]
fn a_rate_above_the_recordings_keeps_every_frame_at_its_own_rate() {
    let mut o = options("");
    o.fps = Some(30.0);
    let (_tmp, out, report) = run(&fixture("camera.bag"), &o);
    assert_eq!(report.frames, 5);
    assert!(
        (report.frame_rate_hz - 10.0).abs() < 1e-4,
        "{}",
        report.frame_rate_hz
    );
    assert!(
        report
            .warnings
            .iter()
            .any(|w| w.contains("fewer than the 30"))
    );
    check_frames(&out, &[0, 1, 2, 3, 4], 0);
}

#[test]
fn mcap_raw_colour_and_compressed_depth() {
    let (_tmp, out, report) = run(&fixture("camera.mcap"), &options(""));
    assert_eq!(report.format, Format::Mcap);
    assert_eq!(report.sources["colour"], "/camera/color/image_raw");
    assert_eq!(
        report.sources["depth"],
        "/camera/aligned_depth_to_color/image_raw/compressedDepth"
    );
    let ep = check_frames(&out, &[0, 1, 2, 3, 4], 0);
    assert!(close(&times(&ep), &[0.0, 0.1, 0.2, 0.3, 0.4], 1e-6));
    pose_close(&ep.camera(0).unwrap().pose, &expected_camera_pose(0));
    assert_eq!(ep.meta().steps.len(), 5);
    assert!(close(&ep.meta().steps[1].joints, &[0.2, -0.4, 0.3], 1e-12));
}

#[test]
fn mcap_png_and_jpeg_compressed_colour_and_32fc1() {
    let (_tmp, out, _) = run(
        &fixture("camera.mcap"),
        &options("colour=/camera/color/image_raw/compressed,depth=/camera/depth_float/image"),
    );
    check_frames(&out, &[0, 1, 2, 3, 4], 0);
    let (_tmp, out, _) = run(
        &fixture("camera.mcap"),
        &options("colour=/camera/color/image_jpeg/compressed"),
    );
    // JPEG at quality 95 with 4:2:0 chroma subsampling: a ramp of 16 levels a pixel in red
    // comes back within one step.
    check_frames(&out, &[0, 1, 2, 3, 4], 16);
}

#[test]
fn tum_folder_association_depth_factor_and_groundtruth() {
    let (_tmp, out, report) = run(&fixture("tum"), &options(""));
    assert_eq!(report.format, Format::Tum);
    // Colour 2 has no depth within 20 ms.
    assert_eq!((report.colour_images, report.frames), (4, 3));
    let ep = check_frames(&out, &[0, 1, 3], 0);
    assert!(
        close(&times(&ep), &[0.0, 1.0 / 30.0, 3.0 / 30.0], 2e-6),
        "{:?}",
        times(&ep)
    );
    // 5000 units per metre kept, so the 16-bit values are written back unchanged.
    assert!((ep.camera(0).unwrap().depth_scale - 0.0002).abs() < 1e-15);
    let pose = ep.camera(0).unwrap().pose;
    assert!(close(&pose.translation, &[1.3405, 0.6266, 1.6575], 1e-12));
    assert_eq!(report.camera_pose.as_deref(), Some("groundtruth.txt"));
    assert!(ep.meta().steps.is_empty());
}

#[test]
fn tum_with_a_tight_tolerance_finds_nothing() {
    let mut o = options("");
    o.tolerance_s = 0.001;
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ep");
    let err = import(&fixture("tum"), &out, &o, &mut |_| {}).unwrap_err();
    assert!(matches!(err, ImportError::NoFrames { .. }), "{err}");
    assert!(!out.exists());
}

#[test]
fn plain_folder_png_and_jpeg() {
    let mut o = options("");
    o.fps = Some(15.0);
    let (_tmp, out, report) = run(&fixture("plain"), &o);
    assert_eq!(report.format, Format::Folder);
    let ep = check_frames(&out, &[0, 1, 2], 0);
    assert!(close(&times(&ep), &[0.0, 1.0 / 15.0, 2.0 / 15.0], 1e-9));
    assert_eq!(ep.camera(0).unwrap().pose, Pose::IDENTITY);
    assert_eq!(report.camera_pose, None);
    let (_tmp, out, _) = run(&fixture("plain_jpeg"), &o);
    check_frames(&out, &[0, 1], 16);
}

#[test]
fn plain_folder_needs_a_frame_rate_and_honours_depth_scale() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ep");
    let err = import(&fixture("plain"), &out, &options(""), &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("--fps"), "{err}");
    let mut o = options("");
    o.fps = Some(10.0);
    o.depth_scale = Some(0.0005);
    import(&fixture("plain"), &out, &o, &mut |_| {}).unwrap();
    let ep = Episode::open(&out).unwrap();
    // 1,500 units of 0.5 mm at (1, 0) of frame 1: 510 + 100 = 610 units -> 0.305 m.
    let d = ep.frame(0, 1).unwrap().depth().get(1, 0);
    assert!((d - 0.305).abs() < 1e-6, "{d}");
}

#[test]
fn listing_shows_topics_types_counts_and_rates() {
    let l = list(&fixture("camera.bag"), Format::Auto, &mut |_| {}).unwrap();
    assert_eq!(l.format, Format::Rosbag);
    let find = |n: &str| l.streams.iter().find(|s| s.name == n).unwrap();
    let c = find("/camera/color/image_raw");
    assert_eq!((c.message_type.as_str(), c.count), ("sensor_msgs/Image", 5));
    assert!((c.rate_hz().unwrap() - 10.0).abs() < 1e-6);
    assert_eq!(find("/joint_states").count, 12);
    assert_eq!(find("/tf_static").count, 1);
    let m = list(&fixture("camera.mcap"), Format::Auto, &mut |_| {}).unwrap();
    assert_eq!(
        m.streams
            .iter()
            .find(|s| s.name == "/camera/color/camera_info")
            .unwrap()
            .message_type,
        "sensor_msgs/msg/CameraInfo"
    );
    let t = list(&fixture("tum"), Format::Auto, &mut |_| {}).unwrap();
    assert_eq!(t.streams[0].count, 4);
    assert!((t.streams[0].rate_hz().unwrap() - 30.0).abs() < 1e-3);
}

/// Runs an import that must fail; checks nothing is left at the destination or beside it.
fn refused(input: &Path, opts: &ImportOptions) -> ImportError {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ep");
    let err = import(input, &out, opts, &mut |_| {}).unwrap_err();
    assert!(!out.exists(), "{err}");
    let left: Vec<_> = std::fs::read_dir(tmp.path()).unwrap().collect();
    assert!(left.is_empty(), "{err}: {left:?}");
    err
}

#[test]
fn truncated_bag_and_mcap_are_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    for name in ["camera.bag", "camera.mcap"] {
        let bytes = std::fs::read(fixture(name)).unwrap();
        let cut = tmp.path().join(name);
        std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
        let err = refused(&cut, &options(""));
        assert!(matches!(err, ImportError::Corrupt { .. }), "{err}");
        assert!(err.to_string().contains(name), "{err}");
    }
    let bytes = std::fs::read(fixture("camera.bag")).unwrap();
    let cut = tmp.path().join("cut.bag");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    assert!(
        refused(&cut, &options(""))
            .to_string()
            .contains("truncated")
    );
}

/// `camera.bag` with every CameraInfo's fx replaced by `value` (the bag's chunks are not
/// compressed, so K's doubles are in the file as written).
fn bag_with_fx(dir: &Path, value: f64) -> PathBuf {
    let k: Vec<u8> = [20.0f64, 0.0, 7.5, 0.0, 21.0]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let mut bytes = std::fs::read(fixture("camera.bag")).unwrap();
    let mut found = 0;
    for at in 0..bytes.len() - k.len() {
        if bytes[at..at + k.len()] == k[..] {
            bytes[at..at + 8].copy_from_slice(&value.to_le_bytes());
            found += 1;
        }
    }
    assert_eq!(found, 5);
    let path = dir.join("nan.bag");
    std::fs::write(&path, bytes).unwrap();
    path
}

#[test]
fn nan_intrinsics_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let err = refused(&bag_with_fx(tmp.path(), f64::NAN), &options(""));
    assert!(
        matches!(err, ImportError::MissingIntrinsics { .. }),
        "{err}"
    );
    assert!(err.to_string().contains("not finite"), "{err}");
}

#[test]
fn unknown_encoding_is_named() {
    let err = refused(
        &fixture("camera.bag"),
        &options("colour=/camera/color/image_yuv"),
    );
    assert!(matches!(err, ImportError::UnknownEncoding { .. }), "{err}");
    assert!(err.to_string().contains("yuv422"), "{err}");
    assert!(err.to_string().contains("/camera/color/image_yuv"), "{err}");
}

#[test]
fn missing_camera_info_needs_intrinsics() {
    let err = refused(&fixture("no_info.bag"), &options(""));
    assert!(
        matches!(err, ImportError::MissingIntrinsics { .. }),
        "{err}"
    );
    assert!(err.to_string().contains("--intrinsics"), "{err}");
    let mut o = options("");
    o.intrinsics = Some("20,21,7.5,5.5".parse::<GivenIntrinsics>().unwrap());
    let (_tmp, out, _) = run(&fixture("no_info.bag"), &o);
    let ep = check_frames(&out, &[0, 1], 0);
    assert_eq!(ep.camera(0).unwrap().intrinsics.fy, 21.0);
}

#[test]
fn depth_of_another_size_is_not_registered() {
    let err = refused(
        &fixture("camera.bag"),
        &options("depth=/camera/depth_small/image"),
    );
    assert!(matches!(err, ImportError::NotRegistered { .. }), "{err}");
    assert!(err.to_string().contains("8x6"), "{err}");
}

#[test]
fn bad_choices_are_refused() {
    let err = refused(&fixture("camera.bag"), &options("depth=/nope"));
    assert!(matches!(err, ImportError::Topic { .. }), "{err}");
    let err = refused(&fixture("camera.bag"), &options("colour=/joint_states"));
    assert!(err.to_string().contains("sensor_msgs/JointState"), "{err}");
    let mut o = options("");
    let mut given: GivenIntrinsics = "20,21,7.5,5.5".parse().unwrap();
    (given.width, given.height) = (Some(640), Some(480));
    o.intrinsics = Some(given);
    let err = refused(&fixture("camera.bag"), &o);
    assert!(err.to_string().contains("640x480"), "{err}");
    assert!("colour=/a,size=/b".parse::<Topics>().is_err());
    assert!("1,2,3".parse::<GivenIntrinsics>().is_err());
    let mut o = options("");
    o.fps = Some(f64::NAN);
    assert!(matches!(
        refused(&fixture("camera.bag"), &o),
        ImportError::Options(_)
    ));
}

#[test]
fn an_existing_destination_is_refused_untouched() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ep");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("keep"), b"x").unwrap();
    let err = import(&fixture("camera.bag"), &out, &options(""), &mut |_| {}).unwrap_err();
    assert!(
        matches!(err, ImportError::Episode(CoreError::AlreadyExists { .. })),
        "{err}"
    );
    assert_eq!(std::fs::read(out.join("keep")).unwrap(), b"x");
}

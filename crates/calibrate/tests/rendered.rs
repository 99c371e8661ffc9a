//! End to end in the simulator: the arm holds the rendered checkerboard at seeded poses in
//! front of the default camera, the frames pass through the sensor model, and the camera's
//! pose is recovered from the recording alone (images and the robot's log); the simulator's
//! true camera pose is the answer it is checked against.

use dreamitate_calibrate::{Checkerboard, calibrate_recording};
use dreamitate_core::Recording;
use dreamitate_sim::calibration::{CalibrationConfig, record_calibration};
use dreamitate_sim::sensor::SensorModel;

/// The bound: 2 mm and 0.3° from the true pose.
const MAX_POSITION_M: f64 = 2e-3;
const MAX_ROTATION_DEG: f64 = 0.3;

/// Records `poses` views at `width`×`height` through `sensor` and calibrates them; returns the
/// position and rotation errors, the views used and the reprojection RMS.
fn run(sensor: SensorModel, seed: u64, width: u32, height: u32) -> (f64, f64, usize, f64) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("calib");
    let cfg = CalibrationConfig {
        poses: 12,
        width,
        height,
        sensor,
        ..CalibrationConfig::default()
    };
    let truth = record_calibration(&cfg, seed, &out, &|_, _| {}).unwrap();
    let rec = Recording::open(&out).unwrap();
    let b = cfg.board;
    let board = Checkerboard::new(b.cols, b.rows, b.square).unwrap();
    let got = calibrate_recording(&rec, 0, &board).unwrap();
    let d = truth.camera.inverse() * got.hand_eye.base_from_camera;
    let y = truth.tool_from_board.inverse() * got.hand_eye.tool_from_board;
    eprintln!(
        "{sensor} seed {seed} {width}x{height}: {:.3} mm, {:.4}°, {} views ({} skipped), \
         rms {:.3} px, board mount off {:.3} mm, σ {:.3} mm {:.4}°",
        1e3 * d.translation.vector.norm(),
        d.rotation.angle().to_degrees(),
        got.used.len(),
        got.skipped.len(),
        got.hand_eye.rms_px,
        1e3 * y.translation.vector.norm(),
        1e3 * got.hand_eye.sigma_position_m,
        got.hand_eye.sigma_rotation_deg,
    );
    (
        d.translation.vector.norm(),
        d.rotation.angle().to_degrees(),
        got.used.len(),
        got.hand_eye.rms_px,
    )
}

#[test]
fn the_camera_is_recovered_within_2_mm_and_0_3_degrees_with_the_realsense_model() {
    for (sensor, seed) in [
        (SensorModel::Ideal, 1),
        (SensorModel::RealSense, 1),
        (SensorModel::RealSense, 2),
    ] {
        let (pos, rot, used, rms) = run(sensor, seed, 640, 480);
        assert!(
            used >= 10,
            "{sensor} seed {seed}: only {used} of 12 views used"
        );
        assert!(rms < 0.5, "{sensor} seed {seed}: rms {rms} px");
        assert!(
            pos <= MAX_POSITION_M && rot <= MAX_ROTATION_DEG,
            "{sensor} seed {seed}: {:.3} mm, {rot:.4}°",
            1e3 * pos
        );
    }
}

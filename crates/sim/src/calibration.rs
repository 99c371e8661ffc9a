//! A calibration target the camera can see, and recordings of it held by the arm.
//!
//! Hand-eye calibration needs views of a known target fixed to the tool at several arm poses.
//! The target is a printed checkerboard drawn into each rendered frame as a flat textured quad
//! rigidly mounted on the tool centre point (by a bracket that is not drawn). It is drawn after
//! the ray caster, not added as a collider, for two reasons: the renderer's procedural
//! textures are 3D patterns of one colour pair with no printed margin, and a real camera
//! integrates light over each pixel's area, which the corner detector's sub-pixel accuracy
//! relies on; the ray caster shoots one ray per pixel, whose staircase edges would bias every
//! corner by up to a quarter of a pixel. The quad is therefore supersampled (4×4 rays per
//! pixel it touches), depth-tested against the rendered scene (the arm in front of it hides
//! it, it hides what is behind it) and shaded with the renderer's light, before the sensor
//! model ([`crate::sensor`]) adds its noise, blur and colour shifts to the whole frame.
//!
//! The board frame follows the OpenCV convention that `dreamitate-calibrate` uses: origin at
//! inner corner `(0, 0)`, x along the `cols` inner corners, y along the `rows`, z into the
//! board (the printed face is seen from its −z side), and the square between inner corners
//! `(0, 0)` and `(1, 1)` dark.
//!
//! [`record_calibration`] writes an episode of such views: one frame per arm pose, each step's
//! `ee_pose` the tool pose the robot reports (forward kinematics of its joints), which is all
//! a calibration reads besides the images. The board's true mount on the tool is kept in the
//! episode's extras for tests; the camera's true pose is the view's camera record.

use crate::record::RecordError;
use crate::render::{Rendered, Renderer, encode_srgb, srgb_decode_lut, srgb_lut};
use crate::sensor::{Sensor, SensorInfo, SensorModel};
use crate::views::default_view;
use crate::world::{EffectorKind, PhysicsConfig, World};
use dreamitate_core::{
    Camera, DepthImage, EpisodeMeta, EpisodeWriter, Frame, FrameRecord, InstanceImage, Pose,
    RgbImage, StepRecord, ViewMeta,
};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Supersamples per pixel side on the board: 16 rays per pixel put an edge's coverage within
/// 1/16 of a pixel's area, well below the sensor's noise.
const SUPERSAMPLE: usize = 4;
/// Linear albedo of the printed dark squares (matte black ink) and of the paper.
const DARK_ALBEDO: f32 = 0.04;
const PAPER_ALBEDO: f32 = 0.8;
/// Linear albedo of the board's unprinted back.
const BACK_ALBEDO: f32 = 0.35;
/// Finger gap while the gripper holds the board's mount, metres.
const HOLD_GAP: f64 = 0.01;
/// Simulated seconds the arm takes from one pose to the next.
const MOVE_SECONDS: f64 = 0.5;
/// Seconds between frames: one frame per pose, each its own control step.
const POSE_PERIOD: f64 = 1.0;
/// Fraction of the image kept clear around the board in every view, so the detector sees
/// the whole board and its margin.
const IMAGE_MARGIN: f64 = 0.04;
/// The board must face the camera within this angle (degrees): the corners of a board seen
/// more obliquely are found less precisely.
const MAX_VIEW_ANGLE_DEG: f64 = 60.0;
/// Lowest height of any board corner above the table top, metres.
const MIN_HEIGHT: f64 = 0.01;
/// Candidate poses tried per pose asked for before the recording gives up.
const ATTEMPTS_PER_POSE: usize = 30;

/// A printed checkerboard: inner corners along x (`cols`) and y (`rows`), the side of a square
/// and the white margin around the outer squares, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PrintedBoard {
    pub cols: u32,
    pub rows: u32,
    pub square: f64,
    pub margin: f64,
}

impl Default for PrintedBoard {
    /// 6×5 inner corners of 25 mm with a 15 mm margin: 20 × 17.5 cm, small enough to stay in
    /// the default view's field while it turns.
    fn default() -> Self {
        Self {
            cols: 6,
            rows: 5,
            square: 0.025,
            margin: 0.015,
        }
    }
}

impl PrintedBoard {
    fn check(&self) -> Result<(), RecordError> {
        let ok = |v: f64| (0.0..1.0).contains(&v);
        if self.cols < 2 || self.rows < 2 || self.cols > 64 || self.rows > 64 {
            return Err(RecordError::Config(format!(
                "a {}x{} board: each side needs 2 to 64 inner corners",
                self.cols, self.rows
            )));
        }
        if !(ok(self.square) && self.square > 0.0 && ok(self.margin)) {
            return Err(RecordError::Config(format!(
                "board square {} m and margin {} m must be positive (the margin may be 0) and \
                 below a metre",
                self.square, self.margin
            )));
        }
        Ok(())
    }

    /// The board's outline (its paper's corners), board frame.
    pub fn outline(&self) -> [Point3<f64>; 4] {
        let (x0, y0) = (-self.square - self.margin, -self.square - self.margin);
        let x1 = self.cols as f64 * self.square + self.margin;
        let y1 = self.rows as f64 * self.square + self.margin;
        [
            Point3::new(x0, y0, 0.0),
            Point3::new(x1, y0, 0.0),
            Point3::new(x1, y1, 0.0),
            Point3::new(x0, y1, 0.0),
        ]
    }

    /// The board's centre, board frame.
    pub fn centre(&self) -> Point3<f64> {
        Point3::new(
            0.5 * (self.cols - 1) as f64 * self.square,
            0.5 * (self.rows - 1) as f64 * self.square,
            0.0,
        )
    }

    /// Printed albedo at board-plane point `(x, y)`, `None` off the paper.
    fn albedo(&self, x: f64, y: f64) -> Option<f32> {
        let s = self.square;
        let [lo, _, hi, _] = self.outline();
        if !(x >= lo.x && x <= hi.x && y >= lo.y && y <= hi.y) {
            return None;
        }
        let (i, j) = ((x / s).floor(), (y / s).floor());
        let printed = i >= -1.0 && j >= -1.0 && i < self.cols as f64 && j < self.rows as f64;
        // Square (i, j) lies between inner corners (i, j) and (i + 1, j + 1); (0, 0) is dark.
        let dark = printed && (i as i64 + j as i64).rem_euclid(2) == 0;
        Some(if dark { DARK_ALBEDO } else { PAPER_ALBEDO })
    }

    /// `rendered`, a view of `camera`, with the board at `world_from_board` drawn into it
    /// (supersampled, depth-tested against what is there, shaded with `renderer`'s light); its
    /// pixels get `instance_id`.
    pub fn draw(
        &self,
        renderer: &Renderer,
        camera: &Camera,
        world_from_board: &Isometry3<f64>,
        instance_id: u16,
        rendered: Rendered,
    ) -> Rendered {
        let (mut rgb, mut depth) = rendered.frame.into_parts();
        let mut instance = rendered.instance;
        self.draw_pixels(
            renderer,
            camera,
            world_from_board,
            (instance_id, &mut instance),
            &mut rgb,
            &mut depth,
        );
        Rendered {
            frame: Frame::new(rgb, depth).expect("drawing keeps the image size"),
            instance,
        }
    }

    /// [`PrintedBoard::draw`] on the images themselves.
    fn draw_pixels(
        &self,
        renderer: &Renderer,
        camera: &Camera,
        world_from_board: &Isometry3<f64>,
        (instance_id, instance): (u16, &mut InstanceImage),
        rgb: &mut RgbImage,
        depth: &mut DepthImage,
    ) {
        let k = &camera.intrinsics;
        let (w, h) = (rgb.width() as usize, rgb.height() as usize);
        if w == 0 || h == 0 || (depth.width(), depth.height()) != (rgb.width(), rgb.height()) {
            return;
        }
        let board_from_camera = world_from_board.inverse() * camera.pose.isometry();
        let origin = board_from_camera.translation.vector;
        let rot = board_from_camera.rotation;
        // The printed face is seen from −z; from +z the camera sees the plain back.
        let front = origin.z < 0.0;
        let light = Vector3::from(renderer.light_dir.map(f64::from));
        let light = if light.norm() > 0.0 {
            light.normalize()
        } else {
            Vector3::z()
        };
        let normal = world_from_board.rotation * Vector3::z() * if front { -1.0 } else { 1.0 };
        let intensity =
            renderer.ambient as f64 + renderer.light as f64 * normal.dot(&light).max(0.0);
        // Screen rectangle of the outline (the whole image if a corner is behind the camera).
        let camera_from_board = board_from_camera.inverse();
        let mut rect = (w as f64, h as f64, 0.0f64, 0.0f64);
        for p in self.outline() {
            let c = camera_from_board * p;
            match k.project([c.x, c.y, c.z]) {
                Some([u, v]) => {
                    rect = (rect.0.min(u), rect.1.min(v), rect.2.max(u), rect.3.max(v));
                }
                None => {
                    rect = (0.0, 0.0, w as f64, h as f64);
                    break;
                }
            }
        }
        let x0 = (rect.0.floor() - 1.0).clamp(0.0, w as f64) as usize;
        let y0 = (rect.1.floor() - 1.0).clamp(0.0, h as f64) as usize;
        let x1 = (rect.2.ceil() + 1.0).clamp(0.0, w as f64) as usize;
        let y1 = (rect.3.ceil() + 1.0).clamp(0.0, h as f64) as usize;
        // Board-plane hit of the camera ray through pixel coordinates (u, v): the point and
        // the depth along the optical axis (the ray's z is 1 in the camera frame).
        let hit = |u: f64, v: f64| -> Option<(f64, f64, f64)> {
            let d = rot * Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0);
            if d.z.abs() < 1e-12 {
                return None;
            }
            let t = -origin.z / d.z;
            (t > 0.0).then(|| (origin.x + t * d.x, origin.y + t * d.y, t))
        };
        let decode = srgb_decode_lut();
        let lut = srgb_lut();
        let n = (SUPERSAMPLE * SUPERSAMPLE) as f64;
        for y in y0..y1 {
            for x in x0..x1 {
                let i = y * w + x;
                let scene = depth.as_raw()[i];
                let nearer = |t: f64| scene <= 0.0 || t < scene as f64;
                let px = &mut (**rgb)[3 * i..3 * i + 3];
                let before = [0, 1, 2].map(|c| decode[px[c] as usize] as f64);
                let mut acc = [0.0f64; 3];
                let mut covered = false;
                for sy in 0..SUPERSAMPLE {
                    for sx in 0..SUPERSAMPLE {
                        let u = x as f64 + (sx as f64 + 0.5) / SUPERSAMPLE as f64;
                        let v = y as f64 + (sy as f64 + 0.5) / SUPERSAMPLE as f64;
                        let paper = hit(u, v).and_then(|(bx, by, t)| {
                            if !nearer(t) {
                                return None;
                            }
                            let a = self.albedo(bx, by)?;
                            Some(if front { a } else { BACK_ALBEDO })
                        });
                        match paper {
                            Some(a) => {
                                covered = true;
                                let c = a as f64 * intensity;
                                acc.iter_mut().for_each(|v| *v += c);
                            }
                            None => acc.iter_mut().zip(&before).for_each(|(v, b)| *v += b),
                        }
                    }
                }
                if !covered {
                    continue;
                }
                for c in 0..3 {
                    px[c] = encode_srgb(lut, (acc[c] / n) as f32);
                }
                if let Some((bx, by, t)) = hit(x as f64 + 0.5, y as f64 + 0.5)
                    && nearer(t)
                    && self.albedo(bx, by).is_some()
                {
                    depth.as_raw_mut()[i] = t as f32;
                    instance.as_raw_mut()[i] = instance_id;
                }
            }
        }
    }
}

/// Settings of a calibration recording.
#[derive(Debug, Clone)]
pub struct CalibrationConfig {
    /// Arm poses, one frame each.
    pub poses: usize,
    pub width: u32,
    pub height: u32,
    pub board: PrintedBoard,
    /// The board's mount: its pose in the tool frame.
    pub tool_from_board: Isometry3<f64>,
    /// Largest turn of the board away from facing the camera, degrees.
    pub max_tilt_deg: f64,
    /// Largest shift of the board from the middle of its range, metres (each axis).
    pub max_shift: f64,
    pub renderer: Renderer,
    pub sensor: SensorModel,
    pub jpeg_quality: Option<u8>,
    /// Leave out the instance images and the ground truth (see
    /// [`crate::record::RecordConfig::camera_only`]).
    pub camera_only: bool,
    pub overwrite: bool,
}

/// Where the default view sees the board best: its centre 10 cm above the table centre.
const BOARD_HOME: [f64; 3] = [0.0, 0.0, 0.10];
/// Height of the tool centre point above the board's centre in the home pose: enough that
/// the fingers and the wrist, nearer the camera than the board, project above it.
const TOOL_ABOVE_BOARD: f64 = 0.15;

/// The board facing the default camera (its axes the camera's: x to the image's right, y down
/// the image, z along the optical axis), its centre at [`BOARD_HOME`].
fn home_board(board: &PrintedBoard) -> Isometry3<f64> {
    let facing = default_view(160, 120).pose.isometry().rotation;
    Isometry3::from_parts(Translation3::from(Vector3::from(BOARD_HOME)), facing)
        * Translation3::from(-board.centre().coords)
}

/// The default mount: the board [`TOOL_ABOVE_BOARD`] below the tool centre point, its printed
/// face turned to the default camera when the gripper points down.
pub fn default_mount(board: &PrintedBoard) -> Isometry3<f64> {
    let tool = Isometry3::from_parts(
        Translation3::new(
            BOARD_HOME[0],
            BOARD_HOME[1],
            BOARD_HOME[2] + TOOL_ABOVE_BOARD,
        ),
        crate::world::gripper_down(0.0),
    );
    tool.inverse() * home_board(board)
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        let board = PrintedBoard::default();
        Self {
            poses: 12,
            width: 640,
            height: 480,
            board,
            tool_from_board: default_mount(&board),
            max_tilt_deg: 30.0,
            max_shift: 0.04,
            renderer: Renderer::default(),
            sensor: SensorModel::Ideal,
            jpeg_quality: None,
            camera_only: false,
            overwrite: false,
        }
    }
}

/// What a calibration recording produced (the simulator's truth, for tests and reports).
#[derive(Debug, Clone)]
pub struct CalibrationSummary {
    pub frames: usize,
    /// The camera's true pose, `world_from_camera`.
    pub camera: Isometry3<f64>,
    pub tool_from_board: Isometry3<f64>,
}

/// Whether the whole board at `world_from_board` is in `camera`'s view with a margin, faces it
/// closely enough and stays above the table.
fn usable(board: &PrintedBoard, camera: &Camera, world_from_board: &Isometry3<f64>) -> bool {
    let k = &camera.intrinsics;
    let (mw, mh) = (
        IMAGE_MARGIN * k.width as f64,
        IMAGE_MARGIN * k.height as f64,
    );
    let camera_from_world = camera.pose.isometry().inverse();
    let inside = board.outline().iter().all(|p| {
        let wp = world_from_board * p;
        let c = camera_from_world * wp;
        wp.z >= MIN_HEIGHT
            && k.project([c.x, c.y, c.z]).is_some_and(|[u, v]| {
                u >= mw && v >= mh && u <= k.width as f64 - mw && v <= k.height as f64 - mh
            })
    });
    let centre = world_from_board * board.centre();
    let to_camera = (camera.pose.isometry().translation.vector - centre.coords).normalize();
    let facing = -(world_from_board.rotation * Vector3::z());
    inside && facing.dot(&to_camera) >= MAX_VIEW_ANGLE_DEG.to_radians().cos()
}

/// Records the arm holding `config.board` at `config.poses` seeded poses in front of the
/// default camera, as an episode at `out`; `progress(done, total)` after each frame.
///
/// Each pose turns the board about a random axis by up to `max_tilt_deg` and shifts it by up
/// to `max_shift`; the arm moves there by inverse kinematics, and a pose whose board leaves
/// the view, faces away or dips to the table is replaced by another draw.
pub fn record_calibration(
    config: &CalibrationConfig,
    seed: u64,
    out: &Path,
    progress: &dyn Fn(u64, u64),
) -> Result<CalibrationSummary, RecordError> {
    config.board.check()?;
    if !(3..=200).contains(&config.poses) {
        return Err(RecordError::Config(format!(
            "poses must be within 3..=200, got {}",
            config.poses
        )));
    }
    if !(8..=4096).contains(&config.width) || !(8..=4096).contains(&config.height) {
        return Err(RecordError::Config(format!(
            "image size {}x{} must be within 8..=4096 on each side",
            config.width, config.height
        )));
    }
    // Ranges exclude NaN and the infinities.
    if !((0.0..=80.0).contains(&config.max_tilt_deg) && (0.0..=0.2).contains(&config.max_shift)) {
        return Err(RecordError::Config(format!(
            "tilt {}° must be within 0..=80 and shift {} m within 0..=0.2",
            config.max_tilt_deg, config.max_shift
        )));
    }
    let info = SensorInfo {
        model: config.sensor,
        jpeg_quality: config.jpeg_quality,
    };
    let mut sensor = Sensor::new(info, seed, 0)?;
    let camera = default_view(config.width, config.height);
    let views = vec![ViewMeta {
        name: "default".into(),
        camera,
        sensor: Some(info),
    }];
    let mut world = World::new(EffectorKind::Robot, PhysicsConfig::default())?;
    let board_id = world.instances().keys().max().map_or(1, |m| m + 1);
    let writer = EpisodeWriter::create(out, views.clone(), config.overwrite)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mount = config.tool_from_board;
    let home = home_board(&config.board);
    let mut steps = Vec::with_capacity(config.poses);
    let mut frames = Vec::with_capacity(config.poses);
    let mut attempts = 0;
    let tilt = config.max_tilt_deg.to_radians();
    let shift = config.max_shift;
    while frames.len() < config.poses {
        attempts += 1;
        if attempts > ATTEMPTS_PER_POSE * config.poses {
            return Err(RecordError::Config(format!(
                "only {} of {} arm poses showed the whole board after {} tries: lower the \
                 tilt or the shift, or use a smaller board",
                frames.len(),
                config.poses,
                attempts - 1
            )));
        }
        let axis = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let angle = rng.random_range(0.3 * tilt..=tilt.max(1e-9));
        let turn = match nalgebra::Unit::try_new(axis, 1e-6) {
            Some(a) => UnitQuaternion::from_axis_angle(&a, angle),
            None => UnitQuaternion::identity(),
        };
        let offset = Vector3::new(
            rng.random_range(-shift..=shift),
            rng.random_range(-shift..=shift),
            rng.random_range(-shift..=shift),
        );
        // Turn about the board's centre, in the board's own frame.
        let c = config.board.centre().coords;
        let target_board = Translation3::from(offset)
            * home
            * Translation3::from(c)
            * turn
            * Translation3::from(-c);
        if !usable(&config.board, &camera, &target_board) {
            continue;
        }
        let target_tool = target_board * mount.inverse();
        world.move_tool(&target_tool, HOLD_GAP, MOVE_SECONDS, &mut |_| {});
        let state = world.robot_state();
        let world_from_board = state.ee_pose * mount;
        // The arm may not reach the target exactly: what counts is where it is.
        if !usable(&config.board, &camera, &world_from_board) {
            continue;
        }
        let index = frames.len();
        let Rendered {
            mut frame,
            instance,
        } = config.board.draw(
            &config.renderer,
            &camera,
            &world_from_board,
            board_id,
            world.render(&config.renderer, &camera),
        );
        sensor.apply(&camera, &mut frame, index as u64)?;
        writer.write_frame(0, index, &frame, (!config.camera_only).then_some(&instance))?;
        let time = index as f64 * POSE_PERIOD;
        steps.push(StepRecord {
            time,
            joints: state.joints,
            ee_pose: Pose::from_isometry(&state.ee_pose),
            gripper: state.gripper,
            holding: None,
            grasping: Some(true),
            action: None,
        });
        frames.push(FrameRecord {
            time,
            step: index,
            objects: Vec::new(),
        });
        progress(frames.len() as u64, config.poses as u64);
    }
    let mut meta = EpisodeMeta::new("calibration", Vec::new(), views);
    meta.instances = world.instances().clone();
    meta.instances.insert(board_id, "calibration-board".into());
    meta.control_rate_hz = 1.0 / POSE_PERIOD;
    meta.frame_rate_hz = 1.0 / POSE_PERIOD;
    meta.steps = steps;
    meta.frames = frames;
    meta.seed = Some(seed);
    meta.extra
        .insert("calibration_board".into(), serde_json::json!(config.board));
    meta.extra.insert(
        "tool_from_board".into(),
        serde_json::json!(Pose::from_isometry(&mount)),
    );
    let meta = if config.camera_only {
        meta.camera_only()
    } else {
        meta
    };
    let frames = meta.frames.len();
    writer.finish(meta)?;
    Ok(CalibrationSummary {
        frames,
        camera: camera.pose.isometry(),
        tool_from_board: mount,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A grey view of `camera` with nothing hit, or everything at `depth` metres.
    fn blank(camera: &Camera, depth: f32) -> Rendered {
        let (w, h) = (camera.intrinsics.width, camera.intrinsics.height);
        let mut d = DepthImage::new(w, h);
        d.as_raw_mut().fill(depth);
        Rendered {
            frame: Frame::new(
                RgbImage::from_pixel(w, h, dreamitate_core::Rgb([128; 3])),
                d,
            )
            .unwrap(),
            instance: InstanceImage::new(w, h),
        }
    }

    #[test]
    fn the_board_is_drawn_where_it_projects_with_its_dark_square_first() {
        let board = PrintedBoard::default();
        let camera = default_view(320, 240);
        let cam = camera.pose.isometry();
        // Facing the camera 0.8 m ahead, its centre on the optical axis.
        let world_from_board = cam
            * Isometry3::translation(0.0, 0.0, 0.8)
            * Translation3::from(-board.centre().coords);
        let drawn = board.draw(
            &Renderer::default(),
            &camera,
            &world_from_board,
            9,
            blank(&camera, 0.0),
        );
        let (rgb, depth, inst) = (drawn.frame.rgb(), drawn.frame.depth(), &drawn.instance);
        let k = camera.intrinsics;
        let at = |p: Point3<f64>| {
            let c = cam.inverse() * (world_from_board * p);
            let [u, v] = k.project([c.x, c.y, c.z]).unwrap();
            (u as u32, v as u32)
        };
        let s = board.square;
        let grey = |(u, v): (u32, u32)| rgb.get_pixel(u, v)[1];
        // Middle of square (0, 0) dark, of (1, 0) and of the margin light.
        let dark = grey(at(Point3::new(0.5 * s, 0.5 * s, 0.0)));
        let light = grey(at(Point3::new(1.5 * s, 0.5 * s, 0.0)));
        let margin = grey(at(Point3::new(-s - 0.5 * board.margin, 0.5 * s, 0.0)));
        assert!(
            dark < 60 && light > 180 && margin > 180,
            "{dark} {light} {margin}"
        );
        // Depth along the optical axis and the id where the board is, nothing beside it.
        let (u, v) = at(board.centre());
        let z = depth.get(u, v);
        assert!((z - 0.8).abs() < 1e-4, "{z}");
        assert_eq!(inst.get(u, v), 9);
        assert_eq!(inst.get(2, 2), 0);
        assert_eq!(rgb.get_pixel(2, 2)[0], 128);
        // A nearer surface hides it: with everything at 0.5 m nothing is drawn.
        let near = blank(&camera, 0.5);
        let drawn = board.draw(
            &Renderer::default(),
            &camera,
            &world_from_board,
            9,
            near.clone(),
        );
        assert_eq!(drawn, near);
    }

    #[test]
    fn a_recording_has_one_frame_per_pose_with_the_whole_board_in_view() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("calib");
        let cfg = CalibrationConfig {
            poses: 4,
            width: 160,
            height: 120,
            ..CalibrationConfig::default()
        };
        let truth = record_calibration(&cfg, 3, &out, &|_, _| {}).unwrap();
        assert_eq!(truth.frames, 4);
        let ep = dreamitate_core::Episode::open(&out).unwrap();
        let meta = ep.meta();
        assert_eq!((meta.frames.len(), meta.steps.len()), (4, 4));
        let id = meta.instance_id("calibration-board").unwrap();
        let camera = ep.camera(0).unwrap();
        assert_eq!(camera.pose.isometry(), truth.camera);
        let mut turns = Vec::new();
        for (f, rec) in meta.frames.iter().enumerate() {
            let tool = meta.steps[rec.step].ee_pose.isometry();
            let board = tool * truth.tool_from_board;
            turns.push(board.rotation);
            // The board's outline projects inside the image, and its pixels carry its id.
            for p in cfg.board.outline() {
                let [u, v] = camera.project_world((board * p).coords.into()).unwrap();
                assert!(
                    u > 0.0 && v > 0.0 && u < 160.0 && v < 120.0,
                    "frame {f}: {u} {v}"
                );
            }
            let inst = ep.instance(0, f).unwrap().unwrap();
            let pixels = inst.as_raw().iter().filter(|&&i| i == id).count();
            assert!(pixels > 500, "frame {f}: {pixels} board pixels");
        }
        // The poses differ in orientation, not only in position.
        assert!(turns[0].angle_to(&turns[1]) > 0.05);
        // Too few poses and impossible tilts are refused.
        for bad in [
            CalibrationConfig {
                poses: 2,
                ..cfg.clone()
            },
            CalibrationConfig {
                max_tilt_deg: 95.0,
                ..cfg.clone()
            },
        ] {
            let e = record_calibration(&bad, 3, &dir.path().join("bad"), &|_, _| {});
            assert!(matches!(e, Err(RecordError::Config(_))), "{e:?}");
        }
    }
}

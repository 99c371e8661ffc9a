//! The robot interface the imitation loop drives, and its implementation by the simulator.
//!
//! Everything above [`Robot`] (state building, the PILQR agent, learning and evaluation) sees
//! only RGB-D frames, the arm's proprioception and a success verdict; it never learns whether
//! it talks to the simulator or to hardware.
//!
//! ## Implementing [`Robot`] for a real arm and camera
//! - [`Robot::reset`]: move the arm to its home pose, have the objects placed for start
//!   number `start` (an operator prompt, or a scripted placement), then run the grasp
//!   primitive, so the episode begins as the demonstration did: holding the object at carrying
//!   height. `start` numbers must map to distinct placements within the start region the
//!   experiment uses (10 cm around the demonstration's in the paper).
//! - [`Robot::observe`]: one synchronised RGB-D frame per calibrated camera (depth in metres,
//!   registered to the colour image, [`Camera`] with intrinsics and `world_from_camera` pose);
//!   `segmentation` stays `None` unless a sensor really provides instance ids.
//! - [`Robot::apply`]: a Cartesian move of the tool by `[dx, dy, dz, dyaw]` in the world frame
//!   with the gripper pointing down, clipped to the paper's 3 cm / 10° per step, that returns
//!   once the move (one control period) is complete.
//! - [`Robot::grasp`] / [`Robot::release`]: close / open the gripper.
//! - [`Robot::verdict`]: the experimenter's success judgement after the episode. It is
//!   recorded next to learning statistics and never feeds the learner.

use crate::error::{ImitateError, Result};
use dreamitate_core::{Camera, Frame, InstanceImage, SensorInfo, SensorModel};
use dreamitate_sim::env::{Env, EnvConfig};
use dreamitate_sim::render::{Renderer, black_out_patches};
use dreamitate_sim::sensor::Sensor;
use dreamitate_sim::surfaces::SceneStyle;
use dreamitate_sim::tasks::TaskKind;
use dreamitate_sim::world::yaw_of;
use nalgebra::Point3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Proprioception: what the arm reports about itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmState {
    /// Joint positions (radians); empty for an effector without joints.
    pub joints: Vec<f64>,
    /// Tool centre point in the world frame (metres).
    pub ee_position: [f64; 3],
    /// Rotation of the downward-pointing tool about the vertical (radians).
    pub ee_yaw: f64,
    /// Finger gap (metres).
    pub gripper: f64,
    /// Whether the gripper holds an object.
    pub holding: bool,
}

/// Per-pixel instance ids with their names, where a sensor can provide them (the simulator
/// can; a real camera normally cannot, and then perception must detect the objects).
#[derive(Debug, Clone, PartialEq)]
pub struct Segmentation {
    pub image: InstanceImage,
    /// Instance id → object label.
    pub labels: BTreeMap<u16, String>,
}

/// One camera's frame.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    pub camera: Camera,
    pub frame: Frame,
    pub segmentation: Option<Segmentation>,
}

/// Everything the robot senses at one moment.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    pub views: Vec<View>,
    pub arm: ArmState,
}

/// The experimenter's success judgement of a finished episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    pub success: bool,
    /// Why, with measured numbers where the judge has them.
    pub detail: String,
    /// How far the placement missed its target (metres), where the judge measures it (the
    /// simulator's success test does: see `Outcome::placement_offset_m`).
    #[serde(default)]
    pub placement_offset_m: Option<f64>,
}

/// A manipulator with cameras that runs one episode at a time (see the module docs for what a
/// real implementation must do).
pub trait Robot: Send {
    /// Brings arm and objects to start number `start`, holding the object to carry.
    fn reset(&mut self, start: u64) -> Result<()>;
    /// Current frames and proprioception.
    fn observe(&mut self) -> Result<Observation>;
    /// One control step: moves the tool by `[dx, dy, dz, dyaw]`; returns the action as applied
    /// (after the robot's limits).
    fn apply(&mut self, action: [f64; 4]) -> Result<[f64; 4]>;
    /// Closes the gripper on the object between the fingers.
    fn grasp(&mut self) -> Result<()>;
    /// Opens the gripper.
    fn release(&mut self) -> Result<()>;
    /// The success judgement once the episode is over; `None` before.
    fn verdict(&self) -> Option<Verdict>;
    /// Where each task object's volume centre truly is (world frame, task order), for
    /// diagnostics that measure perception against it; `None` (the default) for a robot that
    /// cannot know (hardware). Like the verdict it never feeds the learner.
    fn true_centres(&self) -> Option<Vec<[f64; 3]>> {
        None
    }
}

/// Where simulated starts may lie: each task object within `radius` of its position in a
/// reference start (the demonstration's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StartRegion {
    /// Reference (x, y) of each task object, in task order (metres).
    pub centres: Vec<[f64; 2]>,
    pub radius: f64,
}

/// How many simulator seeds a start number may try before its region counts as unreachable.
const MAX_START_TRIES: usize = 20_000;

/// The simulator as a [`Robot`]: an [`Env`] rendered through fixed cameras.
///
/// Episode protocol of the simulated tabletop: [`Env::reset`] runs the grasp primitive, so
/// [`Robot::grasp`] confirms the hold, and the environment lets go when `release_steps` steps
/// remain, so [`Robot::release`] is accepted at exactly that step (or once the object is free)
/// and refused elsewhere rather than silently ignored.
pub struct SimRobot {
    env: Env,
    renderer: Renderer,
    cameras: Vec<Camera>,
    region: Option<StartRegion>,
    /// Draws the task's black-out patches (if it has any) in every observed frame, as the
    /// recorder does in demonstrations; reseeded from the start at every reset.
    blackout_rng: ChaCha8Rng,
    /// The sensor model every observed frame passes through before the black-out, as in the
    /// recorder ([`SimRobot::with_sensor`]; ideal by default).
    sensor: SensorInfo,
    /// One per camera, reseeded from the start at every reset.
    sensors: Vec<Sensor>,
    /// Frames observed since the last reset: the sensor's per-frame noise key.
    frames_seen: u64,
}

/// Mixed into a start's simulator seed for its sensor noise.
const SENSOR_SEED: u64 = 0x5345_4e53_4f52_2121;

/// Mixed into a start's simulator seed for its black-out patches, so they differ from the
/// start's own random choices.
const BLACKOUT_SEED: u64 = 0x424c_4143_4b4f_5554;

impl SimRobot {
    /// A simulated robot for `kind`, seen by `cameras`; starts are drawn in `region` when given,
    /// else anywhere the task's own start distribution puts them.
    pub fn new(
        kind: TaskKind,
        config: EnvConfig,
        cameras: Vec<Camera>,
        region: Option<StartRegion>,
    ) -> Result<Self> {
        if cameras.is_empty() {
            return Err(ImitateError::Config(
                "the robot needs at least one camera".into(),
            ));
        }
        let env = Env::new(kind, config)?;
        if let Some(r) = &region
            && (r.centres.len() != env.task().objects.len()
                || !(r.radius.is_finite() && r.radius > 0.0))
        {
            return Err(ImitateError::Config(format!(
                "start region needs one centre per task object ({}) and a radius > 0",
                env.task().objects.len()
            )));
        }
        Ok(Self {
            env,
            renderer: Renderer::default(),
            cameras,
            region,
            blackout_rng: ChaCha8Rng::seed_from_u64(BLACKOUT_SEED),
            sensor: SensorInfo {
                model: SensorModel::Ideal,
                jpeg_quality: None,
            },
            sensors: Vec::new(),
            frames_seen: 0,
        })
    }

    /// This robot's cameras looking at the room a demonstration was recorded in: `style`'s
    /// photographs and light as drawn for the demonstration's `seed` (the same table and
    /// light in every rollout, as a person sets up one room; flat leaves the renderer as is).
    pub fn with_scene(mut self, style: SceneStyle, seed: u64) -> Self {
        self.renderer = Renderer::default().styled(style, seed);
        self
    }

    /// This robot with its cameras' images passed through `sensor` (the demonstration's, so
    /// rollouts and demonstration are perceived through the same errors); refused when the
    /// sensor's settings are invalid.
    pub fn with_sensor(mut self, sensor: SensorInfo) -> Result<Self> {
        self.sensors = self.sensors_for(sensor, 0)?;
        self.sensor = sensor;
        Ok(self)
    }

    fn sensors_for(&self, sensor: SensorInfo, seed: u64) -> Result<Vec<Sensor>> {
        (0..self.cameras.len())
            .map(|v| Ok(Sensor::new(sensor, seed ^ SENSOR_SEED, v)?))
            .collect()
    }

    /// The simulator seed of start number `start`: the first seed, in a sequence derived from
    /// `start`, whose task objects all lie inside the start region.
    pub fn seed_of_start(&self, start: u64) -> Result<u64> {
        let Some(region) = &self.region else {
            return Ok(start);
        };
        let mut rng = ChaCha8Rng::seed_from_u64(start);
        for _ in 0..MAX_START_TRIES {
            let seed: u64 = rng.random();
            let s = self.env.task().sample_start(seed);
            let inside = s.poses.iter().zip(&region.centres).all(|(p, c)| {
                (p.translation.x - c[0]).hypot(p.translation.y - c[1]) <= region.radius
            });
            if inside {
                return Ok(seed);
            }
        }
        Err(ImitateError::Robot(format!(
            "no start within {} m of {:?} after {MAX_START_TRIES} tries",
            region.radius, region.centres
        )))
    }
}

impl Robot for SimRobot {
    fn reset(&mut self, start: u64) -> Result<()> {
        let seed = self.seed_of_start(start)?;
        self.env.reset(seed)?;
        self.blackout_rng = ChaCha8Rng::seed_from_u64(seed ^ BLACKOUT_SEED);
        self.sensors = self.sensors_for(self.sensor, seed)?;
        self.frames_seen = 0;
        Ok(())
    }

    fn observe(&mut self) -> Result<Observation> {
        let labels = self.env.world().instances().clone();
        let blackout = self.env.task().blackout;
        let mut views = Vec::with_capacity(self.cameras.len());
        let index = self.frames_seen;
        self.frames_seen += 1;
        for (v, (r, c)) in self
            .env
            .observe(&self.renderer, &self.cameras)
            .into_iter()
            .zip(&self.cameras)
            .enumerate()
        {
            let mut frame = r.frame;
            if let Some(sensor) = self.sensors.get_mut(v) {
                sensor.apply(c, &mut frame, index)?;
            }
            if let Some(b) = blackout {
                black_out_patches(&mut frame, b.count, b.max_size, &mut self.blackout_rng);
            }
            views.push(View {
                camera: *c,
                frame,
                segmentation: Some(Segmentation {
                    image: r.instance,
                    labels: labels.clone(),
                }),
            });
        }
        let s = self.env.robot_state();
        let p = s.ee_pose.translation.vector;
        Ok(Observation {
            views,
            arm: ArmState {
                joints: s.joints,
                ee_position: [p.x, p.y, p.z],
                ee_yaw: yaw_of(&s.ee_pose.rotation),
                gripper: s.gripper,
                holding: s.holding.is_some(),
            },
        })
    }

    fn apply(&mut self, action: [f64; 4]) -> Result<[f64; 4]> {
        Ok(self.env.step(action)?.action)
    }

    fn grasp(&mut self) -> Result<()> {
        if self.env.robot_state().holding.is_some() {
            Ok(())
        } else {
            Err(ImitateError::Robot(
                "the simulated arm grasps only in its reset primitive".into(),
            ))
        }
    }

    fn release(&mut self) -> Result<()> {
        let at = self.env.task().release_step();
        if self.env.robot_state().holding.is_none() || self.env.steps_done() == at {
            Ok(())
        } else {
            Err(ImitateError::Robot(format!(
                "the simulated episode lets go at step {at}, not at step {}",
                self.env.steps_done()
            )))
        }
    }

    fn verdict(&self) -> Option<Verdict> {
        self.env.outcome().map(|o| Verdict {
            success: o.success,
            detail: o.detail.clone(),
            placement_offset_m: o.placement_offset_m,
        })
    }

    fn true_centres(&self) -> Option<Vec<[f64; 3]>> {
        let world = self.env.world();
        Some(
            (0..self.env.task().objects.len())
                .map(|i| {
                    let c = world.objects()[i].spec.shape.volume_centre();
                    let p = world.object_pose(i) * Point3::new(c[0], c[1], c[2]);
                    [p.x, p.y, p.z]
                })
                .collect(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dreamitate_sim::record::RecordConfig;

    fn robot(sensor: Option<SensorModel>) -> SimRobot {
        let camera = RecordConfig::default().cameras(0)[0].camera;
        let r = SimRobot::new(
            TaskKind::BlockOnBlock,
            EnvConfig::default(),
            vec![camera],
            None,
        )
        .unwrap();
        match sensor {
            Some(model) => r
                .with_sensor(SensorInfo {
                    model,
                    jpeg_quality: None,
                })
                .unwrap(),
            None => r,
        }
    }

    fn first_frame(r: &mut SimRobot, start: u64) -> Frame {
        r.reset(start).unwrap();
        r.observe().unwrap().views.remove(0).frame
    }

    #[test]
    fn a_rig_of_fixed_cameras_adds_views_and_leaves_the_main_one_as_it_was() {
        let rig = dreamitate_sim::views::fixed_views(160, 120, 3).unwrap();
        let realsense = SensorInfo {
            model: SensorModel::RealSense,
            jpeg_quality: None,
        };
        let mut one = SimRobot::new(
            TaskKind::BlockInBowl,
            EnvConfig::default(),
            rig[..1].to_vec(),
            None,
        )
        .unwrap()
        .with_sensor(realsense)
        .unwrap();
        let mut three = SimRobot::new(TaskKind::BlockInBowl, EnvConfig::default(), rig, None)
            .unwrap()
            .with_sensor(realsense)
            .unwrap();
        one.reset(3).unwrap();
        three.reset(3).unwrap();
        let (a, b) = (one.observe().unwrap(), three.observe().unwrap());
        assert_eq!(b.views.len(), 3);
        // The main view's frame and segmentation, sensor noise included, are bit-identical
        // with and without the side cameras; the side views show the scene differently.
        assert_eq!(a.views[0], b.views[0]);
        assert_ne!(b.views[1].frame, b.views[0].frame);
        assert_ne!(b.views[2].frame, b.views[1].frame);
        for v in &b.views {
            let seg = v.segmentation.as_ref().unwrap();
            for l in ["bowl", "red_cube"] {
                let id = seg
                    .labels
                    .iter()
                    .find(|(_, n)| *n == l)
                    .map(|(&i, _)| i)
                    .unwrap();
                assert!(
                    !seg.image.mask_of(id).is_empty(),
                    "{l} unseen by {:?}",
                    v.camera
                );
            }
        }
    }

    #[test]
    fn rollouts_see_through_the_demonstrations_sensor_seeded_by_the_start() {
        let ideal = first_frame(&mut robot(None), 0);
        assert_eq!(
            first_frame(&mut robot(Some(SensorModel::Ideal)), 0),
            ideal,
            "the ideal sensor leaves the rendered frame as it is"
        );
        let mut real = robot(Some(SensorModel::RealSense));
        let a = first_frame(&mut real, 0);
        assert_ne!(a, ideal, "the RealSense model changes the frame");
        // The same start gives the same noise (on another robot too); the next frame of a
        // rollout and another start draw new noise.
        assert_eq!(first_frame(&mut robot(Some(SensorModel::RealSense)), 0), a);
        let next = real.observe().unwrap().views.remove(0).frame;
        assert_ne!(next.depth(), a.depth());
        assert_ne!(first_frame(&mut real, 1), a);
        let bad = robot(None).with_sensor(SensorInfo {
            model: SensorModel::RealSense,
            jpeg_quality: Some(0),
        });
        assert!(bad.is_err());
    }
}

//! The rapier3d tabletop: a table, the arm (or a floating hand), its gripper, and objects.
//!
//! World frame: z up, table top at z = 0, table centred on the origin; the arm's base stands at
//! the table's −x edge and the default camera looks from +x. The arm's links are kinematic
//! position-based bodies: each physics substep they are moved to the forward kinematics of the
//! interpolated joint positions, so rapier gives them velocities and they push the dynamic
//! objects they touch. Robot colliders are in their own collision group that does not collide
//! with itself, so joint-adjacent links never fight (kinematic pairs make no contacts anyway).
//!
//! A held object becomes a kinematic body that follows the tool centre point with the offset it
//! had when the fingers closed: it still collides with (and pushes) everything dynamic, and it
//! cannot slip, which keeps demonstrations deterministic. Releasing it turns it dynamic again
//! with zero velocity, so it falls under physics.

use crate::ik::{self, IkConfig};
use crate::objects::{ObjectShape, ObjectSpec, Role, from_pose, to_pose, z_up};
use crate::render::{Appearance, Rendered, Renderer, Silhouette, Texture};
use crate::robot::{Geom, Robot};
use crate::screen::{PARK_OFFSET, SCREEN_DISTANCE, ScreenWindow, screen_pose};
use dreamitate_core::Camera;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rapier3d::prelude::*;
use std::collections::{BTreeMap, HashMap};
use std::f64::consts::PI;
use std::sync::Arc;

/// Half extents of the table top (x, y) and its thickness / 2.
pub const TABLE_HALF: [f64; 3] = [0.5, 0.5, 0.02];
/// Instance id of the table in every instance image.
pub const TABLE_ID: u16 = 1;
/// Instance id of the arm (all links and the gripper) or of the floating hand.
pub const EFFECTOR_ID: u16 = 2;
/// First instance id handed to objects (task objects first, in label order).
pub const FIRST_OBJECT_ID: u16 = 3;

/// Where the arm's base stands.
pub fn arm_base() -> Isometry3<f64> {
    Isometry3::translation(-0.55, 0.0, 0.0)
}

/// Elbow-up configuration with the gripper pointing down over the table centre; the IK's
/// null-space pull keeps the redundant joint near it.
pub const REST_POSE: [f64; 7] = [0.0, 0.925, 0.0, -1.559, 0.0, 0.658, 0.0];

/// The region the arm serves with the gripper pointing down: x, y and z ranges of the tool
/// centre point (the task objects' start and goal positions lie inside it).
pub const WORKSPACE: [[f64; 2]; 3] = [[-0.1, 0.18], [-0.22, 0.22], [0.012, 0.3]];

/// Tool centre point where every episode starts (above the table, out of the objects' way).
pub fn home_tcp() -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(-0.1, 0.0, 0.28), gripper_down(0.0))
}

/// Orientation of a tool pointing straight down (its z axis along −z world) turned by `yaw`
/// about the vertical. The fingers close along the tool's y axis, `(−sin yaw, cos yaw, 0)`.
pub fn gripper_down(yaw: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), PI)
}

/// Yaw of a (roughly downward) tool orientation, the inverse of [`gripper_down`].
pub fn yaw_of(r: &UnitQuaternion<f64>) -> f64 {
    let y = r * Vector3::y();
    (-y.x).atan2(y.y)
}

/// `a` wrapped into (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let mut a = a % (2.0 * PI);
    if a > PI {
        a -= 2.0 * PI;
    } else if a <= -PI {
        a += 2.0 * PI;
    }
    a
}

/// Gripper finger pads (half extents in the tool frame: x across, y along the closing axis,
/// z along the approach), their centre's offset along the approach axis, and the opening range.
const FINGER_HALF: [f64; 3] = [0.012, 0.006, 0.0265];
const FINGER_Z: f64 = -0.0185;
/// Largest gap between the finger pads.
pub const GRIPPER_OPEN: f64 = 0.09;

/// Angular damping of dynamic objects (1/s).
const ANGULAR_DAMPING: f32 = 1.0;

/// Step rates of the simulation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhysicsConfig {
    /// Physics steps per simulated second (≥ 240 keeps 5 cm cubes stackable).
    pub physics_hz: f64,
    /// Control steps (actions) per simulated second.
    pub control_hz: f64,
    /// Velocity solver iterations per physics step.
    pub solver_iterations: usize,
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        Self {
            physics_hz: 240.0,
            control_hz: 2.0,
            solver_iterations: 8,
        }
    }
}

/// What carries objects: the URDF arm with its gripper, or a floating hand.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EffectorKind {
    Robot,
    Hand,
}

/// Errors of the world and its primitives.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Robot(#[from] crate::robot::RobotError),
    #[error("the robot has {0} joints; the rest pose and controller need 7")]
    Dof(usize),
    #[error("link '{0}': its mesh has no proper convex hull (all points on a plane?)")]
    Hull(String),
    #[error("no object named '{0}' (objects: {1})")]
    NoSuchObject(String, String),
    #[error("cannot grasp '{0}': only cubes and rings have grasp poses")]
    NotGraspable(String),
    #[error("already holding '{0}'")]
    AlreadyHolding(String),
    #[error("{0}")]
    Config(String),
}

/// An object in the world.
#[derive(Debug, Clone)]
pub struct Object {
    pub spec: ObjectSpec,
    pub body: RigidBodyHandle,
    pub collider: ColliderHandle,
    pub instance_id: u16,
}

#[derive(Debug, Clone)]
struct Arm {
    robot: Arc<Robot>,
    base: Isometry3<f64>,
    bodies: Vec<RigidBodyHandle>,
    q: Vec<f64>,
    rest: Vec<f64>,
}

#[derive(Debug, Clone)]
struct Held {
    index: usize,
    tcp_from_object: Isometry3<f64>,
}

/// A snapshot of the effector for logs and policies.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotState {
    /// Joint positions (radians); empty for the hand.
    pub joints: Vec<f64>,
    /// Tool centre point in the world frame.
    pub ee_pose: Isometry3<f64>,
    /// Gap between the finger pads (metres).
    pub gripper: f64,
    /// Label of the held object.
    pub holding: Option<String>,
}

/// The simulated tabletop. `Send`, so rollouts can run on a rayon pool.
pub struct World {
    pub physics: PhysicsWorld,
    config: PhysicsConfig,
    time: f64,
    appearance: HashMap<ColliderHandle, Appearance>,
    instances: BTreeMap<u16, String>,
    objects: Vec<Object>,
    kind: EffectorKind,
    arm: Option<Arm>,
    /// Body of the floating hand, or of the gripper's fingers (two) on the arm.
    hand: Option<RigidBodyHandle>,
    fingers: Vec<RigidBodyHandle>,
    tcp: Isometry3<f64>,
    gap: f64,
    held: Option<Held>,
    next_id: u16,
    /// Screens the world moves itself (see [`crate::screen`]).
    screens: Vec<ScreenState>,
    /// World time at which the screens' schedules start (the episode's first step); `None`
    /// keeps them where their schedule has them before it, parked or in place.
    screen_epoch: Option<f64>,
}

/// A screen in the world: which object it is, whom it hides from whom, and when.
#[derive(Debug, Clone, Copy)]
struct ScreenState {
    /// Index of the screen's own object.
    index: usize,
    /// Index of the object it hides.
    target: usize,
    eye: [f64; 3],
    window: ScreenWindow,
    /// +1 or −1: the side of the line of sight it slides in from is `-side`.
    side: f64,
}

fn robot_groups() -> InteractionGroups {
    InteractionGroups::new(
        Group::GROUP_2,
        Group::ALL ^ Group::GROUP_2,
        InteractionTestMode::And,
    )
}

fn lerp_iso(a: &Isometry3<f64>, b: &Isometry3<f64>, u: f64) -> Isometry3<f64> {
    let t = a.translation.vector.lerp(&b.translation.vector, u);
    let r = a.rotation.slerp(&b.rotation, u);
    Isometry3::from_parts(Translation3::from(t), r)
}

fn geom_shape(g: &Geom, link: &str) -> Result<(UnitQuaternion<f64>, SharedShape), SimError> {
    let id = UnitQuaternion::identity();
    Ok(match g {
        Geom::Box { half } => (
            id,
            SharedShape::cuboid(half[0] as f32, half[1] as f32, half[2] as f32),
        ),
        Geom::Cylinder {
            radius,
            half_length,
        } => (
            z_up(),
            SharedShape::cylinder(*half_length as f32, *radius as f32),
        ),
        Geom::Capsule {
            radius,
            half_length,
        } => (
            id,
            SharedShape::capsule_z(*half_length as f32, *radius as f32),
        ),
        Geom::Sphere { radius } => (id, SharedShape::ball(*radius as f32)),
        Geom::Mesh { points } => {
            let pts: Vec<Vector> = points
                .iter()
                .map(|p| Vector::new(p[0] as f32, p[1] as f32, p[2] as f32))
                .collect();
            let hull =
                SharedShape::convex_hull(&pts).ok_or_else(|| SimError::Hull(link.to_owned()))?;
            (id, hull)
        }
    })
}

const LINK_COLOUR: [f32; 3] = [0.85, 0.85, 0.82];
const GRIPPER_COLOUR: [f32; 3] = [0.12, 0.12, 0.13];
const HAND_COLOUR: [f32; 3] = [0.78, 0.52, 0.38];
const TABLE_COLOUR: [f32; 3] = [0.45, 0.32, 0.2];

impl World {
    /// An empty table with the shipped iiwa arm (or the hand) at its home pose.
    pub fn new(kind: EffectorKind, config: PhysicsConfig) -> Result<World, SimError> {
        Self::with_robot(kind, config, Arc::new(Robot::iiwa14()))
    }

    /// An empty table with a given 7-DOF robot (ignored for the hand).
    pub fn with_robot(
        kind: EffectorKind,
        config: PhysicsConfig,
        robot: Arc<Robot>,
    ) -> Result<World, SimError> {
        if !(config.physics_hz >= 60.0 && config.physics_hz <= 10_000.0) {
            return Err(SimError::Config(format!(
                "physics rate {} Hz is outside 60..10000",
                config.physics_hz
            )));
        }
        if !(config.control_hz > 0.0 && config.control_hz * 4.0 <= config.physics_hz) {
            return Err(SimError::Config(format!(
                "control rate {} Hz must be positive and at most a quarter of the physics rate",
                config.control_hz
            )));
        }
        let mut physics = PhysicsWorld::new();
        physics.gravity = Vector::new(0.0, 0.0, -9.81);
        physics.integration_parameters.dt = (1.0 / config.physics_hz) as f32;
        physics.integration_parameters.num_solver_iterations = config.solver_iterations.max(1);
        let mut w = World {
            physics,
            config,
            time: 0.0,
            appearance: HashMap::new(),
            instances: BTreeMap::new(),
            objects: Vec::new(),
            kind,
            arm: None,
            hand: None,
            fingers: Vec::new(),
            tcp: home_tcp(),
            gap: GRIPPER_OPEN,
            held: None,
            next_id: FIRST_OBJECT_ID,
            screens: Vec::new(),
            screen_epoch: None,
        };
        // Table.
        let table = w
            .physics
            .insert_body(RigidBodyBuilder::fixed().translation(Vector::new(
                0.0,
                0.0,
                -TABLE_HALF[2] as f32,
            )));
        let c = w.physics.insert_collider(
            ColliderBuilder::cuboid(
                TABLE_HALF[0] as f32,
                TABLE_HALF[1] as f32,
                TABLE_HALF[2] as f32,
            )
            .friction(0.6),
            Some(table),
        );
        w.appearance.insert(
            c,
            Appearance {
                instance_id: TABLE_ID,
                colour: TABLE_COLOUR,
                texture: Texture::Speckle {
                    amount: 0.12,
                    seed: 11,
                },
            },
        );
        w.instances.insert(TABLE_ID, "table".into());
        match kind {
            EffectorKind::Robot => w.build_arm(robot)?,
            EffectorKind::Hand => w.build_hand(),
        }
        w.place_effector_now();
        Ok(w)
    }

    fn robot_collider(
        &mut self,
        builder: ColliderBuilder,
        body: RigidBodyHandle,
        colour: [f32; 3],
    ) {
        let c = self.physics.insert_collider(
            builder
                .collision_groups(robot_groups())
                .friction(0.8)
                .density(1.0),
            Some(body),
        );
        self.appearance.insert(
            c,
            Appearance {
                instance_id: EFFECTOR_ID,
                colour,
                texture: Texture::Plain,
            },
        );
    }

    fn build_arm(&mut self, robot: Arc<Robot>) -> Result<(), SimError> {
        if robot.dof() != REST_POSE.len() {
            return Err(SimError::Dof(robot.dof()));
        }
        let base = arm_base();
        let mut bodies = Vec::new();
        for (i, b) in robot.bodies.iter().enumerate() {
            let h = self
                .physics
                .insert_body(RigidBodyBuilder::kinematic_position_based());
            for s in &b.shapes {
                let (extra, shape) = geom_shape(&s.geom, &s.link)?;
                let local = s.origin * Isometry3::from_parts(Translation3::identity(), extra);
                let colour = if i + 1 == robot.bodies.len() && s.link != b.link {
                    GRIPPER_COLOUR
                } else {
                    LINK_COLOUR
                };
                self.robot_collider(
                    ColliderBuilder::new(shape).position(to_pose(&local)),
                    h,
                    colour,
                );
            }
            bodies.push(h);
        }
        for _ in 0..2 {
            let h = self
                .physics
                .insert_body(RigidBodyBuilder::kinematic_position_based());
            self.robot_collider(
                ColliderBuilder::cuboid(
                    FINGER_HALF[0] as f32,
                    FINGER_HALF[1] as f32,
                    FINGER_HALF[2] as f32,
                ),
                h,
                GRIPPER_COLOUR,
            );
            self.fingers.push(h);
        }
        let rest = REST_POSE.to_vec();
        let sol = ik::solve(
            &robot,
            &base,
            &home_tcp(),
            &rest,
            &rest,
            &IkConfig::default(),
        );
        self.tcp = robot.tip_pose(&base, &sol.q);
        self.arm = Some(Arm {
            robot,
            base,
            bodies,
            q: sol.q,
            rest,
        });
        self.instances.insert(EFFECTOR_ID, "robot".into());
        Ok(())
    }

    /// A floating right hand seen from above: palm, four fingers hanging on one side of the
    /// grasped object and a thumb on the other, skin coloured.
    fn build_hand(&mut self) {
        let h = self
            .physics
            .insert_body(RigidBodyBuilder::kinematic_position_based());
        self.robot_collider(
            ColliderBuilder::cuboid(0.04, 0.045, 0.012).translation(Vector::new(0.0, 0.0, -0.045)),
            h,
            HAND_COLOUR,
        );
        for k in 0..4 {
            let x = -0.027 + 0.018 * k as f32;
            let len = if k == 0 || k == 3 { 0.036 } else { 0.045 };
            self.robot_collider(
                ColliderBuilder::capsule_from_endpoints(
                    Vector::new(x, 0.04, -0.04),
                    Vector::new(x, 0.04, -0.04 + len),
                    0.008,
                ),
                h,
                HAND_COLOUR,
            );
        }
        self.robot_collider(
            ColliderBuilder::capsule_from_endpoints(
                Vector::new(0.0, -0.04, -0.04),
                Vector::new(0.005, -0.04, 0.0),
                0.01,
            ),
            h,
            HAND_COLOUR,
        );
        // Forearm stub leaving the frame upwards, so the hand reads as a hand.
        self.robot_collider(
            ColliderBuilder::capsule_from_endpoints(
                Vector::new(-0.03, 0.0, -0.06),
                Vector::new(-0.12, 0.0, -0.2),
                0.03,
            ),
            h,
            HAND_COLOUR,
        );
        self.hand = Some(h);
        self.instances.insert(EFFECTOR_ID, "hand".into());
    }

    pub fn config(&self) -> PhysicsConfig {
        self.config
    }

    pub fn effector_kind(&self) -> EffectorKind {
        self.kind
    }

    /// Simulated seconds since the world was made.
    pub fn time(&self) -> f64 {
        self.time
    }

    pub fn dt(&self) -> f64 {
        1.0 / self.config.physics_hz
    }

    /// Colliders' appearances, for the renderer.
    pub fn appearance(&self) -> &HashMap<ColliderHandle, Appearance> {
        &self.appearance
    }

    /// Instance id → name of everything visible.
    pub fn instances(&self) -> &BTreeMap<u16, String> {
        &self.instances
    }

    pub fn objects(&self) -> &[Object] {
        &self.objects
    }

    /// Index of the object called `label`.
    pub fn object_index(&self, label: &str) -> Result<usize, SimError> {
        self.objects
            .iter()
            .position(|o| o.spec.label == label)
            .ok_or_else(|| {
                SimError::NoSuchObject(
                    label.to_owned(),
                    self.objects
                        .iter()
                        .map(|o| o.spec.label.as_str())
                        .collect::<Vec<_>>()
                        .join(", "),
                )
            })
    }

    /// Adds an object at `pose` (occluders are fixed, everything else dynamic).
    pub fn add_object(&mut self, spec: ObjectSpec, pose: &Isometry3<f64>) -> usize {
        // Rapier has no rolling resistance; a little angular damping stands in for it, so a
        // ring leaning on the pole or a cube rocking on an edge comes to rest.
        let builder = if spec.role == Role::Occluder {
            RigidBodyBuilder::fixed()
        } else {
            RigidBodyBuilder::dynamic().angular_damping(ANGULAR_DAMPING)
        };
        let body = self.physics.insert_body(builder.pose(to_pose(pose)));
        let collider = self.physics.insert_collider(
            ColliderBuilder::new(spec.shape.shared_shape())
                .density(spec.density as f32)
                .friction(spec.friction as f32)
                .restitution(0.0),
            Some(body),
        );
        self.register(spec, body, collider)
    }

    /// Gives object `spec`, built as `body` and `collider`, the next instance id and its
    /// appearance; its index among the world's objects.
    fn register(
        &mut self,
        spec: ObjectSpec,
        body: RigidBodyHandle,
        collider: ColliderHandle,
    ) -> usize {
        let id = self.next_id;
        self.next_id += 1;
        self.appearance.insert(collider, spec.appearance(id));
        self.instances.insert(id, spec.label.clone());
        self.objects.push(Object {
            spec,
            body,
            collider,
            instance_id: id,
        });
        self.objects.len() - 1
    }

    /// Adds a screen (see [`crate::screen`]): `spec`'s shape is the panel, which the world then
    /// moves at every physics step onto the line of sight from `eye` to object `target`'s
    /// volume centre during `window` (counted from [`World::start_screens`]), parked sideways
    /// before and after, entering from the side `-side` and leaving towards `side`. The
    /// panel touches nothing (it is seen, never felt), so it changes no physics.
    pub fn add_screen(
        &mut self,
        spec: ObjectSpec,
        target: usize,
        eye: [f64; 3],
        window: ScreenWindow,
        side: f64,
    ) -> Result<usize, SimError> {
        if target >= self.objects.len() {
            return Err(SimError::Config(format!(
                "a screen for object {target}, but the world has {} objects",
                self.objects.len()
            )));
        }
        let mut state = ScreenState {
            index: self.objects.len(),
            target,
            eye,
            window,
            side: side.signum(),
        };
        let pose = self.screen_target_pose(&state, self.object_pose(target), self.time);
        let body = self
            .physics
            .insert_body(RigidBodyBuilder::kinematic_position_based().pose(to_pose(&pose)));
        let collider = self.physics.insert_collider(
            ColliderBuilder::new(spec.shape.shared_shape())
                .collision_groups(InteractionGroups::none())
                .solver_groups(InteractionGroups::none()),
            Some(body),
        );
        state.index = self.register(spec, body, collider);
        self.screens.push(state);
        Ok(state.index)
    }

    /// Starts the screens' schedules now (the episode's first step begins).
    pub fn start_screens(&mut self) {
        self.screen_epoch = Some(self.time);
    }

    /// Where a screen should be at world time `time` with its target at `target_pose`.
    fn screen_target_pose(
        &self,
        s: &ScreenState,
        target_pose: Isometry3<f64>,
        time: f64,
    ) -> Isometry3<f64> {
        let c = self.objects[s.target].spec.shape.volume_centre();
        let centre = target_pose * nalgebra::Point3::new(c[0], c[1], c[2]);
        let period = 1.0 / self.config.control_hz;
        // Before the schedule starts, the screen is where its schedule begins.
        let t = self.screen_epoch.map_or(f64::NEG_INFINITY, |e| time - e);
        let lateral = s.window.lateral_fraction(t, period) * s.side * PARK_OFFSET;
        screen_pose(s.eye, centre.coords.into(), SCREEN_DISTANCE, lateral)
    }

    /// World pose of an object.
    pub fn object_pose(&self, index: usize) -> Isometry3<f64> {
        from_pose(self.physics.bodies[self.objects[index].body].position())
    }

    /// Linear speed of an object (m/s).
    pub fn object_speed(&self, index: usize) -> f64 {
        self.physics.bodies[self.objects[index].body]
            .linvel()
            .length() as f64
    }

    /// Angular speed of an object (rad/s).
    pub fn object_spin(&self, index: usize) -> f64 {
        self.physics.bodies[self.objects[index].body]
            .angvel()
            .length() as f64
    }

    /// Puts the effector's bodies where its state says, without sweeping (used at start-up).
    fn place_effector_now(&mut self) {
        let poses =
            self.effector_poses(self.arm.as_ref().map(|a| a.q.clone()), &self.tcp, self.gap);
        for (h, p) in poses {
            if let Some(b) = self.physics.bodies.get_mut(h) {
                b.set_position(to_pose(&p), true);
            }
        }
        // Make the colliders follow before the first render.
        self.physics.detect_collisions(&(), &());
    }

    /// Body poses of the effector for joints `q` (arm) or tool pose `tcp` (hand).
    fn effector_poses(
        &self,
        q: Option<Vec<f64>>,
        tcp: &Isometry3<f64>,
        gap: f64,
    ) -> Vec<(RigidBodyHandle, Isometry3<f64>)> {
        let mut out = Vec::new();
        let tcp = match (&self.arm, q) {
            (Some(arm), Some(q)) => {
                let poses = arm.robot.body_poses(&arm.base, &q);
                let tip = poses.last().copied().expect("base") * arm.robot.tip;
                out.extend(arm.bodies.iter().copied().zip(poses));
                tip
            }
            _ => *tcp,
        };
        if let Some(h) = self.hand {
            out.push((h, tcp));
        }
        for (k, &f) in self.fingers.iter().enumerate() {
            let side = if k == 0 { 1.0 } else { -1.0 };
            let off = Isometry3::translation(0.0, side * (gap / 2.0 + FINGER_HALF[1]), FINGER_Z);
            out.push((f, tcp * off));
        }
        out
    }

    /// Current state of the effector.
    pub fn robot_state(&self) -> RobotState {
        RobotState {
            joints: self.arm.as_ref().map(|a| a.q.clone()).unwrap_or_default(),
            ee_pose: self.tcp,
            gripper: self.gap,
            holding: self
                .held
                .as_ref()
                .map(|h| self.objects[h.index].spec.label.clone()),
        }
    }

    /// Index of the held object.
    pub fn held(&self) -> Option<usize> {
        self.held.as_ref().map(|h| h.index)
    }

    /// Tool pose where the robot can actually be (IK of `target` from the current joints),
    /// together with the joints; the hand can be anywhere.
    fn reachable(&self, target: &Isometry3<f64>, from: &[f64]) -> (Isometry3<f64>, Vec<f64>) {
        match &self.arm {
            Some(arm) => {
                let sol = ik::solve(
                    &arm.robot,
                    &arm.base,
                    target,
                    from,
                    &arm.rest,
                    &IkConfig::default(),
                );
                (arm.robot.tip_pose(&arm.base, &sol.q), sol.q)
            }
            None => (*target, Vec::new()),
        }
    }

    /// Moves the tool to `target` (straight line, constant speed) and the finger gap to `gap`
    /// over `duration` simulated seconds, stepping physics; `observer` sees the world after
    /// every physics step.
    pub fn move_tool(
        &mut self,
        target: &Isometry3<f64>,
        gap: f64,
        duration: f64,
        observer: &mut dyn FnMut(&World),
    ) {
        let start = self.tcp;
        let gap0 = self.gap;
        let substeps = (duration * self.config.physics_hz).round().max(1.0) as usize;
        // Waypoints every centimetre / 3°, each solved by IK from the previous one, so the
        // joint-space interpolation between them stays close to the straight line.
        let dist = (target.translation.vector - start.translation.vector).norm();
        let angle = start.rotation.angle_to(&target.rotation);
        let segments = ((dist / 0.01).max(angle / 0.05).ceil() as usize).clamp(1, substeps);
        let mut qs: Vec<Vec<f64>> = Vec::with_capacity(segments + 1);
        let mut tcps: Vec<Isometry3<f64>> = Vec::with_capacity(segments + 1);
        let q0 = self.arm.as_ref().map(|a| a.q.clone()).unwrap_or_default();
        qs.push(q0);
        tcps.push(start);
        for s in 1..=segments {
            let want = lerp_iso(&start, target, s as f64 / segments as f64);
            let (got, q) = self.reachable(&want, &qs[s - 1]);
            qs.push(q);
            tcps.push(if self.arm.is_some() { got } else { want });
        }
        for k in 1..=substeps {
            let u = k as f64 / substeps as f64;
            let x = u * segments as f64;
            let seg = (x.floor() as usize).min(segments - 1);
            let f = x - seg as f64;
            let (q, tcp) = if let Some(arm) = &self.arm {
                let q: Vec<f64> = qs[seg]
                    .iter()
                    .zip(&qs[seg + 1])
                    .map(|(a, b)| a + (b - a) * f)
                    .collect();
                let tcp = arm.robot.tip_pose(&arm.base, &q);
                (Some(q), tcp)
            } else {
                (None, lerp_iso(&tcps[seg], &tcps[seg + 1], f))
            };
            let g = gap0 + (gap - gap0) * u;
            for (h, p) in self.effector_poses(q.clone(), &tcp, g) {
                self.physics.bodies[h].set_next_kinematic_position(to_pose(&p));
            }
            let held_next = self
                .held
                .as_ref()
                .map(|held| (held.index, tcp * held.tcp_from_object));
            if let Some((index, p)) = held_next {
                let body = self.objects[index].body;
                self.physics.bodies[body].set_next_kinematic_position(to_pose(&p));
            }
            // Each screen goes where its target will be after this step.
            for k in 0..self.screens.len() {
                let s = self.screens[k];
                let target_pose = match held_next {
                    Some((index, p)) if index == s.target => p,
                    _ => self.object_pose(s.target),
                };
                let p = self.screen_target_pose(&s, target_pose, self.time + self.dt());
                let body = self.objects[s.index].body;
                self.physics.bodies[body].set_next_kinematic_position(to_pose(&p));
            }
            self.physics.step();
            self.time += self.dt();
            if let (Some(arm), Some(q)) = (self.arm.as_mut(), q) {
                arm.q = q;
            }
            self.tcp = tcp;
            self.gap = g;
            observer(self);
        }
    }

    /// Steps physics for `duration` seconds with the effector standing still.
    pub fn wait(&mut self, duration: f64, observer: &mut dyn FnMut(&World)) {
        let tcp = self.tcp;
        let gap = self.gap;
        self.move_tool(&tcp, gap, duration, observer);
    }

    /// Where to put the tool to grasp object `index`: tool pose, and the finger gap once closed.
    pub fn grasp_pose(&self, index: usize) -> Result<(Isometry3<f64>, f64), SimError> {
        let o = &self.objects[index];
        let pose = self.object_pose(index);
        let p = pose.translation.vector;
        let yaw_obj =
            yaw_of(&(pose.rotation * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), PI)));
        // Lowest tool height that keeps the finger tips off the table.
        let min_z = FINGER_Z + FINGER_HALF[2] + 0.004;
        match o.spec.shape {
            ObjectShape::Cube { size } => {
                // Of the cube's four face-aligned yaws, the one nearest the current tool yaw.
                let cur = yaw_of(&self.tcp.rotation);
                let mut yaw = yaw_obj;
                let mut best = f64::MAX;
                for k in 0..4 {
                    let y = wrap_angle(yaw_obj + k as f64 * PI / 2.0);
                    let d = wrap_angle(y - cur).abs();
                    if d < best {
                        best = d;
                        yaw = y;
                    }
                }
                let z = p.z.max(min_z);
                Ok((
                    Isometry3::from_parts(Translation3::new(p.x, p.y, z), gripper_down(yaw)),
                    size,
                ))
            }
            ObjectShape::Ring { major, minor } => {
                // Pinch the tube on the side facing the robot base (−x), the fingers closing
                // radially (the arm's gripper) or straddling it tangentially (the hand, whose
                // thumb would otherwise hang into the hole).
                let phi = PI;
                let radial = Vector3::new(phi.cos(), phi.sin(), 0.0);
                let grasp = p + radial * major;
                let yaw = match self.kind {
                    EffectorKind::Robot => phi - PI / 2.0,
                    EffectorKind::Hand => phi,
                };
                Ok((
                    Isometry3::from_parts(
                        Translation3::new(grasp.x, grasp.y, grasp.z.max(min_z)),
                        gripper_down(yaw),
                    ),
                    2.0 * minor,
                ))
            }
            _ => Err(SimError::NotGraspable(o.spec.label.clone())),
        }
    }

    /// The grasp primitive: opens, moves above object `index`, descends, closes on it (it is
    /// held from then on) and lifts it until its origin is at height `lift_z`.
    pub fn grasp(
        &mut self,
        index: usize,
        lift_z: f64,
        observer: &mut dyn FnMut(&World),
    ) -> Result<(), SimError> {
        if let Some(h) = &self.held {
            return Err(SimError::AlreadyHolding(
                self.objects[h.index].spec.label.clone(),
            ));
        }
        let (grasp, width) = self.grasp_pose(index)?;
        let above = Isometry3::from_parts(
            Translation3::new(
                grasp.translation.x,
                grasp.translation.y,
                grasp.translation.z + 0.12,
            ),
            grasp.rotation,
        );
        let travel = (above.translation.vector - self.tcp.translation.vector).norm();
        self.move_tool(&above, GRIPPER_OPEN, (travel / 0.25).max(0.6), observer);
        self.move_tool(&grasp, GRIPPER_OPEN, 0.8, observer);
        self.move_tool(&grasp, width, 0.3, observer);
        // Attach with the offset the object actually has to the tool.
        let obj_pose = self.object_pose(index);
        self.held = Some(Held {
            index,
            tcp_from_object: self.tcp.inverse() * obj_pose,
        });
        let body = self.objects[index].body;
        let b = &mut self.physics.bodies[body];
        b.set_body_type(RigidBodyType::KinematicPositionBased, true);
        let lift = lift_z - obj_pose.translation.z;
        let mut up = self.tcp;
        up.translation.z += lift.max(0.0);
        self.move_tool(&up, width, 0.8, observer);
        Ok(())
    }

    /// Opens the fingers' hold: the object turns dynamic at rest and falls under physics.
    pub fn release(&mut self) -> Option<usize> {
        let held = self.held.take()?;
        let body = self.objects[held.index].body;
        let b = &mut self.physics.bodies[body];
        b.set_body_type(RigidBodyType::Dynamic, true);
        b.set_linvel(Vector::ZERO, true);
        b.set_angvel(Vector::ZERO, true);
        Some(held.index)
    }

    /// Renders one camera.
    pub fn render(&self, renderer: &Renderer, camera: &Camera) -> Rendered {
        renderer.render(camera, &self.physics.colliders, &self.appearance)
    }

    /// Whole silhouettes (amodal box and pixel count) of the given instance ids in one camera.
    pub fn silhouettes(
        &self,
        renderer: &Renderer,
        camera: &Camera,
        ids: &[u16],
    ) -> Vec<Option<Silhouette>> {
        renderer.silhouettes(camera, &self.physics.colliders, &self.appearance, ids)
    }

    /// The spec of object `index`.
    pub fn spec(&self, index: usize) -> &ObjectSpec {
        &self.objects[index].spec
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube_spec() -> ObjectSpec {
        ObjectSpec::new("cube", ObjectShape::Cube { size: 0.05 }, [0.8, 0.1, 0.1])
    }

    #[test]
    fn world_is_send() {
        fn send<T: Send>() {}
        send::<World>();
    }

    #[test]
    fn a_user_urdf_with_mesh_links_drives_the_world() {
        // The shipped arm with link 7's cylinder swapped for an OBJ mesh (a box of points).
        let dir = tempfile::tempdir().unwrap();
        let mut obj = String::new();
        for x in [-0.04, 0.04] {
            for y in [-0.04, 0.04] {
                for z in [0.0, 0.045] {
                    obj.push_str(&format!("v {x} {y} {z}\n"));
                }
            }
        }
        obj.push_str("f 1 2 3\nf 5 6 7\nf 1 5 8\n");
        std::fs::write(dir.path().join("link7.obj"), obj).unwrap();
        let text = include_str!("../../../assets/iiwa14.urdf").replace(
            "<geometry><cylinder radius=\"0.04\" length=\"0.045\"/></geometry>",
            "<geometry><mesh filename=\"link7.obj\"/></geometry>",
        );
        assert!(text.contains("link7.obj"));
        let file = dir.path().join("arm.urdf");
        std::fs::write(&file, text).unwrap();
        let robot = Arc::new(Robot::from_urdf_file(&file, None).unwrap());
        let mut w =
            World::with_robot(EffectorKind::Robot, PhysicsConfig::default(), robot).unwrap();
        let target = Isometry3::from_parts(Translation3::new(0.1, 0.1, 0.1), gripper_down(0.3));
        w.move_tool(&target, GRIPPER_OPEN, 1.0, &mut |_| {});
        let got = w.robot_state().ee_pose;
        assert!((got.translation.vector - target.translation.vector).norm() < 2e-3);
        // A robot with the wrong number of joints is refused with a clear error.
        let two = r#"<robot name="two"><link name="a"/><link name="b"/>
          <joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/>
          <limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>"#;
        let r = Arc::new(Robot::from_urdf_str(two, None, None).unwrap());
        let err = World::with_robot(EffectorKind::Robot, PhysicsConfig::default(), r)
            .err()
            .unwrap();
        assert!(err.to_string().contains("has 1 joints"), "{err}");
        let bad = PhysicsConfig {
            physics_hz: 30.0,
            ..PhysicsConfig::default()
        };
        assert!(World::new(EffectorKind::Robot, bad).is_err());
    }

    #[test]
    fn released_cube_falls_and_rests_on_the_table() {
        let mut w = World::new(EffectorKind::Robot, PhysicsConfig::default()).unwrap();
        let start = Isometry3::translation(0.05, 0.0, 0.2);
        let i = w.add_object(cube_spec(), &start);
        w.wait(1.5, &mut |_| {});
        let p = w.object_pose(i);
        assert!(
            (p.translation.z - 0.025).abs() < 2e-3,
            "rests at {}",
            p.translation.z
        );
        assert!((p.translation.x - 0.05).abs() < 5e-3 && p.translation.y.abs() < 5e-3);
        assert!(w.object_speed(i) < 1e-2);
    }

    #[test]
    fn grasp_holds_and_release_drops() {
        let mut w = World::new(EffectorKind::Robot, PhysicsConfig::default()).unwrap();
        let i = w.add_object(
            cube_spec(),
            &Isometry3::from_parts(
                Translation3::new(0.05, -0.08, 0.025),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.4),
            ),
        );
        w.wait(0.3, &mut |_| {});
        w.grasp(i, 0.15, &mut |_| {}).unwrap();
        assert_eq!(w.robot_state().holding.as_deref(), Some("cube"));
        assert!((w.object_pose(i).translation.z - 0.15).abs() < 3e-3);
        // Carried along with the tool.
        let mut t = w.robot_state().ee_pose;
        t.translation.y += 0.1;
        w.move_tool(&t, 0.05, 1.0, &mut |_| {});
        assert!((w.object_pose(i).translation.y - 0.02).abs() < 3e-3);
        w.release();
        w.wait(1.5, &mut |_| {});
        let p = w.object_pose(i);
        assert!(
            (p.translation.z - 0.025).abs() < 3e-3,
            "fell to {}",
            p.translation.z
        );
    }

    #[test]
    fn arm_pushes_objects_and_ignores_itself() {
        let mut w = World::new(EffectorKind::Robot, PhysicsConfig::default()).unwrap();
        let i = w.add_object(cube_spec(), &Isometry3::translation(0.05, 0.0, 0.025));
        w.wait(0.2, &mut |_| {});
        // Lower the closed gripper beside the cube and sweep through where it stands.
        let low = Isometry3::from_parts(Translation3::new(0.05, -0.1, 0.03), gripper_down(0.0));
        w.move_tool(&low, 0.0, 1.0, &mut |_| {});
        let through = Isometry3::from_parts(Translation3::new(0.05, 0.1, 0.03), gripper_down(0.0));
        w.move_tool(&through, 0.0, 1.0, &mut |_| {});
        w.wait(0.5, &mut |_| {});
        assert!(
            w.object_pose(i).translation.y > 0.03,
            "cube was pushed along +y"
        );
        // No contact pair between two robot colliders.
        let robot: std::collections::HashSet<_> = w
            .appearance
            .iter()
            .filter(|(_, a)| a.instance_id == EFFECTOR_ID)
            .map(|(h, _)| *h)
            .collect();
        for pair in w.physics.contact_pairs() {
            assert!(!(robot.contains(&pair.collider1) && robot.contains(&pair.collider2)));
        }
    }
}

//! The paper's tasks: their objects (labels in task order, the first being the anchor), nominal
//! and seeded start positions, episode length, disturbances, and physical success tests.
//!
//! A success test reads the settled physics state, never the demonstrator's intent, so a policy
//! that gets the object there by any route passes and a near miss fails.

use crate::objects::{ObjectShape, ObjectSpec, Role};
use crate::render::Texture;
use crate::screen::{SCREEN_HALF_THICKNESS, ScreenWindow, screen_half_side};
use crate::views::DEFAULT_EYE;
use crate::world::{World, wrap_angle};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::f64::consts::PI;

/// The three tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TaskKind {
    BlockOnBlock,
    BlockInBowl,
    RingOnTower,
}

impl TaskKind {
    pub const ALL: [TaskKind; 3] = [
        TaskKind::BlockOnBlock,
        TaskKind::BlockInBowl,
        TaskKind::RingOnTower,
    ];

    pub fn name(&self) -> &'static str {
        match self {
            TaskKind::BlockOnBlock => "block-on-block",
            TaskKind::BlockInBowl => "block-in-bowl",
            TaskKind::RingOnTower => "ring-on-tower",
        }
    }
}

impl std::fmt::Display for TaskKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for TaskKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        TaskKind::ALL
            .into_iter()
            .find(|t| t.name() == s)
            .ok_or_else(|| {
                format!(
                    "unknown task '{s}' (tasks: {})",
                    TaskKind::ALL.map(|t| t.name()).join(", ")
                )
            })
    }
}

/// A change to one object's look or size (the embedding stage wants, say, a bigger green ring).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ObjectOverride {
    /// Linear RGB 0..1.
    pub colour: Option<[f32; 3]>,
    /// Multiplies every length of the object.
    pub scale: Option<f64>,
    pub texture: Option<Texture>,
}

/// The paper's artificial black-out of random image patches.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BlackOut {
    /// Patches per frame.
    pub count: usize,
    /// Largest patch side in pixels.
    pub max_size: u32,
}

impl BlackOut {
    /// Largest patch side when a setting names only the count: Block-in-Bowl's recipe (4
    /// patches of at most 16 px at 160×120).
    pub const DEFAULT_MAX_SIZE: u32 = 16;
}

/// A black-out setting as the command line writes it: `none`, `COUNT` or `COUNT,MAX_SIZE`
/// (pixels; [`BlackOut::DEFAULT_MAX_SIZE`] when left out). The one parser of the setting, so
/// every command reads it alike.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlackOutSetting(pub Option<BlackOut>);

impl std::str::FromStr for BlackOutSetting {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let s = s.trim();
        if s == "none" {
            return Ok(Self(None));
        }
        let bad = || format!("'{s}' is not none, COUNT or COUNT,MAX_SIZE (whole numbers)");
        let (count, max_size) = match s.split_once(',') {
            Some((c, m)) => (c, m.trim().parse::<u32>().map_err(|_| bad())?),
            None => (s, BlackOut::DEFAULT_MAX_SIZE),
        };
        let count = count.trim().parse::<usize>().map_err(|_| bad())?;
        if max_size == 0 && count > 0 {
            return Err(format!("'{s}': MAX_SIZE must be at least 1 pixel"));
        }
        Ok(Self(Some(BlackOut { count, max_size })))
    }
}

/// How completely the task's world hides its objects from the default camera.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Occlusion {
    /// Objects are at most partly hidden: by the occluder panels (where they are on), the
    /// arm, each other.
    #[default]
    Partial,
    /// Beyond the paper: besides the partial occluders, a moving screen (see
    /// [`crate::screen`]) hides the carried object completely from the default camera in the
    /// middle of the carry ([`FULL_OCCLUSION_WINDOW`]), in the demonstration and in every
    /// rollout.
    Full,
    /// As [`Occlusion::Full`], but the screen hides the placement instead
    /// ([`LATE_OCCLUSION_WINDOW`]): the descent, the release and the settled end state.
    FullLate,
}

impl Occlusion {
    pub const ALL: [Occlusion; 3] = [Occlusion::Partial, Occlusion::Full, Occlusion::FullLate];

    pub fn name(&self) -> &'static str {
        match self {
            Occlusion::Partial => "partial",
            Occlusion::Full => "full",
            Occlusion::FullLate => "full-late",
        }
    }

    /// When the screen hides the carried object; `None` without a screen.
    pub fn window(&self) -> Option<ScreenWindow> {
        match self {
            Occlusion::Partial => None,
            Occlusion::Full => Some(FULL_OCCLUSION_WINDOW),
            Occlusion::FullLate => Some(LATE_OCCLUSION_WINDOW),
        }
    }

    pub fn is_partial(&self) -> bool {
        *self == Occlusion::Partial
    }
}

impl std::fmt::Display for Occlusion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Occlusion {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Occlusion::ALL
            .into_iter()
            .find(|o| o.name() == s)
            .ok_or_else(|| format!("unknown occlusion '{s}' (partial, full or full-late)"))
    }
}

/// The observations (control-step boundaries) during which the full occlusion's screen hides
/// the carried object: 7 in a row, in the middle of the demonstrator's 13-step carry, where the
/// object moves fastest (about 70 % of its way), so a held estimate is far off by the end.
pub const FULL_OCCLUSION_WINDOW: ScreenWindow = ScreenWindow { first: 4, last: 10 };

/// The placement's full occlusion: from observation 14 (the last step of the carry) through
/// the descent, the release at step 17 and the 2 s of settling (4 control periods) after the
/// last step, so observations 14–20, the settled end state included, show none of the object.
pub const LATE_OCCLUSION_WINDOW: ScreenWindow = ScreenWindow {
    first: 14,
    last: 24,
};

/// Label of the full occlusion's screen in instance maps (an occluder, so everything that
/// treats `occluder_` objects as clutter treats it alike).
pub const SCREEN_LABEL: &str = "occluder_screen";

/// Choices that vary a task without changing what success means.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskOptions {
    /// Occluders between the default camera and the objects; `None` takes the task's default
    /// (on for block-in-bowl only).
    pub occluders: Option<bool>,
    /// Black-out patches in recorded RGB; off by default.
    pub blackout: Option<BlackOut>,
    /// Number of distractor objects on the table.
    pub distractors: usize,
    /// Per-label changes of colour, texture or size.
    pub overrides: BTreeMap<String, ObjectOverride>,
    /// Partial (the paper's) or full occlusion of the carried object.
    #[serde(default, skip_serializing_if = "Occlusion::is_partial")]
    pub occlusion: Occlusion,
    /// Radius (metres) around nominal within which task objects start; `None` takes the
    /// paper's 10 cm ([`DEFAULT_START_RADIUS`]). Wider starts are what a learner that covers
    /// several start regions is measured on; left out of files when `None`, so every earlier
    /// file reads and writes as before.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_radius: Option<f64>,
}

/// The paper's start region: task objects within 10 cm of nominal.
pub const DEFAULT_START_RADIUS: f64 = 0.10;

/// Widest start radius a task takes (metres): the table's start area is 26 × 42 cm.
pub const MAX_START_RADIUS: f64 = 0.3;

impl Default for TaskOptions {
    fn default() -> Self {
        Self {
            occluders: None,
            blackout: None,
            distractors: 2,
            overrides: BTreeMap::new(),
            occlusion: Occlusion::Partial,
            start_radius: None,
        }
    }
}

/// Outcome of a physical success test.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    pub success: bool,
    /// Human-readable reason, with the measured numbers.
    pub detail: String,
    /// How far the placement missed its target (metres): the held cube's xy offset from the
    /// lower cube's centre, the cube's from the bowl's axis, the tower's axis from the ring's
    /// centre. `None` where the shapes have no test or the ring lies parallel to the axis.
    #[serde(default)]
    pub placement_offset_m: Option<f64>,
}

/// A task instance: objects, where they start, how long an episode is.
#[derive(Debug, Clone)]
pub struct Task {
    pub kind: TaskKind,
    /// Task objects in task order; the first is the anchor.
    pub objects: Vec<ObjectSpec>,
    /// Nominal (x, y) of each task object.
    pub nominal: Vec<[f64; 2]>,
    /// Index of the object the demonstrator carries.
    pub held: usize,
    /// Control steps per episode.
    pub steps: usize,
    /// The held object is released when this many steps remain.
    pub release_steps: usize,
    /// Start positions are drawn uniformly within this radius of nominal (metres).
    pub start_radius: f64,
    /// Seconds of physics after the last step before the success test.
    pub settle_time: f64,
    pub occluders: bool,
    pub blackout: Option<BlackOut>,
    pub distractors: usize,
    pub occlusion: Occlusion,
}

/// Where everything starts in one seeded episode.
#[derive(Debug, Clone)]
pub struct Start {
    /// Pose of each task object.
    pub poses: Vec<Isometry3<f64>>,
    /// Distractors and occluders with their poses.
    pub extras: Vec<(ObjectSpec, Isometry3<f64>)>,
    /// The full occlusion's screen, where the task has one.
    pub screen: Option<ScreenStart>,
}

/// The moving screen of one episode: the panel, what it hides from which eye, when, and from
/// which side it comes (drawn from the seed).
#[derive(Debug, Clone, PartialEq)]
pub struct ScreenStart {
    pub spec: ObjectSpec,
    /// Index of the task object it hides.
    pub target: usize,
    pub eye: [f64; 3],
    pub window: ScreenWindow,
    /// +1 or −1 (see [`crate::world::World::add_screen`]).
    pub side: f64,
}

/// Part of the table where task objects may start (inside the arm's workspace).
const START_X: [f64; 2] = [-0.09, 0.17];
const START_Y: [f64; 2] = [-0.21, 0.21];
/// Clearance between footprints that leaves room for open fingers.
const CLEARANCE: f64 = 0.05;

fn upright(x: f64, y: f64, z: f64, yaw: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
    )
}

/// Distance from point `p` to segment `a`–`b` in the plane.
fn dist_to_segment(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p[0] - a[0] - t * dx).hypot(p[1] - a[1] - t * dy)
}

/// Most distractor objects a task takes: the free table around the task objects and the
/// carrying path fits about this many, and a larger count would be recorded but not placed.
pub const MAX_DISTRACTORS: usize = 12;

impl Task {
    pub fn new(kind: TaskKind, options: &TaskOptions) -> Result<Task, String> {
        if options.distractors > MAX_DISTRACTORS {
            return Err(format!(
                "distractors {} exceeds the limit of {MAX_DISTRACTORS} (the table fits no more)",
                options.distractors
            ));
        }
        let start_radius = options.start_radius.unwrap_or(DEFAULT_START_RADIUS);
        if !(start_radius.is_finite() && start_radius > 0.0 && start_radius <= MAX_START_RADIUS) {
            return Err(format!(
                "start radius must be within (0, {MAX_START_RADIUS}] metres, got {start_radius}"
            ));
        }
        let red = [0.8, 0.06, 0.05];
        let blue = [0.05, 0.15, 0.75];
        let (objects, nominal) = match kind {
            TaskKind::BlockOnBlock => (
                vec![
                    ObjectSpec::new("blue_cube", ObjectShape::Cube { size: 0.05 }, blue)
                        .with_texture(Texture::Speckle {
                            amount: 0.15,
                            seed: 3,
                        }),
                    ObjectSpec::new("red_cube", ObjectShape::Cube { size: 0.05 }, red),
                ],
                vec![[0.06, 0.08], [0.0, -0.08]],
            ),
            TaskKind::BlockInBowl => (
                vec![
                    ObjectSpec::new(
                        "bowl",
                        ObjectShape::Bowl {
                            radius: 0.05,
                            height: 0.05,
                            wall: 0.006,
                            flare_deg: 15.0,
                        },
                        [0.9, 0.85, 0.75],
                    )
                    .with_density(1200.0),
                    ObjectSpec::new("red_cube", ObjectShape::Cube { size: 0.05 }, red),
                ],
                vec![[0.06, 0.08], [0.0, -0.08]],
            ),
            TaskKind::RingOnTower => (
                vec![
                    ObjectSpec::new(
                        "tower",
                        ObjectShape::Tower {
                            radius: 0.012,
                            height: 0.07,
                            base_radius: 0.05,
                            base_height: 0.01,
                        },
                        [0.2, 0.55, 0.2],
                    )
                    .with_density(2500.0)
                    .with_texture(Texture::Stripes {
                        width: 0.01,
                        colour: [0.1, 0.3, 0.1],
                    }),
                    ObjectSpec::new(
                        "ring",
                        ObjectShape::Ring {
                            major: 0.045,
                            minor: 0.008,
                        },
                        [0.9, 0.55, 0.05],
                    )
                    .with_density(1200.0),
                ],
                vec![[0.06, 0.08], [0.0, -0.09]],
            ),
        };
        let mut objects = objects;
        for (label, ov) in &options.overrides {
            let Some(o) = objects.iter_mut().find(|o| &o.label == label) else {
                return Err(format!(
                    "override for '{label}', which is not an object of {kind} (objects: {})",
                    objects
                        .iter()
                        .map(|o| o.label.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ));
            };
            if let Some(c) = ov.colour {
                if !c.iter().all(|v| (0.0..=1.0).contains(v)) {
                    return Err(format!("colour of '{label}' must be in 0..1, got {c:?}"));
                }
                o.colour = c;
            }
            if let Some(s) = ov.scale {
                if !(0.5..=1.5).contains(&s) {
                    return Err(format!(
                        "scale of '{label}' must be within 0.5..1.5 (the gripper opens 9 cm), got {s}"
                    ));
                }
                o.shape = o.shape.scaled(s);
            }
            if let Some(t) = ov.texture {
                o.texture = t;
            }
        }
        Ok(Task {
            kind,
            objects,
            nominal,
            held: 1,
            steps: 20,
            release_steps: 3,
            start_radius,
            settle_time: 2.0,
            occluders: options.occluders.unwrap_or(kind == TaskKind::BlockInBowl),
            blackout: options.blackout,
            distractors: options.distractors,
            occlusion: options.occlusion,
        })
    }

    pub fn labels(&self) -> Vec<String> {
        self.objects.iter().map(|o| o.label.clone()).collect()
    }

    /// Step at which the held object is let go.
    pub fn release_step(&self) -> usize {
        self.steps.saturating_sub(self.release_steps)
    }

    /// Seeded start: task objects within `start_radius` of nominal and apart from each other,
    /// distractors away from them and from the carrying path, occluders (if on) between the
    /// default camera (which looks from +x) and each task object.
    pub fn sample_start(&self, seed: u64) -> Start {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5157_4152_5453);
        let n = self.objects.len();
        let mut xy = vec![[0.0; 2]; n];
        let mut yaw = vec![0.0; n];
        for _attempt in 0..10_000 {
            for i in 0..n {
                let r = self.start_radius * rng.random::<f64>().sqrt();
                let a = rng.random_range(-PI..PI);
                xy[i] = [
                    self.nominal[i][0] + r * a.cos(),
                    self.nominal[i][1] + r * a.sin(),
                ];
                yaw[i] = rng.random_range(-PI / 4.0..PI / 4.0);
            }
            let inside = xy.iter().all(|p| {
                (START_X[0]..=START_X[1]).contains(&p[0])
                    && (START_Y[0]..=START_Y[1]).contains(&p[1])
            });
            let apart = (0..n).all(|i| {
                (0..i).all(|j| {
                    let d = (xy[i][0] - xy[j][0]).hypot(xy[i][1] - xy[j][1]);
                    d > self.objects[i].shape.footprint_radius()
                        + self.objects[j].shape.footprint_radius()
                        + CLEARANCE
                })
            });
            if inside && apart {
                break;
            }
        }
        let poses = (0..n)
            .map(|i| {
                upright(
                    xy[i][0],
                    xy[i][1],
                    self.objects[i].shape.rest_height(),
                    yaw[i],
                )
            })
            .collect();
        let mut extras = Vec::new();
        let mut taken: Vec<([f64; 2], f64)> = (0..n)
            .map(|i| (xy[i], self.objects[i].shape.footprint_radius()))
            .collect();
        let path = (xy[self.held], xy[0]);
        let palette: [([f32; 3], Texture); 4] = [
            (
                [0.9, 0.8, 0.1],
                Texture::Stripes {
                    width: 0.012,
                    colour: [0.5, 0.4, 0.05],
                },
            ),
            ([0.5, 0.15, 0.6], Texture::Plain),
            (
                [0.1, 0.6, 0.6],
                Texture::Checker {
                    cell: 0.015,
                    colour: [0.9, 0.9, 0.9],
                },
            ),
            ([0.95, 0.45, 0.6], Texture::Plain),
        ];
        for k in 0..self.distractors {
            let shape = if k % 2 == 0 {
                ObjectShape::Cylinder {
                    radius: 0.022,
                    height: 0.06,
                }
            } else {
                ObjectShape::Box {
                    half: [0.02, 0.03, 0.02],
                }
            };
            let fr = shape.footprint_radius();
            let (colour, texture) = palette[k % palette.len()];
            for _ in 0..1000 {
                let p = [rng.random_range(-0.2..0.3), rng.random_range(-0.3..0.3)];
                let free = taken
                    .iter()
                    .all(|(q, r)| (p[0] - q[0]).hypot(p[1] - q[1]) > r + fr + CLEARANCE)
                    && dist_to_segment(p, path.0, path.1) > fr + 0.09
                    // Not right under the robot's shoulder.
                    && p[0] > -0.25;
                if free {
                    let yaw = rng.random_range(-PI..PI);
                    extras.push((
                        ObjectSpec::new(&format!("distractor_{k}"), shape.clone(), colour)
                            .with_texture(texture)
                            .with_role(Role::Distractor),
                        upright(p[0], p[1], shape.rest_height(), yaw),
                    ));
                    taken.push((p, fr));
                    break;
                }
            }
        }
        if self.occluders {
            // A tall thin panel 13 cm on the camera's side of each task object, shifted sideways
            // so it hides part of the object from the default view.
            for (i, p) in xy.iter().enumerate() {
                let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
                let shift = side * rng.random_range(0.015..0.035);
                let shape = ObjectShape::Box {
                    half: [0.01, 0.035, 0.06],
                };
                extras.push((
                    ObjectSpec::new(&format!("occluder_{i}"), shape.clone(), [0.35, 0.35, 0.4])
                        .with_texture(Texture::Checker {
                            cell: 0.02,
                            colour: [0.55, 0.55, 0.6],
                        })
                        .with_role(Role::Occluder),
                    upright(p[0] + 0.13, p[1] + shift, shape.rest_height(), 0.0),
                ));
            }
        }
        // Drawn last, so every other choice of a start is the same with or without it.
        let screen = self.occlusion.window().map(|window| {
            let held = &self.objects[self.held];
            let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
            let half = screen_half_side(held.shape.bounding_radius());
            ScreenStart {
                spec: ObjectSpec::new(
                    SCREEN_LABEL,
                    ObjectShape::Box {
                        half: [SCREEN_HALF_THICKNESS, half, half],
                    },
                    [0.3, 0.32, 0.36],
                )
                .with_texture(Texture::Checker {
                    cell: 0.02,
                    colour: [0.5, 0.5, 0.55],
                })
                .with_role(Role::Occluder),
                target: self.held,
                eye: DEFAULT_EYE,
                window,
                side,
            }
        });
        Start {
            poses,
            extras,
            screen,
        }
    }

    /// Height the held object's origin is carried at: clear of every other task object.
    pub fn carry_height(&self) -> f64 {
        let tallest = self
            .objects
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != self.held)
            .map(|(_, o)| o.shape.height())
            .fold(0.0, f64::max);
        let held = &self.objects[self.held].shape;
        tallest + 0.03 + (held.height() - held.rest_height()).max(held.rest_height())
    }

    /// Where the demonstrator lets go of the held object (world pose of its origin), given
    /// the current state; among symmetric goal poses, the one nearest the held object's yaw.
    pub fn goal_pose(&self, world: &World) -> Isometry3<f64> {
        let anchor = world.object_pose(0);
        let held_pose = world.object_pose(self.held);
        let a = anchor.translation.vector;
        let held_shape = &self.objects[self.held].shape;
        let held_yaw = yaw_about_z(&held_pose.rotation);
        match (&self.objects[0].shape, held_shape) {
            (ObjectShape::Cube { size: sa }, ObjectShape::Cube { size: sh }) => {
                let ay = yaw_about_z(&anchor.rotation);
                let yaw = nearest_symmetric(ay, held_yaw, PI / 2.0);
                upright(a.x, a.y, a.z + sa / 2.0 + sh / 2.0 + 0.004, yaw)
            }
            (ObjectShape::Bowl { height, .. }, _) => upright(
                a.x,
                a.y,
                a.z + height + held_shape.rest_height() + 0.006,
                held_yaw,
            ),
            (
                ObjectShape::Tower {
                    height,
                    base_height,
                    ..
                },
                _,
            ) => upright(a.x, a.y, a.z + base_height + height - 0.02, held_yaw),
            _ => held_pose,
        }
    }

    /// The physical success test on the settled world.
    pub fn evaluate(&self, world: &World) -> Outcome {
        let anchor = world.object_pose(0);
        let held = world.object_pose(self.held);
        let a = anchor.translation.vector;
        let h = held.translation.vector;
        let still = world.object_speed(self.held) < 0.02 && world.object_spin(self.held) < 0.5;
        let xy = (h.x - a.x).hypot(h.y - a.y);
        let (success, detail, placement_offset_m) = match (
            &self.objects[0].shape,
            &self.objects[self.held].shape,
        ) {
            (ObjectShape::Cube { size: sa }, ObjectShape::Cube { size: sh }) => {
                // Resting on the top face: its centre half a side above that face, give or
                // take what a tilt or a corner contact changes, and the bottom cube upright
                // on the table.
                let gap = (h.z - a.z) - (sa + sh) / 2.0;
                let bottom_on_table = (a.z - sa / 2.0).abs() < 0.005;
                let ok = xy < sa / 2.0 && gap.abs() < 0.006 && bottom_on_table && still;
                (
                    ok,
                    format!(
                        "xy offset {:.1} mm (< {:.1}), height gap {:.1} mm (|·| < 6), bottom cube at {:.1} mm, at rest: {still}",
                        xy * 1e3,
                        sa / 2.0 * 1e3,
                        gap * 1e3,
                        a.z * 1e3
                    ),
                    Some(xy),
                )
            }
            (bowl @ ObjectShape::Bowl { height, wall, .. }, _) => {
                let rim = bowl.rim_radius().unwrap_or(0.0);
                let rim_z = a.z + height;
                // Held up by the bowl's floor, not lying under or through it.
                let floor = a.z + wall + self.objects[self.held].shape.rest_height();
                let ok = xy < rim && h.z < rim_z && h.z > floor - 0.005 && still;
                (
                    ok,
                    format!(
                        "{:.1} mm from the bowl axis (< rim radius {:.1}), centre {:.1} mm (< rim {:.1}), at rest: {still}",
                        xy * 1e3,
                        rim * 1e3,
                        h.z * 1e3,
                        rim_z * 1e3
                    ),
                    Some(xy),
                )
            }
            (
                ObjectShape::Tower {
                    height,
                    base_height,
                    ..
                },
                ObjectShape::Ring { major, minor },
            ) => {
                // Where the tower's axis crosses the ring's plane, relative to the ring centre.
                let axis = anchor.rotation * Vector3::z();
                let normal = held.rotation * Vector3::z();
                let top = a + axis * (base_height + height);
                let denom = normal.dot(&axis);
                let hole = major - minor;
                let (through, off) = if denom.abs() > 1e-6 {
                    let t = normal.dot(&(h - a)) / denom;
                    let x = a + axis * t;
                    let off = (x - h).norm();
                    (off < hole && t >= 0.0 && t <= base_height + height, off)
                } else {
                    (false, f64::INFINITY)
                };
                let below = (h - top).dot(&axis) < 0.0;
                let ok = through && below && still;
                (
                    ok,
                    format!(
                        "tower axis {:.1} mm from the ring centre (< hole {:.1}), ring {:.1} mm below the top, at rest: {still}",
                        off * 1e3,
                        hole * 1e3,
                        -(h - top).dot(&axis) * 1e3
                    ),
                    off.is_finite().then_some(off),
                )
            }
            _ => (false, "no success test for these shapes".to_owned(), None),
        };
        Outcome {
            success,
            detail,
            placement_offset_m,
        }
    }
}

/// Yaw of an orientation's x axis about world z.
pub fn yaw_about_z(r: &UnitQuaternion<f64>) -> f64 {
    let x = r * Vector3::x();
    x.y.atan2(x.x)
}

/// Of `base + k·period`, the angle nearest `to`.
fn nearest_symmetric(base: f64, to: f64, period: f64) -> f64 {
    let k = (wrap_angle(to - base) / period).round();
    wrap_angle(base + k * period)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::{EffectorKind, PhysicsConfig};

    #[test]
    fn black_out_settings_parse_alike_everywhere() {
        let p = |s: &str| s.parse::<BlackOutSetting>().map(|b| b.0);
        assert_eq!(
            p("5,20"),
            Ok(Some(BlackOut {
                count: 5,
                max_size: 20
            }))
        );
        assert_eq!(
            p(" 3 ").map(|b| b.map(|b| b.max_size)),
            Ok(Some(BlackOut::DEFAULT_MAX_SIZE))
        );
        assert_eq!(p("none"), Ok(None));
        for bad in ["x", "", "3,", "-1", "3,4,5", "2,0", "1.5"] {
            assert!(p(bad).is_err(), "{bad:?} parsed");
        }
    }

    fn world_with(task: &Task, poses: &[Isometry3<f64>]) -> World {
        let mut w = World::new(EffectorKind::Robot, PhysicsConfig::default()).unwrap();
        for (o, p) in task.objects.iter().zip(poses) {
            w.add_object(o.clone(), p);
        }
        w
    }

    /// Drops the held object at `pose` (a little above where it should rest) and settles.
    fn outcome_of_drop(
        kind: TaskKind,
        place: impl Fn(&Task, &Isometry3<f64>) -> Isometry3<f64>,
    ) -> Outcome {
        let task = Task::new(kind, &TaskOptions::default()).unwrap();
        let anchor = upright(0.05, 0.05, task.objects[0].shape.rest_height(), 0.3);
        let far = upright(0.0, -0.15, task.objects[1].shape.rest_height(), 0.0);
        let mut w = world_with(&task, &[anchor, far]);
        w.wait(0.3, &mut |_| {});
        let target = place(&task, &w.object_pose(0));
        let body = w.objects()[1].body;
        w.physics.bodies[body].set_position(crate::objects::to_pose(&target), true);
        w.wait(2.0, &mut |_| {});
        task.evaluate(&w)
    }

    #[test]
    fn more_distractors_than_the_table_fits_are_refused() {
        let many = TaskOptions {
            distractors: 100_000,
            ..TaskOptions::default()
        };
        let err = Task::new(TaskKind::BlockOnBlock, &many).unwrap_err();
        assert!(
            err.contains("distractors 100000 exceeds the limit of 12"),
            "{err}"
        );
        let most = TaskOptions {
            distractors: MAX_DISTRACTORS,
            ..TaskOptions::default()
        };
        assert_eq!(
            Task::new(TaskKind::BlockOnBlock, &most)
                .unwrap()
                .distractors,
            MAX_DISTRACTORS
        );
    }

    #[test]
    fn block_on_block_success_test_both_ways() {
        let on = outcome_of_drop(TaskKind::BlockOnBlock, |_, a| {
            let mut p = *a;
            p.translation.z += 0.052;
            p
        });
        assert!(on.success, "{}", on.detail);
        // Beside the cube: fails.
        let beside = outcome_of_drop(TaskKind::BlockOnBlock, |_, a| {
            let mut p = *a;
            p.translation.x += 0.07;
            p.translation.z += 0.002;
            p
        });
        assert!(!beside.success, "{}", beside.detail);
        // The offset it reports is the one its detail prints, near the 70 mm it was dropped at.
        let offset = beside
            .placement_offset_m
            .expect("a cube test measures its offset");
        assert!((0.05..0.09).contains(&offset), "{offset}");
        assert!(beside.detail.contains(&format!("{:.1} mm", offset * 1e3)));
        assert!(on.placement_offset_m.is_some_and(|o| o < 0.0125));
        // Overhanging by more than half a side: topples off, fails.
        let overhang = outcome_of_drop(TaskKind::BlockOnBlock, |_, a| {
            let mut p = *a;
            p.translation.y += 0.035;
            p.translation.z += 0.052;
            p
        });
        assert!(!overhang.success, "{}", overhang.detail);
    }

    #[test]
    fn block_in_bowl_success_test_both_ways() {
        let inside = outcome_of_drop(TaskKind::BlockInBowl, |_, a| {
            let mut p = *a;
            p.translation.z += 0.08;
            p
        });
        assert!(inside.success, "{}", inside.detail);
        let outside = outcome_of_drop(TaskKind::BlockInBowl, |_, a| {
            let mut p = *a;
            p.translation.x += 0.11;
            p.translation.z += 0.03;
            p
        });
        assert!(!outside.success, "{}", outside.detail);
        assert!(inside.placement_offset_m < outside.placement_offset_m);
    }

    #[test]
    fn ring_on_tower_success_test_both_ways() {
        let around = outcome_of_drop(TaskKind::RingOnTower, |_, a| {
            let mut p = *a;
            p.translation.z += 0.06;
            p
        });
        assert!(around.success, "{}", around.detail);
        // Dropped beside the tower: fails.
        let beside = outcome_of_drop(TaskKind::RingOnTower, |_, a| {
            let mut p = *a;
            p.translation.x += 0.12;
            p.translation.z += 0.02;
            p
        });
        assert!(!beside.success, "{}", beside.detail);
        // Dropped onto the tower top off-centre (pole outside the hole): fails.
        let on_top = outcome_of_drop(TaskKind::RingOnTower, |_, a| {
            let mut p = *a;
            p.translation.x += 0.045;
            p.translation.z += 0.1;
            p
        });
        assert!(!on_top.success, "{}", on_top.detail);
    }

    #[test]
    fn full_occlusion_adds_a_seeded_screen_and_changes_nothing_else_of_a_start() {
        assert_eq!("full".parse::<Occlusion>(), Ok(Occlusion::Full));
        assert_eq!("partial".parse::<Occlusion>(), Ok(Occlusion::Partial));
        assert!(
            "half"
                .parse::<Occlusion>()
                .unwrap_err()
                .contains("full-late")
        );
        let full = TaskOptions {
            occlusion: Occlusion::Full,
            ..TaskOptions::default()
        };
        let with = Task::new(TaskKind::BlockInBowl, &full).unwrap();
        let without = Task::new(TaskKind::BlockInBowl, &TaskOptions::default()).unwrap();
        let mut sides = Vec::new();
        for seed in 0..20 {
            let (a, b) = (with.sample_start(seed), without.sample_start(seed));
            assert_eq!(a.poses, b.poses);
            assert_eq!(a.extras.len(), b.extras.len());
            assert!(b.screen.is_none());
            let s = a.screen.expect("full occlusion has a screen");
            assert_eq!((s.target, s.window), (with.held, FULL_OCCLUSION_WINDOW));
            assert_eq!(s.spec.label, SCREEN_LABEL);
            sides.push(s.side);
            assert_eq!(Some(s), with.sample_start(seed).screen);
        }
        // It comes from either side, by the seed.
        assert!(sides.contains(&1.0) && sides.contains(&-1.0), "{sides:?}");
        // The default options serialise as before the setting existed.
        let json = serde_json::to_string(&TaskOptions::default()).unwrap();
        assert!(!json.contains("occlusion"), "{json}");
    }

    #[test]
    fn starts_are_seeded_within_radius_and_apart() {
        for kind in TaskKind::ALL {
            let task = Task::new(kind, &TaskOptions::default()).unwrap();
            for seed in 0..50 {
                let s = task.sample_start(seed);
                let again = task.sample_start(seed);
                assert_eq!(s.poses, again.poses);
                for (p, n) in s.poses.iter().zip(&task.nominal) {
                    let d = (p.translation.x - n[0]).hypot(p.translation.y - n[1]);
                    assert!(d <= task.start_radius + 1e-12, "{kind} seed {seed}: {d}");
                }
                let d = (s.poses[0].translation.vector - s.poses[1].translation.vector)
                    .xy()
                    .norm();
                assert!(d > 0.1, "{kind} seed {seed}: objects {d} apart");
            }
        }
    }

    #[test]
    fn overrides_change_colour_and_size_and_reject_unknown_labels() {
        let mut o = TaskOptions::default();
        o.overrides.insert(
            "ring".into(),
            ObjectOverride {
                colour: Some([0.1, 0.8, 0.1]),
                scale: Some(1.2),
                texture: None,
            },
        );
        let t = Task::new(TaskKind::RingOnTower, &o).unwrap();
        assert_eq!(t.objects[1].colour, [0.1, 0.8, 0.1]);
        assert_eq!(
            t.objects[1].shape,
            ObjectShape::Ring {
                major: 0.045 * 1.2,
                minor: 0.008 * 1.2
            }
        );
        let err = Task::new(TaskKind::BlockOnBlock, &o).unwrap_err();
        assert!(err.contains("not an object of block-on-block"), "{err}");
        assert!("ring-on-tower".parse::<TaskKind>().is_ok());
        assert!(
            "stack"
                .parse::<TaskKind>()
                .unwrap_err()
                .contains("block-in-bowl")
        );
    }
}

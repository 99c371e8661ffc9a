//! Simulated tabletop world: a 7-DOF arm loaded from URDF, objects under rapier3d physics,
//! a ray-cast RGB-D camera, the paper's tasks with physical success tests, and scripted
//! demonstrators that record episodes in the shared format.
//!
//! - [`robot`]: URDF → serial chain, collision shapes, forward kinematics, Jacobian.
//! - [`ik`]: damped-least-squares inverse kinematics with limits and a null-space rest pull.
//! - [`objects`]: cubes, bowl, ring, tower, distractors as rapier colliders.
//! - [`world`]: the table, the arm (kinematic links) or floating hand, the grasp primitive.
//! - [`tasks`]: block-on-block, block-in-bowl, ring-on-tower: starts and success tests.
//! - [`screen`]: the moving screen that hides one object completely from one camera.
//! - [`env`](mod@env): the rollout API (reset to a seed, step with `[dx, dy, dz, dyaw]`, observe).
//! - [`demo`]: the scripted demonstrator, its success-rate evaluation and scripted mistakes
//!   (wrong executions the success tests reject).
//! - [`record`]: episodes on disk recorded while any policy drives the arm (the demonstrator,
//!   a mistake, a learned controller), and background episodes.
//! - [`render`], [`views`], [`bench`](mod@bench): the camera, its placements, the render benchmark.
//! - [`sensor`]: the errors of a real RGB-D sensor (RealSense, Kinect) applied after rendering.
//! - [`surfaces`]: the table and back wall textured with bundled photographs, and the light,
//!   drawn per episode (`--scene textured`).
//! - [`calibration`]: a checkerboard held by the arm, drawn into rendered views, and
//!   recordings of it for hand-eye calibration.
//!
//! World frame: z up, table top at z = 0, table centred on the origin, the arm's base at the
//! table's −x edge, the default camera looking from +x.

pub mod bench;
pub mod calibration;
pub mod render;
pub mod sensor;
pub mod surfaces;
pub mod views;

pub mod demo;
pub mod env;
pub mod ik;
pub mod objects;
pub mod record;
pub mod robot;
pub mod screen;
pub mod tasks;
pub mod world;

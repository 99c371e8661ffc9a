//! Simulated tabletop world: a 7-DOF arm loaded from URDF, objects under rapier3d physics,
//! a ray-cast RGB-D camera, the paper's tasks with physical success tests, and scripted
//! demonstrators that record episodes in the shared format.

pub mod bench;
pub mod render;
pub mod views;

pub mod demo;
pub mod env;
pub mod ik;
pub mod objects;
pub mod record;
pub mod robot;
pub mod tasks;
pub mod world;

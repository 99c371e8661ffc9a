//! Visual imitation end to end: shown one demonstration video, a robot learns the task with
//! PILQR on the object-centric state.
//!
//! - [`robot`]: the [`robot::Robot`] trait (RGB-D frames, proprioception, Cartesian steps,
//!   gripper, reset) and its simulator implementation; nothing above it knows which it drives.
//! - [`perceive`]: per-object observations from segmentation, colour blobs or the detector.
//! - [`state`]: x_t = [tool pose, its change, joints, φ(x_t)] (paper III.D); each object's
//!   centroid is tracked through misses by `dreamitate_embed::track`.
//! - [`demo`]: the demonstration's φ trajectory, measured once and aligned to the horizon.
//! - [`agent`]: PILQR's agent over a robot; parallel rollouts with success records;
//!   evaluation of a controller's mean from held-out starts.
//! - [`diagnose`]: the dynamics fit's prediction error on the next iteration's rollouts, and
//!   a perception's φ error against the segmentation along the demonstration.
//! - [`reduce`]: φ's appearance entries on their leading principal components.
//! - [`learn`]: the cost (Eq. 1 plus an action penalty), initial controller, iteration loop.
//! - [`sheet`]: contact sheets of rendered rollouts.
//! - [`run`]: a run's files and the wiring from its settings to the simulated robot.
//! - [`wide`]: wider starts: local controllers over cells of the start region and a global
//!   policy distilled from them.

pub mod agent;
pub mod demo;
pub mod diagnose;
pub mod error;
pub mod learn;
pub mod perceive;
pub mod reduce;
pub mod robot;
pub mod run;
pub mod sheet;
pub mod state;
pub mod tracked;
pub mod wide;

pub use error::{ImitateError, Result};

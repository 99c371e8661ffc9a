//! PILQR (Chebotar et al. 2017) as implemented in the GPS codebase: time-varying
//! linear-Gaussian controllers learned from a few rollouts per iteration by
//!
//! 1. fitting per-step linear-Gaussian dynamics with a GMM prior ([`dynamics`], [`gmm`]),
//! 2. an LQR step under a per-step KL bound with a dual search on η ([`traj_opt`]),
//! 3. a PI² step on the part of the cost the quadratic model misses, and
//! 4. the 'res_percent' rule that sizes each step's KL bound by how well the model explains
//!    the cost ([`algorithm`]).
//!
//! LQR alone and PI² alone sit behind the same [`traj_opt::TrajOptimizer`] interface for
//! comparison. [`systems`] holds the built-in test systems, [`bench`] the standard timings.

pub mod algorithm;
pub mod bench;
pub mod controller;
pub mod cost;
pub mod dynamics;
pub mod error;
pub mod gmm;
mod linalg;
pub mod sample;
pub mod systems;
pub mod traj_opt;

pub use algorithm::{Agent, Hyperparams, IterationStats, Learner, Method, rollouts, run_iteration};
pub use controller::{ControllerData, InitLqrParams, LinearGaussianController};
pub use cost::{Cost, CostExpansion, QuadraticCost, SmoothL1Cost, SmoothL1Params};
pub use error::{PilqrError, Result};
pub use sample::{Sample, SampleList};

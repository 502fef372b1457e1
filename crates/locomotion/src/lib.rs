//! The humanoid locomotion environment on MuJoCo.
//!
//! One shared [`MjModel`](mujoco_rs::prelude::MjModel) (robot + terrain heightfield) and one
//! `MjData` per env, stepped in parallel under rayon — MuJoCo's own pattern for RL. The learners
//! see it only through [`dppo_vecenv::VecEnv`].
#![warn(missing_docs)]

pub mod error;
pub mod robot;

pub use error::{Error, Result};
pub mod commands;
pub mod config;
pub mod depth;
pub mod domain_rand;
pub mod env;
pub mod eval;
pub mod mirror;
pub mod perturbation;
pub mod render;
pub mod rewards;

pub use dppo_obs::{gait, math, observations};

pub use config::EnvConfig;
pub use env::{LocomotionEnv, TRACKING_ERROR_NAMES};
pub use robot::RobotDescription;
pub mod bench;

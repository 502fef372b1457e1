//! `dppo-deploy`: what runs on the robot. A [`Controller`] is called at the policy rate (50 Hz)
//! with the robot's proprioception, the velocity command and, when the depth camera has a new
//! frame, its point cloud; it returns the joint position targets and the PD gains to track them
//! with. It owns everything the policy needs between calls: the 50-frame history, the gait
//! clock, the gait-cycle velocity average, the elevation map the scan dots are read from, and
//! the network with its observation statistics.
//!
//! It is built over `dppo-nn` (the networks), `dppo-obs` (the observation writers the simulated
//! env uses too, so the robot computes exactly what the policy was trained on) and
//! `dppo-perception` (the map), and builds without MuJoCo and without the RL crate. Its input is
//! a [`PolicyBundle`]: a folder with the weights and everything the controller must know of the
//! training (`dppo export --deploy DIR` writes one from a checkpoint).
#![warn(missing_docs)]

pub mod bundle;
pub mod controller;
pub mod error;

pub use bundle::{DeployConfig, PolicyBundle};
pub use controller::{Controller, DepthFrame, Output, RobotState};
pub use error::{Error, Result};

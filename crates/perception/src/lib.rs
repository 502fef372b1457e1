//! Perception as a robot has it: where the policy's scan dots lie around the robot, and how
//! the heights it reads there differ from the truth.
//!
//! Pure Rust — no MuJoCo, no learning — so the same code runs in simulation and on the robot.
//! The simulator's clean heights go in; what a student sees comes out.
#![warn(missing_docs)]

pub mod bench;
pub mod depth_camera;
pub mod elevation_map;
pub mod scan_grid;
pub mod scan_noise;

pub use depth_camera::{DepthCameraConfig, Pinhole};
pub use elevation_map::{ElevationMap, ElevationMapConfig};
pub use scan_grid::{ScanGrid, ScanGridConfig};
pub use scan_noise::{ScanNoise, ScanNoiseConfig};

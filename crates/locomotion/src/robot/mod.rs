//! The robot: its config (TOML) and the compiled MuJoCo model with resolved indices.

pub mod config;
pub mod model;

pub use config::{FootConfig, JointConfig, MjcfSource, RobotConfig, RobotDescription};
pub use model::{
    Drive, FootIndex, HeightfieldInput, JointIndex, RobotIndex, SimSettings, build_model,
};

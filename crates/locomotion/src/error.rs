//! The crate's error type: every failure names the file, field or object at fault.

use std::path::PathBuf;

/// Errors of the locomotion env.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A malformed config (TOML syntax, unknown key, bad value).
    #[error("config error: {0}")]
    Config(String),
    /// A robot description that does not fit its MJCF.
    #[error("robot error: {0}")]
    Robot(String),
    /// MuJoCo rejected the model or could not simulate it.
    #[error("MuJoCo error: {0}")]
    Mujoco(String),
    /// The terrain could not be built.
    #[error("terrain error: {0}")]
    Terrain(String),
}

/// Result alias of the crate.
pub type Result<T> = std::result::Result<T, Error>;

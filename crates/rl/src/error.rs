//! The crate's one error type.
//!
//! Every fallible function in `dppo-rl` returns [`Result`]. Variants name the thing that went
//! wrong (the tensor, the observation group, the file) so that the binary can print one line a
//! user can act on without a backtrace; candle's own errors are wrapped as they are.

use std::path::PathBuf;

/// Everything that can go wrong in this crate.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A tensor operation failed inside candle.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),

    /// A network, its weights or the optimiser failed (`dppo-nn`).
    #[error(transparent)]
    Nn(#[from] dppo_nn::Error),

    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },

    /// A JSON sidecar could not be written or parsed.
    #[error("{path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// What serde_json said.
        #[source]
        source: serde_json::Error,
    },

    /// A configuration value is out of range or inconsistent with another.
    #[error("invalid config: {0}")]
    Config(String),

    /// The environment handed back buffers of the wrong size.
    #[error("environment: {0}")]
    Env(String),
}

/// `Result` with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}

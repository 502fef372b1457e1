//! The crate's one error type.
//!
//! Every fallible function in `dppo-nn` returns [`Result`]. Variants name the thing that went
//! wrong (the tensor, the observation group, the file) so that the binary can print one line a
//! user can act on without a backtrace; candle's own errors are wrapped as they are.

use std::path::PathBuf;

/// Everything that can go wrong in this crate.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A tensor operation failed inside candle.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),

    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },

    /// A safetensors file could not be written or parsed.
    #[error("{path}: {source}")]
    SafeTensors {
        /// The file.
        path: PathBuf,
        /// What the safetensors crate said.
        #[source]
        source: safetensors::SafeTensorError,
    },

    /// A configuration value is out of range or inconsistent with another.
    #[error("invalid config: {0}")]
    Config(String),

    /// A network reads an observation group the environment does not provide.
    #[error(
        "observation group `{group}` is read by the {network} but the env provides only [{available}]"
    )]
    MissingGroup {
        /// The group asked for.
        group: String,
        /// Which network asked (`actor`, `critic`).
        network: String,
        /// The groups the env has, comma-separated.
        available: String,
    },

    /// An observation group's width does not fit the network built for it.
    #[error("observation group `{group}`: {reason}")]
    GroupShape {
        /// The group.
        group: String,
        /// Why the width does not fit.
        reason: String,
    },

    /// A checkpoint does not match the network described by its own config (or by the caller).
    #[error("checkpoint {path}: {reason}")]
    CheckpointMismatch {
        /// The file that did not match.
        path: PathBuf,
        /// The tensor or field and what differs, e.g. "`actor.mlp.0.weight` has shape [64, 3], expected [64, 4]".
        reason: String,
    },

    /// A checkpoint (or weights about to be saved) holds NaN or infinite values.
    #[error("{path}: tensor `{name}` holds non-finite values (NaN or inf); refusing it")]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// The tensor.
        name: String,
    },
}

/// `Result` with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}

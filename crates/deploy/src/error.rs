//! Errors of the deployment crate: one line naming the file or the input at fault.

use std::path::PathBuf;

/// What went wrong.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A bundle file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A bundle's `deploy.json` is not valid.
    #[error("{path}: {reason}")]
    Bundle {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// The network could not be built or run.
    #[error(transparent)]
    Nn(#[from] dppo_nn::Error),
    /// An input of [`Controller::step`](crate::Controller::step) has the wrong size or is not
    /// finite.
    #[error("controller input: {0}")]
    Input(String),
}

impl From<candle_core::Error> for Error {
    fn from(e: candle_core::Error) -> Self {
        Error::Nn(e.into())
    }
}

/// `Result` with [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

//! What a run shows its user: scalar logs in the two forms users open — TensorBoard event files
//! ([`TensorBoardWriter`]) and a CSV with one row per iteration ([`CsvWriter`]) —, PNG charts
//! ([`plot`]) and GIF videos ([`video`]).
//!
//! Both append and flush after every record, so a killed run leaves readable logs up to its
//! last iteration, and a resumed run appends to them.
#![warn(missing_docs)]

mod csv;
pub mod plot;
mod tensorboard;
pub mod video;

pub use csv::CsvWriter;
pub use tensorboard::{TensorBoardWriter, read_scalars};

/// Errors of the log writers.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be written or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A file is not what it should be.
    #[error("{path}: {why}")]
    Corrupt {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong.
        why: String,
    },
}

/// Result alias of the crate.
pub type Result<T> = std::result::Result<T, Error>;

//! The crate's one error type.

use thiserror::Error;

/// Everything that can go wrong in this crate: only inputs can be wrong, since a valid
/// configuration always generates.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TerrainError {
    /// A configuration field holds a value the generator or curriculum cannot use.
    #[error("invalid terrain config: `{field}` {reason}")]
    InvalidConfig {
        /// Name of the offending field, as written in the config file.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// Heights handed to [`Heightfield::new`](crate::Heightfield::new) do not form a usable grid.
    #[error("invalid heightfield: {0}")]
    InvalidGrid(String),
}

/// Shorthand for results of this crate.
pub type Result<T, E = TerrainError> = std::result::Result<T, E>;

/// Builds an [`TerrainError::InvalidConfig`].
pub(crate) fn invalid(field: &'static str, reason: impl Into<String>) -> TerrainError {
    TerrainError::InvalidConfig {
        field,
        reason: reason.into(),
    }
}

//! Rollout storage and advantage estimation.

pub mod rollout;

pub use rollout::{GaeInput, RolloutStorage, StepFlags, gae};

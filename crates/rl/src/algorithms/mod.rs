//! Learning algorithms: each owns its loss, its optimiser and its update loop.

pub mod ppo;

pub use ppo::{LrSchedule, PolicyMirror, Ppo, PpoConfig, UpdateStats};

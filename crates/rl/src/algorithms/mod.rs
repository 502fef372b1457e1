//! Learning algorithms: each owns its loss, its optimiser and its update loop.

pub mod distillation;
pub mod ppo;
pub mod shards;

pub use distillation::{LossWeights, StudentConfig, StudentMethod, distillation_loss};
pub use ppo::{LrSchedule, PolicyMirror, Ppo, PpoConfig, UpdateStats};

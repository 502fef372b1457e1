//! Optimisers whose state is saved with the checkpoint.

pub mod adam;

pub use adam::{Adam, AdamConfig, clip_coefficient, global_grad_norm};

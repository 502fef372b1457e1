//! `dppo-nn`: the networks of dppo and what they are made of — the fused CPU [`kernels`] over
//! `gemm`, the [`modules`] (layers, scan and history encoders, the actor-critic, the observation
//! normaliser), the optimiser with saveable state ([`optim`]) and the safetensors weight format
//! ([`weights`]).
//!
//! It holds no RL algorithm and knows no env beyond the observation-group layout of
//! [`EnvSpec`](dppo_vecenv::EnvSpec): training (`dppo-rl`), policy export and the robot-side
//! controller all build on it, and none of them needs MuJoCo for it.
#![warn(missing_docs)]

pub mod error;
mod indexed_rows;
pub mod kernels;
pub mod memory;
pub mod modules;
pub mod optim;
pub mod util;
pub mod weights;

pub use error::{Error, Result};
pub use indexed_rows::IndexedRows;
pub use modules::{ActorCritic, ActorCriticConfig, NetworkConfig};

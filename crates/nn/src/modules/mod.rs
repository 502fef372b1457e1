//! Neural-network modules: layers, encoders, the actor-critic and the observation normaliser.
//!
//! Everything is candle on the CPU in f32 (f64 in the gradient tests). Parameters live in one
//! ordered [`ParamStore`] per actor-critic so that initialisation, optimisation and checkpoints
//! all see them in the same order under the same names.

pub mod actor_critic;
pub mod encoders;
pub mod group_batch;
pub mod inference;
pub mod layers;
pub mod normalizer;
pub mod params;
pub mod testing;

pub use actor_critic::{
    ActorCritic, ActorCriticConfig, Network, NetworkConfig, gaussian_entropy, gaussian_log_prob,
    gaussian_log_prob_masked, gaussian_log_prob_row,
};
pub use encoders::{
    ConvLayerConfig, HistoryEncoder, HistoryEncoderConfig, ScanEncoder, ScanEncoderConfig,
};
pub use group_batch::GroupBatch;
pub use inference::Inference;
pub use layers::{Activation, Conv1d, Linear, Mlp};
pub use normalizer::{NormalizerConfig, NormalizerState, ObsNormalizer, RunningMeanStd};
pub use params::ParamStore;

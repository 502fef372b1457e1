//! `dppo-rl`: the learning side of dppo — networks, observation normalisation, rollout storage
//! and GAE, PPO, an optimiser whose state is saved, checkpoints, an on-policy runner and small
//! built-in tasks.
//!
//! The crate knows nothing of MuJoCo: it is handed a [`VecEnv`](dppo_vecenv::VecEnv) and reads
//! the observation groups its config names. The layout follows rsl_rl, one concept per file
//! named after the algorithm's nouns: [`modules`] (layers, encoders, actor-critic, normaliser),
//! [`storage`] (rollout buffer, GAE), [`algorithms`] (PPO), [`optim`] (Adam),
//! [`runner`] (collect + update), [`checkpoint`], [`tasks`] and [`config`]; [`bench`] times
//! learning on the paper's networks and [`kernels`] holds the fused CPU ops the layers run on.
//!
//! ```no_run
//! dppo_rl::memory::keep_freed_memory();
//! use dppo_rl::{OnPolicyRunner, tasks::{Pendulum, pendulum}};
//! use dppo_vecenv::VecEnv;
//! let mut env = Pendulum::new(pendulum::PPO_NUM_ENVS, 0);
//! let mut runner = OnPolicyRunner::new(env.spec(), pendulum::ppo_config(0)).unwrap();
//! runner.learn(&mut env, 10, |s| println!("{} {:.1}", s.iteration, s.mean_return)).unwrap();
//! runner.save_checkpoint("runs/pendulum/model_10").unwrap();
//! ```
#![warn(missing_docs)]

pub mod algorithms;
pub mod bench;
pub mod checkpoint;
pub mod config;
pub mod error;
pub mod kernels;
pub mod memory;
pub mod modules;
pub mod optim;
pub mod runner;
pub mod storage;
pub mod tasks;
mod util;

pub use algorithms::{Ppo, PpoConfig, UpdateStats};
pub use config::TrainConfig;
pub use error::{Error, Result};
pub use modules::{ActorCritic, ActorCriticConfig, NetworkConfig};
pub use runner::{EvalStats, IterationStats, OnPolicyRunner};

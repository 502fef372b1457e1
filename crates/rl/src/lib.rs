//! `dppo-rl`: the training side of dppo — rollout storage and GAE, PPO, the on-policy runner,
//! checkpoints that resume bit for bit, and small built-in tasks. The networks, the optimiser
//! and the weight format it trains with are `dppo-nn`'s.
//!
//! The crate knows nothing of MuJoCo: it is handed a [`VecEnv`](dppo_vecenv::VecEnv) and reads
//! the observation groups its config names. The layout follows rsl_rl, one concept per file
//! named after the algorithm's nouns: [`storage`] (rollout buffer, GAE), [`algorithms`] (PPO),
//! [`runner`] (collect + update), [`checkpoint`], [`tasks`] and [`config`]; [`bench`](mod@bench) times
//! learning on the paper's networks.
//!
//! ```no_run
//! dppo_nn::memory::keep_freed_memory();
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
pub mod collective;
pub mod config;
pub mod error;
pub mod runner;
pub mod storage;
pub mod tasks;
pub mod teacher;

pub use algorithms::{Ppo, PpoConfig, StudentConfig, StudentMethod, UpdateStats};
pub use config::TrainConfig;
pub use error::{Error, Result};
pub use runner::{EvalStats, IterationHooks, IterationStats, OnPolicyRunner};
pub use teacher::Teacher;

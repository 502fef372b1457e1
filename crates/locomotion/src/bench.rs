//! The reference point for env speed: bare `mj_step` on the same model, envs and threads.

use std::time::Instant;

use rayon::prelude::*;

use crate::env::{Data, LocomotionEnv};

/// Copies of every env's current `MjData`, to be stepped bare with their controls held.
pub struct RawPhysics {
    datas: Vec<Data>,
    decimation: usize,
}

impl RawPhysics {
    /// Snapshots the env's data.
    pub fn new(env: &LocomotionEnv) -> Self {
        Self { datas: env.envs().iter().map(|e| e.data().clone()).collect(), decimation: env.world().cfg.decimation }
    }

    /// Physics steps per second of bare `mj_step`, stepped in parallel on the current rayon pool
    /// (one parallel pass per `decimation` steps, as the env does) for about `seconds`.
    pub fn steps_per_s(&mut self, seconds: f64) -> f64 {
        let chunk = self.decimation;
        let start = Instant::now();
        let mut steps = 0u64;
        while start.elapsed().as_secs_f64() < seconds {
            self.datas.par_iter_mut().for_each(|d| {
                for _ in 0..chunk {
                    d.step();
                }
            });
            steps += (self.datas.len() * chunk) as u64;
        }
        steps as f64 / start.elapsed().as_secs_f64()
    }
}

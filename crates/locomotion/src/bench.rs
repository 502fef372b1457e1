//! The reference point for env speed: bare `mj_step` on the same model, envs and threads.

use std::time::Instant;

use rayon::prelude::*;

use crate::env::LocomotionEnv;

/// Physics steps per second of bare `mj_step` over copies of every env's current `MjData`, with
/// their controls held, stepped in parallel on the current rayon pool for about `seconds`.
pub fn raw_physics_steps_per_s(env: &LocomotionEnv, seconds: f64) -> f64 {
    let mut datas: Vec<_> = env.envs().iter().map(|e| e.data().clone()).collect();
    let chunk = env.world().cfg.decimation;
    let start = Instant::now();
    let mut steps = 0u64;
    while start.elapsed().as_secs_f64() < seconds {
        datas.par_iter_mut().for_each(|d| {
            for _ in 0..chunk {
                d.step();
            }
        });
        steps += (datas.len() * chunk) as u64;
    }
    steps as f64 / start.elapsed().as_secs_f64()
}

//! The reference point for env speed: bare `mj_step` on the same model, envs and threads.

use std::time::Instant;

use rayon::prelude::*;

use crate::env::{Data, LocomotionEnv};
use crate::robot::Drive;

/// Copies of every env's current `MjData`, to be stepped bare with their controls held.
pub struct RawPhysics {
    datas: Vec<Data>,
    decimation: usize,
}

impl RawPhysics {
    /// Snapshots the env's data. Position actuators are set to track the default pose (what the
    /// env does under zero actions), so the bare robots stand as the env's do; a motor's torque
    /// is held as it was.
    pub fn new(env: &LocomotionEnv) -> Self {
        let index = &env.world().index;
        let datas = env
            .envs()
            .iter()
            .map(|e| {
                let mut d = e.data().clone();
                for j in index.joints.iter().chain(&index.held) {
                    if let Drive::Position { actuator } = j.drive {
                        d.ctrl_mut()[actuator] = j.default;
                    }
                }
                d
            })
            .collect();
        Self {
            datas,
            decimation: env.world().cfg.decimation,
        }
    }

    /// One parallel pass of `decimation` bare `mj_step`s over every copy (what one env step
    /// does, without the env); returns the physics steps taken.
    pub fn pass(&mut self) -> u64 {
        let chunk = self.decimation;
        self.datas.par_iter_mut().for_each(|d| {
            for _ in 0..chunk {
                d.step();
            }
        });
        (self.datas.len() * chunk) as u64
    }

    /// Physics steps per second of bare `mj_step` over about `seconds`.
    pub fn steps_per_s(&mut self, seconds: f64) -> f64 {
        let start = Instant::now();
        let mut steps = 0u64;
        while start.elapsed().as_secs_f64() < seconds {
            steps += self.pass();
        }
        steps as f64 / start.elapsed().as_secs_f64()
    }
}

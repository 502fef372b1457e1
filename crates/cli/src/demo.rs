//! `dppo demo`: the teacher env with every observation and reward on, driven by a zero action
//! (the PD default pose), reported once per simulated second. A quick look that the world, the
//! robot and the curriculum work before training.

use std::time::Instant;

use anyhow::Result;
use dppo_vecenv::VecEnv;

use crate::{CommonArgs, runtime};

pub fn run(common: &CommonArgs, envs: usize, seconds: f64) -> Result<()> {
    runtime::check_mujoco()?;
    let threads = runtime::init_threads(common.threads)?;
    let mut cfg = common.config()?;
    cfg.env.num_envs = envs;
    let robot = runtime::robot(common)?;
    let t0 = Instant::now();
    let mut env = runtime::env(&cfg, &robot)?;
    let spec = env.spec().clone();
    println!(
        "demo: {} envs, {} threads, {} actions, obs {}, built in {:.2} s",
        spec.num_envs,
        threads,
        spec.action_dim,
        spec.obs_groups
            .iter()
            .map(|g| format!("{}={}", g.name, g.dim))
            .collect::<Vec<_>>()
            .join(" "),
        t0.elapsed().as_secs_f64()
    );
    env.reset();
    let actions = vec![0.0f32; spec.num_envs * spec.action_dim];
    let per_second = (1.0 / spec.step_dt).round() as usize;
    let total = (seconds / spec.step_dt).round() as usize;
    let (mut reward_sum, mut episodes, mut steps) = (0.0f64, 0usize, 0usize);
    let t = Instant::now();
    for k in 1..=total {
        let out = env.step(&actions);
        reward_sum += out.rewards.iter().map(|&r| r as f64).sum::<f64>();
        episodes += out.episodes.len();
        steps += spec.num_envs;
        if k % per_second == 0 || k == total {
            let c = env.counters();
            println!(
                "t={:5.1}s  env steps/s {:8.0}  mean reward/step {:+.4}  episodes {:4}  falls {:4}  time-outs {:4}  unstable {}  terrain level {:.2}",
                k as f64 * spec.step_dt,
                steps as f64 / t.elapsed().as_secs_f64(),
                reward_sum / steps as f64,
                episodes,
                c.terminations,
                c.time_outs,
                c.unstable_resets,
                env.curriculum().mean_level(),
            );
        }
    }
    Ok(())
}

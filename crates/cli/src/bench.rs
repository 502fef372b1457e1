//! `dppo bench …`: speed measurements printed as one JSON object (`--json`) or a short table.
//! Benchmarks, not timed tests, hold the project's speed targets.

use std::time::Instant;

use anyhow::Result;
use clap::Args;
use dppo_locomotion::{bench::raw_physics_steps_per_s, LocomotionEnv};
use dppo_vecenv::VecEnv;
use serde_json::json;

use crate::{runtime, CommonArgs};

/// Options of `dppo bench env`.
#[derive(Args)]
pub struct EnvBenchArgs {
    #[command(flatten)]
    common: CommonArgs,
    /// Number of envs.
    #[arg(long, default_value_t = 256)]
    envs: usize,
    /// Seconds of wall time per measurement.
    #[arg(long, default_value_t = 5.0)]
    seconds: f64,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// Steps the env with zero actions (PD to the default pose, every observation and reward on),
/// then bare `mj_step` on copies of the same data, both on the same pool.
pub fn env(args: &EnvBenchArgs) -> Result<()> {
    runtime::check_mujoco()?;
    let threads = runtime::init_threads(args.common.threads)?;
    let mut cfg = args.common.config()?;
    cfg.env.num_envs = args.envs;
    let robot = runtime::robot(&args.common)?;
    let mut env = LocomotionEnv::new(cfg.env.clone(), &cfg.terrain, &cfg.curriculum, &robot, cfg.seed)?;
    let spec = env.spec().clone();
    env.reset();
    let actions = vec![0.0f32; spec.num_envs * spec.action_dim];
    // Warm up (first contacts, page faults), then measure.
    for _ in 0..10 {
        env.step(&actions);
    }
    let start = Instant::now();
    let mut steps = 0u64;
    while start.elapsed().as_secs_f64() < args.seconds {
        env.step(&actions);
        steps += spec.num_envs as u64;
    }
    let env_steps_per_s = steps as f64 / start.elapsed().as_secs_f64();
    let physics_steps_per_s = env_steps_per_s * cfg.env.decimation as f64;
    let raw = raw_physics_steps_per_s(&env, args.seconds);
    let report = json!({
        "bench": "env",
        "envs": spec.num_envs,
        "threads": threads,
        "seconds": args.seconds,
        "decimation": cfg.env.decimation,
        "env_steps_per_s": env_steps_per_s,
        "physics_steps_per_s": physics_steps_per_s,
        "raw_physics_steps_per_s": raw,
        "ratio": physics_steps_per_s / raw,
        "unstable_resets": env.counters().unstable_resets,
        "peak_rss_mb": runtime::peak_rss_mb(),
    });
    if args.json {
        println!("{report}");
    } else {
        println!(
            "env: {:.0} env steps/s = {:.0} physics steps/s; bare mj_step {:.0}/s; ratio {:.3}; peak RSS {:.0} MB",
            env_steps_per_s,
            physics_steps_per_s,
            raw,
            physics_steps_per_s / raw,
            runtime::peak_rss_mb().unwrap_or(f64::NAN)
        );
    }
    Ok(())
}

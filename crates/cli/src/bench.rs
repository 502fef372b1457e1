//! `dppo bench …`: speed measurements printed as one JSON object (`--json`) or a short table.
//! Benchmarks, not timed tests, hold the project's speed targets.

use std::time::Instant;

use anyhow::Result;
use clap::Args;
use dppo_locomotion::{bench::RawPhysics, LocomotionEnv};
use dppo_rl::OnPolicyRunner;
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
    /// Seconds of wall time in all, split over the rounds and between env and bare physics.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Alternating env / bare-physics rounds; medians are reported, so load that comes and goes
    /// on a shared machine hits both sides alike.
    #[arg(long, default_value_t = 5)]
    rounds: usize,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// Steps the env with zero actions (PD to the default pose, every observation and reward on),
/// and bare `mj_step` on copies of the same data, on the same pool, in alternating windows.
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
    // Warm up (first contacts, page faults), then alternate env and bare-physics windows.
    for _ in 0..10 {
        env.step(&actions);
    }
    let mut raw = RawPhysics::new(&env);
    let window = args.seconds / (2 * args.rounds.max(1)) as f64;
    let (mut env_rates, mut raw_rates, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..args.rounds.max(1) {
        let start = Instant::now();
        let mut steps = 0u64;
        while start.elapsed().as_secs_f64() < window {
            env.step(&actions);
            steps += spec.num_envs as u64;
        }
        let env_rate = steps as f64 / start.elapsed().as_secs_f64();
        let raw_rate = raw.steps_per_s(window);
        ratios.push(env_rate * cfg.env.decimation as f64 / raw_rate);
        env_rates.push(env_rate);
        raw_rates.push(raw_rate);
    }
    let env_steps_per_s = median(&env_rates);
    let physics_steps_per_s = env_steps_per_s * cfg.env.decimation as f64;
    let raw = median(&raw_rates);
    let ratio = median(&ratios);
    let report = json!({
        "bench": "env",
        "envs": spec.num_envs,
        "threads": threads,
        "seconds": args.seconds,
        "decimation": cfg.env.decimation,
        "env_steps_per_s": env_steps_per_s,
        "physics_steps_per_s": physics_steps_per_s,
        "raw_physics_steps_per_s": raw,
        "ratio": ratio,
        "rounds": args.rounds.max(1),
        "ratio_per_round": ratios,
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
            ratio,
            runtime::peak_rss_mb().unwrap_or(f64::NAN)
        );
    }
    Ok(())
}

/// Median of a non-empty sample.
pub fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let n = s.len();
    if n % 2 == 1 { s[n / 2] } else { 0.5 * (s[n / 2 - 1] + s[n / 2]) }
}

/// Options of `dppo bench iteration`.
#[derive(Args)]
pub struct IterationBenchArgs {
    #[command(flatten)]
    common: CommonArgs,
    /// Number of envs.
    #[arg(long, default_value_t = 1024)]
    envs: usize,
    /// Measured iterations (after one warm-up iteration); medians are reported.
    #[arg(long, default_value_t = 3)]
    iterations: usize,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// One full PPO iteration on the locomotion env: collect `envs × steps_per_env`, then update.
pub fn iteration(args: &IterationBenchArgs) -> Result<()> {
    runtime::check_mujoco()?;
    dppo_rl::memory::keep_freed_memory();
    let threads = runtime::init_threads(args.common.threads)?;
    let mut cfg = args.common.config()?;
    cfg.env.num_envs = args.envs;
    cfg.train.seed = cfg.seed;
    let robot = runtime::robot(&args.common)?;
    let mut env = LocomotionEnv::new(cfg.env.clone(), &cfg.terrain, &cfg.curriculum, &robot, cfg.seed)?;
    let mut runner = OnPolicyRunner::new(env.spec(), cfg.train.clone())?;
    let (mut collect, mut update, mut total) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..=args.iterations.max(1) {
        let t = Instant::now();
        let c = runner.collect(&mut env)?;
        let u = Instant::now();
        runner.update()?;
        if i > 0 {
            collect.push(c.seconds);
            update.push(u.elapsed().as_secs_f64());
            total.push(t.elapsed().as_secs_f64());
        }
    }
    let steps = (args.envs * cfg.train.num_steps_per_env) as f64;
    let report = json!({
        "bench": "iteration",
        "envs": args.envs,
        "steps_per_env": cfg.train.num_steps_per_env,
        "threads": threads,
        "iterations": total.len(),
        "collect_s": median(&collect),
        "update_s": median(&update),
        "iteration_s": median(&total),
        "env_steps_per_s": steps / median(&total),
        "collect_env_steps_per_s": steps / median(&collect),
        "peak_rss_mb": runtime::peak_rss_mb(),
    });
    if args.json {
        println!("{report}");
    } else {
        println!(
            "iteration: collect {:.2} s + update {:.2} s = {:.0} env steps/s overall",
            median(&collect),
            median(&update),
            steps / median(&total)
        );
    }
    Ok(())
}

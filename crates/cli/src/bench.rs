//! `dppo bench …`: speed measurements printed as one JSON object (`--json`) or a short table.
//! Benchmarks, not timed tests, hold the project's speed targets.

use std::time::Instant;

use anyhow::Result;
use clap::Args;
use dppo_locomotion::bench::RawPhysics;
use dppo_rl::OnPolicyRunner;
use dppo_vecenv::VecEnv;
use serde_json::json;

use crate::{CommonArgs, runtime};

/// Options of `dppo bench env`.
#[derive(Args)]
pub struct EnvBenchArgs {
    #[command(flatten)]
    common: CommonArgs,
    /// Number of envs.
    #[arg(long, default_value_t = 256)]
    envs: usize,
    /// Seconds of wall time in all (env and bare physics together), split over the rounds.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Rounds of interleaved env / bare-physics steps; medians over rounds are reported.
    #[arg(long, default_value_t = 5)]
    rounds: usize,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// Steps the env with zero actions (PD to the default pose, every observation and reward on),
/// and bare `mj_step` on copies of the same data, on the same pool, interleaved step by step.
pub fn env(args: &EnvBenchArgs) -> Result<()> {
    runtime::check_mujoco()?;
    let threads = runtime::init_threads(args.common.threads)?;
    let mut cfg = args.common.config()?;
    cfg.env.num_envs = args.envs;
    let robot = runtime::robot(&cfg)?;
    let mut env = runtime::env(&cfg, &robot)?;
    let spec = env.spec().clone();
    env.reset();
    let actions = vec![0.0f32; spec.num_envs * spec.action_dim];
    // Warm up (first contacts, page faults), then alternate env and bare-physics windows.
    for _ in 0..10 {
        env.step(&actions);
    }
    // Env steps and bare-physics passes alternate step by step, each timed on its own, so load
    // that comes and goes on a shared machine hits both sides alike; each round gives a ratio.
    let window = args.seconds / args.rounds.max(1) as f64;
    let (mut env_rates, mut raw_rates, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..args.rounds.max(1) {
        // Bare copies start each round from the env's current states, so both sides simulate
        // the same situations (standing, fallen, pushed) throughout.
        let mut raw = RawPhysics::new(&env);
        let round = Instant::now();
        let (mut env_t, mut raw_t, mut env_steps, mut raw_steps) = (0.0, 0.0, 0u64, 0u64);
        while round.elapsed().as_secs_f64() < window {
            let t = Instant::now();
            env.step(&actions);
            env_t += t.elapsed().as_secs_f64();
            env_steps += spec.num_envs as u64;
            let t = Instant::now();
            raw_steps += raw.pass();
            raw_t += t.elapsed().as_secs_f64();
        }
        let env_rate = env_steps as f64 / env_t;
        let raw_rate = raw_steps as f64 / raw_t;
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
    if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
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
    /// Benchmark a stage-2 student of this method instead of a teacher: the student's network
    /// on `scan`, and with `dppo`/`distill` the teacher's labels every step.
    #[arg(long, value_enum, value_name = "METHOD")]
    student: Option<crate::student::MethodArg>,
    /// The student's teacher (with `--student`; default: the built-in `teacher`).
    #[arg(long, value_name = "CHECKPOINT", requires = "student")]
    teacher: Option<std::path::PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// One full PPO iteration on the locomotion env: collect `envs × steps_per_env`, then update.
pub fn iteration(args: &IterationBenchArgs) -> Result<()> {
    runtime::check_mujoco()?;
    dppo_nn::memory::keep_freed_memory();
    let threads = runtime::init_threads(args.common.threads)?;
    let mut cfg = args.common.config()?;
    cfg.env.num_envs = args.envs;
    cfg.train.seed = cfg.seed;
    if let Some(method) = args.student {
        crate::student::configure(&mut cfg, method.into(), args.teacher.as_deref())?;
    }
    let robot = runtime::robot(&cfg)?;
    let mut env = runtime::env(&cfg, &robot)?;
    let mut runner = OnPolicyRunner::new(env.spec(), cfg.train.clone())?;
    crate::student::attach_teacher(&mut runner, env.spec(), true)?;
    let (mut collect, mut update, mut total) = (Vec::new(), Vec::new(), Vec::new());
    let mut env_step = Vec::new();
    for i in 0..=args.iterations.max(1) {
        let t = Instant::now();
        let c = runner.collect(&mut env)?;
        let u = Instant::now();
        runner.update()?;
        if i > 0 {
            collect.push(c.seconds);
            env_step.push(c.env_seconds);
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
        "student": cfg.train.student.as_ref().map(|s| s.method.name()),
        "scan_source": serde_json::to_value(cfg.env.perception.source)?,
        "iterations": total.len(),
        "collect_s": median(&collect),
        "collect_env_step_s": median(&env_step),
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

/// Options of `dppo bench learn`.
#[derive(Args)]
pub struct LearnBenchArgs {
    /// Timed PPO updates (after one warm-up); the median is reported.
    #[arg(long, default_value_t = 3)]
    updates: usize,
    /// Timed inference passes (after one warm-up); the median is reported.
    #[arg(long, default_value_t = 10)]
    inferences: usize,
    /// Worker threads (default: RAYON_NUM_THREADS, else all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// The paper's actor and critic on the locomotion layout: one full PPO update of 1024 × 24
/// transitions (5 epochs × 4 minibatches) and actor inference at batch 4096.
pub fn learn(args: &LearnBenchArgs) -> Result<()> {
    dppo_nn::memory::keep_freed_memory();
    runtime::init_threads(args.threads)?;
    let cfg = dppo_rl::bench::LearnBenchConfig {
        update_runs: args.updates.max(1),
        inference_runs: args.inferences.max(1),
        ..Default::default()
    };
    let r = dppo_rl::bench::learn_benchmark(&cfg)?;
    if args.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!(
            "learn: update {:.0} samples/s ({:.1} GFLOP/s, {:.0} % of gemm), inference {:.0} samples/s ({:.1} GFLOP/s, {:.0} % of gemm); gemm alone {:.1} GFLOP/s ({} threads, {} parameters)",
            r.update_samples_per_s,
            r.update_gflop_per_s,
            100.0 * r.update_to_gemm,
            r.inference_samples_per_s,
            r.inference_gflop_per_s,
            100.0 * r.inference_to_gemm,
            r.gemm_gflop_per_s,
            r.threads,
            r.parameters
        );
    }
    Ok(())
}

/// Options of `dppo bench perception`.
#[derive(Args)]
pub struct PerceptionBenchArgs {
    /// Points per fused frame.
    #[arg(long, default_value_t = 200_000)]
    points: usize,
    /// Timed frames; the median rate is reported.
    #[arg(long, default_value_t = 20)]
    rounds: usize,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// Elevation-map fusion rate on the calling thread (`map_points_per_s`; target ≥ 5 million)
/// and the time of one depth frame of the default camera on the default robot standing on the
/// default terrain (`depth_frame_ms`, median over `--rounds`, self-occlusion filter on).
pub fn perception(args: &PerceptionBenchArgs) -> Result<()> {
    if args.points == 0 || args.rounds == 0 {
        anyhow::bail!("--points and --rounds must be ≥ 1");
    }
    runtime::check_mujoco()?;
    let r = dppo_perception::bench::map_benchmark(args.points, args.rounds, 0);
    let mut cfg = crate::config::Config::default();
    cfg.env.num_envs = 1;
    let robot = dppo_locomotion::RobotDescription::default_humanoid();
    let mut env = runtime::env(&cfg, &robot)?;
    env.reset();
    let index = env.world().index.clone();
    let model = env.envs()[0].data().model().clone();
    let mut cam = dppo_locomotion::depth::DepthCamera::new(
        dppo_perception::DepthCameraConfig::default(),
        &model,
        &index,
        0,
    )
    .map_err(anyhow::Error::msg)?;
    let field = env.world().terrain.field().clone();
    let data = env.envs_mut()[0].data_mut();
    let mut times = Vec::with_capacity(args.rounds);
    let mut points = 0;
    for round in 0..=args.rounds {
        let t0 = Instant::now();
        let frame = cam.capture(data, &field, true);
        if round > 0 {
            times.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        points = frame.points.len();
    }
    times.sort_by(f64::total_cmp);
    let depth_frame_ms = times[times.len() / 2];
    let c = cam.config();
    if args.json {
        println!(
            "{}",
            json!({
                "map_points_per_s": r.map_points_per_s,
                "map_points_per_round": r.points_per_round,
                "map_cells_per_side": r.cells_per_side,
                "depth_frame_ms": depth_frame_ms,
                "depth_pixels": c.width * c.height,
                "depth_points_kept": points,
                "rounds": args.rounds,
            })
        );
    } else {
        println!(
            "perception: elevation map fuses {:.2} M points/s on one core ({} points × {} frames, {}² cells); one {}×{} depth frame takes {:.3} ms ({} points kept)",
            r.map_points_per_s / 1e6,
            r.points_per_round,
            r.rounds,
            r.cells_per_side,
            c.width,
            c.height,
            depth_frame_ms,
            points
        );
    }
    Ok(())
}

/// Options of `dppo bench deploy`.
#[derive(Args)]
pub struct DeployBenchArgs {
    /// A checkpoint to run (a path, or `teacher` / `teacher-robust` / `student`: the built-in
    /// ones; default: the paper's networks, freshly initialised).
    #[arg(long)]
    checkpoint: Option<std::path::PathBuf>,
    /// Timed controller steps.
    #[arg(long, default_value_t = 1000)]
    steps: usize,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// Latency of one step of `dppo-deploy`'s controller on the calling thread (one core): the
/// observation writers, the map update with one depth frame (every step, the worst case; the
/// default camera sends one every second step) and the actor's forward pass. The frame is the
/// default camera's worth of points (64 × 48) on flat ground ahead of a robot standing at the
/// default pose. `p50_ms`, `p99_ms` over `--steps` after 50 untimed steps (target p99 ≤ 2 ms).
pub fn deploy(args: &DeployBenchArgs) -> Result<()> {
    use rand::{Rng, SeedableRng};
    if args.steps == 0 {
        anyhow::bail!("--steps must be ≥ 1");
    }
    runtime::init_threads(Some(1))?;
    dppo_nn::memory::keep_freed_memory();
    let robot = dppo_locomotion::RobotDescription::default_humanoid();
    let (cfg, runner, source) = match &args.checkpoint {
        Some(p) => {
            runtime::check_mujoco()?;
            let stem = crate::policy::resolve_checkpoint(p)?;
            let cfg = crate::policy::run_config(&crate::CommonArgs::default(), &stem)?;
            let runner = crate::policy::load_policy(&cfg, &robot, &stem)?;
            (cfg, runner, stem.display().to_string())
        }
        None => {
            runtime::check_mujoco()?;
            let cfg = crate::config::Config::default();
            let mut one = cfg.clone();
            one.env.num_envs = 1;
            let spec = runtime::env(&one, &robot)?.spec().clone();
            let runner = dppo_rl::OnPolicyRunner::new(&spec, cfg.train.clone())?;
            (cfg, runner, "the paper's networks, untrained".to_string())
        }
    };
    let stem = std::path::Path::new(&source);
    let bundle = crate::deploy::bundle(&cfg, &robot, &runner, stem)?;
    let d = bundle.deploy().clone();
    let mut controller = dppo_deploy::Controller::new(bundle)?;
    let n = d.q_default.len();
    let qd = vec![0.0; n];
    let cam = &cfg.env.perception.camera;
    let points_per_frame = cam.width * cam.height;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut times = Vec::with_capacity(args.steps);
    for step in 0..args.steps + 50 {
        let x = 0.01 * step as f64;
        let points: Vec<[f32; 3]> = (0..points_per_frame)
            .map(|_| {
                [
                    (x + rng.random_range(0.2..2.0)) as f32,
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-0.01..0.01),
                ]
            })
            .collect();
        let state = dppo_deploy::RobotState {
            q: &d.q_default,
            qd: &qd,
            orientation: [1.0, 0.0, 0.0, 0.0],
            ang_vel: [0.0; 3],
            position: [x, 0.0, d.nominal_base_height],
            lin_vel: [0.5, 0.0, 0.0],
        };
        let frame = dppo_deploy::DepthFrame {
            points: &points,
            sensor: [(x + 0.12) as f32, 0.0, (d.nominal_base_height + 0.5) as f32],
        };
        let t0 = Instant::now();
        controller.step(&state, [0.5, 0.0, 0.0], Some(frame))?;
        if step >= 50 {
            times.push(t0.elapsed().as_secs_f64() * 1e3);
        }
    }
    times.sort_by(f64::total_cmp);
    let pct = |p: f64| times[((times.len() - 1) as f64 * p).round() as usize];
    let (p50, p99) = (pct(0.5), pct(0.99));
    if args.json {
        println!(
            "{}",
            json!({
                "p50_ms": p50,
                "p99_ms": p99,
                "max_ms": times[times.len() - 1],
                "steps": args.steps,
                "points_per_frame": points_per_frame,
                "policy": source,
            })
        );
    } else {
        println!(
            "deploy: one controller step (observations, map update with a {points_per_frame}-point frame, actor) takes p50 {p50:.3} ms, p99 {p99:.3} ms on one core ({} steps; {source})",
            args.steps
        );
    }
    Ok(())
}

/// Options of `dppo bench ranks`.
#[derive(Args)]
pub struct RanksBenchArgs {
    #[command(flatten)]
    common: CommonArgs,
    /// The policy that walks (its run's config is the env's, as `dppo eval`).
    #[arg(long, default_value = "teacher")]
    checkpoint: std::path::PathBuf,
    /// Envs of the whole run, split over the ranks.
    #[arg(long, default_value_t = 1024)]
    envs: usize,
    /// Rank counts to measure (each must divide `--envs`).
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8,16")]
    ranks: Vec<usize>,
    /// Rollouts of `train.num_steps_per_env` steps per rank count, after one warm-up rollout.
    #[arg(long, default_value_t = 2)]
    rollouts: usize,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// What a data-parallel run's ranks would spend per rollout, measured on one machine: for each
/// rank count N, the run's envs split into N shards seeded as the ranks' are, every shard
/// stepped in turn with the policy (its inference and the env's step, on `--threads`, as one
/// machine would), each step timed per shard. The ranks meet at every step (the normaliser's
/// sums), so a rollout lasts the sum over steps of the slowest shard's step; the imbalance is
/// that sum less the mean shard's. One shard's PPO update is timed too.
pub fn ranks(args: &RanksBenchArgs) -> Result<()> {
    runtime::check_mujoco()?;
    dppo_nn::memory::keep_freed_memory();
    let threads = runtime::init_threads(args.common.threads)?;
    let stem = crate::policy::resolve_checkpoint(&args.checkpoint)?;
    let cfg = crate::policy::run_config(&args.common, &stem)?;
    let robot = runtime::robot(&cfg)?;
    let policy = crate::policy::load_policy(&cfg, &robot, &stem)?;
    let steps = cfg.train.num_steps_per_env;
    let mut rows = Vec::new();
    for &n in &args.ranks {
        if n == 0 || !args.envs.is_multiple_of(n) {
            anyhow::bail!("--ranks {n}: does not divide --envs {}", args.envs);
        }
        let mut shards = Vec::new();
        for rank in 0..n {
            let mut c = cfg.clone();
            c.env.num_envs = args.envs / n;
            c.seed = crate::ranks::env_seed(cfg.seed, rank);
            let mut env = runtime::env(&c, &robot)?;
            env.set_stagger_first_episodes(true);
            env.reset();
            shards.push(env);
        }
        let spec = shards[0].spec().clone();
        let mut actions = vec![0.0f32; spec.num_envs * spec.action_dim];
        let (mut slowest, mut mean) = (Vec::new(), Vec::new());
        for rollout in 0..=args.rollouts.max(1) {
            let (mut max_sum, mut mean_sum) = (0.0, 0.0);
            for _ in 0..steps {
                let mut times = Vec::with_capacity(n);
                for env in &mut shards {
                    let t = Instant::now();
                    policy.act_deterministic(env.observations(), &mut actions)?;
                    env.step(&actions);
                    times.push(t.elapsed().as_secs_f64());
                }
                max_sum += times.iter().copied().fold(0.0, f64::max);
                mean_sum += times.iter().sum::<f64>() / n as f64;
            }
            if rollout > 0 {
                slowest.push(max_sum);
                mean.push(mean_sum);
            }
        }
        // One rank's update over its share of the rollout.
        let mut learner = OnPolicyRunner::new(&spec, cfg.train.clone())?;
        learner.collect(&mut shards[0])?;
        let t = Instant::now();
        learner.update()?;
        let update_s = t.elapsed().as_secs_f64();
        let (s, m) = (median(&slowest), median(&mean));
        rows.push(json!({
            "ranks": n,
            "envs_per_rank": args.envs / n,
            "rollout_s": s,
            "mean_shard_rollout_s": m,
            "imbalance_s": s - m,
            "update_s": update_s,
        }));
    }
    let report = json!({
        "bench": "ranks",
        "envs": args.envs,
        "steps_per_env": steps,
        "threads": threads,
        "rollouts": args.rollouts.max(1),
        "rows": rows,
    });
    if args.json {
        println!("{report}");
    } else {
        for r in report["rows"].as_array().expect("rows") {
            println!(
                "{:>3} ranks × {:>4} envs: rollout {:.2} s (mean shard {:.2} s, imbalance {:.2} s), update {:.2} s",
                r["ranks"],
                r["envs_per_rank"],
                r["rollout_s"].as_f64().unwrap_or(f64::NAN),
                r["mean_shard_rollout_s"].as_f64().unwrap_or(f64::NAN),
                r["imbalance_s"].as_f64().unwrap_or(f64::NAN),
                r["update_s"].as_f64().unwrap_or(f64::NAN)
            );
        }
    }
    Ok(())
}

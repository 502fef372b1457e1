//! Process-level set-up shared by the commands: MuJoCo check, thread pool, robot loading, errors.

use anyhow::{Context, Result, bail};
use dppo_locomotion::{LocomotionEnv, RobotDescription};

/// Fails with a one-line hint unless the loaded libmujoco is the version dppo was built for, and
/// routes MuJoCo's messages: warnings are dropped (the env detects instability from MuJoCo's
/// warning counters and resets the env), an error is printed on one line before MuJoCo exits.
pub fn check_mujoco() -> Result<()> {
    // SAFETY: called first thing in every command, before any thread uses MuJoCo.
    unsafe { mujoco_rs::logging::set_log_handler(mujoco_message) };
    // SAFETY: a pure query of the loaded library.
    let v = unsafe { mujoco_rs::mujoco_c::mj_version() };
    // Encoded as major·10⁶ + minor·10³ + patch; the bindings were generated for 3.17.0.
    if v != mujoco_rs::mujoco_c::mjVERSION_HEADER as i32 {
        bail!(
            "libmujoco.so is MuJoCo {}.{}.{}, dppo needs 3.17.0: run scripts/setup",
            v / 1_000_000,
            v / 1000 % 1000,
            v % 1000
        );
    }
    Ok(())
}

/// Sizes rayon's global pool: `--threads`, else `RAYON_NUM_THREADS`, else all cores.
pub fn init_threads(threads: Option<usize>) -> Result<usize> {
    let mut b = rayon::ThreadPoolBuilder::new();
    if let Some(t) = threads {
        if t == 0 {
            bail!("--threads must be ≥ 1");
        }
        // SAFETY: set before any thread of this process is started.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", t.to_string()) };
        b = b.num_threads(t);
    }
    // candle runs its element-wise ops on a pool of its own, whose workers spin at a barrier.
    // The PPO update runs one shard of each minibatch per thread (dppo_rl::algorithms::shards)
    // and candle's spare worker would compete with them for the cores: with none, each shard
    // runs its element-wise ops inline (the update 1.22-1.27x faster at two threads,
    // docs/BENCHMARKS.md). Without this a `--threads 1` run also kept a second core busy.
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        // SAFETY: as above.
        unsafe { std::env::set_var("CANDLE_NUM_THREADS", "1") };
    }
    b.build_global().context("cannot start the thread pool")?;
    Ok(rayon::current_num_threads())
}

/// The robot of `--robot`, or the built-in humanoid.
pub fn robot(cfg: &crate::config::Config) -> Result<RobotDescription> {
    robot_at(cfg.robot.as_deref())
}

/// The robot of the TOML at `path`, or the built-in humanoid.
pub fn robot_at(path: Option<&std::path::Path>) -> Result<RobotDescription> {
    Ok(match path {
        Some(path) => RobotDescription::from_file(path)?,
        None => RobotDescription::default_humanoid(),
    })
}

/// The teacher env of `cfg` (its env, terrain, curriculum and seed) for `robot`.
pub fn env(cfg: &crate::config::Config, robot: &RobotDescription) -> Result<LocomotionEnv> {
    Ok(LocomotionEnv::new(
        cfg.env.clone(),
        &cfg.terrain,
        &cfg.curriculum,
        robot,
        cfg.seed,
    )?)
}

/// The error chain on one line.
pub fn one_line_error(e: &anyhow::Error) -> String {
    let mut parts: Vec<String> = Vec::new();
    for cause in e.chain() {
        let s = cause
            .to_string()
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .collect::<Vec<_>>()
            .join(" ");
        if !parts.iter().any(|p| p.contains(&s)) {
            parts.push(s);
        }
    }
    parts.join(": ")
}

/// Peak resident memory of this process (MB), from /proc.
pub fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

fn mujoco_message(m: &mujoco_rs::prelude::MjLogMessage) {
    if m.level() == mujoco_rs::prelude::MjtLogLevel::mjLOG_ERROR {
        let body = m.body().unwrap_or_default().replace('\n', " ");
        eprintln!("error: MuJoCo: {} {}", m.subject(), body.trim());
    }
}

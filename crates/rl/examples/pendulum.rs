//! Trains PPO on Pendulum-v1 and prints one line per iteration, then a deterministic evaluation.
//!
//! `cargo run -p dppo-rl --example pendulum -- [seed] [iterations] [config.toml|-] [num_envs] [eval_every] [checkpoint_stem]`
//!
//! Without a config file the built-in [`pendulum::ppo_config`] is used; `--print-config` prints
//! it as TOML (a starting point for a file).

use dppo_rl::OnPolicyRunner;
use dppo_rl::tasks::{Pendulum, pendulum};
use dppo_vecenv::VecEnv;

fn main() -> dppo_rl::Result<()> {
    dppo_nn::memory::keep_freed_memory();
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) == Some("--print-config") {
        print!("{}", pendulum::ppo_config(0).to_toml_string()?);
        return Ok(());
    }
    let seed: u64 = args.first().and_then(|s| s.parse().ok()).unwrap_or(0);
    let iterations: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(60);
    let mut cfg = match args.get(2).filter(|s| !s.is_empty() && *s != "-") {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| dppo_rl::Error::Config(format!("{path}: {e}")))?;
            dppo_rl::TrainConfig::from_toml_str(&text)?
        }
        None => pendulum::ppo_config(seed),
    };
    cfg.seed = seed;
    let num_envs: usize = args
        .get(3)
        .and_then(|s| s.parse().ok())
        .unwrap_or(pendulum::PPO_NUM_ENVS);
    let mut env = Pendulum::new(num_envs, seed);
    let mut runner = OnPolicyRunner::new(env.spec(), cfg)?;
    let eval_every: usize = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(0);
    let t0 = std::time::Instant::now();
    for it in 0..iterations {
        runner.collect(&mut env)?;
        let s = runner.update()?;
        println!(
            "it {:3} steps {:7} return {:8.1} vloss {:.4} surr {:+.4} ent {:.3} kl {:.4} lr {:.1e} std {:.3} collect {:.3}s learn {:.3}s {:.0} steps/s",
            s.iteration,
            s.total_env_steps,
            s.mean_return,
            s.update.value_loss,
            s.update.surrogate_loss,
            s.update.entropy,
            s.update.kl,
            s.update.learning_rate,
            s.action_std,
            s.collect_s,
            s.learn_s,
            s.steps_per_s
        );
        if eval_every > 0 && (it + 1) % eval_every == 0 {
            let e = runner.evaluate(&mut Pendulum::new(100, seed + 1000), 1000)?;
            println!("eval {} {:.1}", it + 1, e.mean_return);
        }
    }
    let train_s = t0.elapsed().as_secs_f64();
    let mut eval_env = Pendulum::new(100, seed + 1000);
    let eval = runner.evaluate(&mut eval_env, 1000)?;
    if let Some(stem) = args.get(5) {
        let paths = runner.save_checkpoint(stem)?;
        println!("checkpoint: {}", paths.sidecar.display());
    }
    println!(
        "trained in {train_s:.1}s; deterministic evaluation over {} episodes: mean return {:.1}",
        eval.returns.len(),
        eval.mean_return
    );
    Ok(())
}

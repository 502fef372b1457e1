//! PPO must solve Pendulum-v1 (deterministic mean return ≥ −200) with every one of three seeds
//! within a fixed budget of env steps.
//!
//! Every 5 iterations (from the 25th) the deterministic policy is evaluated on 100 episodes;
//! once that reaches −195 it is re-evaluated on 200 *other* episodes, and the test passes only
//! if that independent measurement is ≥ −200. If the budget runs out first, the test fails and
//! prints the evaluation history. candle runs single-threaded here so that the three seeds run
//! side by side on the test threads instead of contending for one candle pool.

use std::sync::Once;
use std::time::Instant;

use dppo_rl::OnPolicyRunner;
use dppo_rl::tasks::pendulum::{self, Pendulum, SOLVED_RETURN};
use dppo_vecenv::VecEnv;

/// Iterations of 256 envs × 32 steps: 100 × 8192 = 819 200 env steps.
const BUDGET_ITERATIONS: usize = 100;
const CANDIDATE_RETURN: f64 = -195.0;

fn init() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // SAFETY: called before any thread of this test binary touches candle or the
        // environment variables candle reads (the first line of every test).
        unsafe {
            std::env::set_var("CANDLE_NUM_THREADS", "1");
            std::env::set_var("RAYON_NUM_THREADS", "1");
        }
        dppo_nn::memory::keep_freed_memory();
    });
}

fn solves_pendulum(seed: u64) {
    init();
    let t0 = Instant::now();
    let mut env = Pendulum::new(pendulum::PPO_NUM_ENVS, seed);
    let mut runner = OnPolicyRunner::new(env.spec(), pendulum::ppo_config(seed)).unwrap();
    let mut history = Vec::new();
    for it in 1..=BUDGET_ITERATIONS {
        runner.collect(&mut env).unwrap();
        let stats = runner.update().unwrap();
        assert_eq!(stats.update.skipped_minibatches, 0);
        if it < 25 || it % 5 != 0 {
            continue;
        }
        let probe = runner
            .evaluate(&mut Pendulum::new(100, 10_000 + seed), 1_000)
            .unwrap();
        history.push((it, probe.mean_return));
        if probe.mean_return < CANDIDATE_RETURN {
            continue;
        }
        let check = runner
            .evaluate(&mut Pendulum::new(200, 20_000 + seed), 1_000)
            .unwrap();
        assert_eq!(check.returns.len(), 200);
        history.push((it, check.mean_return));
        if check.mean_return >= SOLVED_RETURN {
            eprintln!(
                "seed {seed}: solved after {it} iterations ({} env steps) in {:.1}s: \
                 deterministic mean return {:.1} over 200 episodes",
                stats.total_env_steps,
                t0.elapsed().as_secs_f64(),
                check.mean_return
            );
            return;
        }
    }
    panic!(
        "seed {seed}: not solved within {BUDGET_ITERATIONS} iterations ({:.1}s); evaluations (iteration, mean return): {history:?}",
        t0.elapsed().as_secs_f64()
    );
}

#[test]
fn ppo_solves_pendulum_seed_0() {
    solves_pendulum(0);
}

#[test]
fn ppo_solves_pendulum_seed_1() {
    solves_pendulum(1);
}

#[test]
fn ppo_solves_pendulum_seed_2() {
    solves_pendulum(2);
}

//! PPO must solve Pendulum-v1 (deterministic mean return ≥ −200) with at least four of six
//! seeds within a fixed budget of env steps.
//!
//! Every 5 iterations (from the 25th) the deterministic policy is evaluated on 100 episodes;
//! once that reaches −195 it is re-evaluated on 200 *other* episodes, and a seed counts as
//! solved only if that independent measurement is ≥ −200. The test prints every seed's result
//! and, when it fails, each unsolved seed's evaluation history.
//!
//! Why most seeds and not every one: the iteration at which one seed crosses −200 is chaotic.
//! Over seeds 0–11 with a 200-iteration budget, two builds that differed only in the rounding
//! of the ELU (its `exp` as fused multiply-adds or not) solved 10 and 9 seeds within 100
//! iterations, 10 and 11 within 150, and one seed (10) in neither; that change alone moved seed
//! 2 from 65 to 135 iterations. Seeds 0–5 solve within 150 iterations on both (40–135).
//! Broken learning solves none.

mod common;

use std::time::Instant;

use dppo_rl::OnPolicyRunner;
use dppo_rl::tasks::pendulum::{self, Pendulum, SOLVED_RETURN};
use dppo_vecenv::VecEnv;

/// Iterations of 256 envs × 32 steps: 150 × 8192 = 1 228 800 env steps.
const BUDGET_ITERATIONS: usize = 150;
const CANDIDATE_RETURN: f64 = -195.0;
const SEEDS: std::ops::Range<u64> = 0..6;
const MIN_SOLVED: usize = 4;

/// One seed's run: the iteration it was solved at (if it was) and its evaluations
/// `(iteration, mean return)`.
type SeedRun = (Option<usize>, Vec<(usize, f64)>);

fn run_seed(seed: u64) -> SeedRun {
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
            return (Some(it), history);
        }
    }
    (None, history)
}

#[test]
fn ppo_solves_pendulum_for_most_seeds() {
    // SAFETY: set before this test binary (one test) touches candle, which reads it once.
    unsafe { std::env::set_var("CANDLE_NUM_THREADS", "1") };
    dppo_nn::memory::keep_freed_memory();
    let t0 = Instant::now();
    let seeds: Vec<u64> = SEEDS.collect();
    let results: Vec<(u64, SeedRun)> = common::each_seed(&seeds, |seed| (seed, run_seed(seed)));
    for (seed, (solved, _)) in &results {
        eprintln!("seed {seed}: solved at iteration {solved:?}");
    }
    let solved = results.iter().filter(|r| r.1.0.is_some()).count();
    let unsolved: Vec<_> = results
        .iter()
        .filter(|r| r.1.0.is_none())
        .map(|(seed, (_, history))| (seed, history))
        .collect();
    assert!(
        solved >= MIN_SOLVED,
        "{solved} of {} seeds solved within {BUDGET_ITERATIONS} iterations ({:.1}s; at least \
         {MIN_SOLVED} needed); unsolved seeds' evaluations (iteration, mean return): {unsolved:?}",
        SEEDS.end - SEEDS.start,
        t0.elapsed().as_secs_f64()
    );
}

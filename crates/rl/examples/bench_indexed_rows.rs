//! A PPO update of the paper's networks with the encoders' groups (scan and history) read in
//! place from the rollout (`IndexedRows`, the default) against one that gathers them for every
//! minibatch first, alternated in one process so that both see the same machine.
//!
//! `cargo run --release -p dppo-rl --example bench_indexed_rows -- [rounds] [threads]`
//!
//! Prints each round's two update times, their medians and the median of the per-round ratio
//! (gathered / in place: above 1 when reading in place is faster).

use std::time::Instant;

use candle_core::DType;
use dppo_nn::modules::{ActorCritic, ActorCriticConfig};
use dppo_rl::algorithms::Ppo;
use dppo_rl::bench::{LearnBenchConfig, locomotion_spec, random_rollout};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> dppo_rl::Result<()> {
    // As the CLI does: candle's own element-wise pool at one thread (its spinning spare worker
    // competes with the shards). Set before any candle op starts that pool.
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        // SAFETY: no other thread runs yet.
        unsafe { std::env::set_var("CANDLE_NUM_THREADS", "1") };
    }
    dppo_nn::memory::keep_freed_memory();
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|s| s.parse().ok())
        .collect();
    let rounds = args.first().copied().unwrap_or(8);
    let threads = args.get(1).copied().unwrap_or(2);
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .expect("the global pool is built once");
    let cfg = LearnBenchConfig::default();
    let spec = locomotion_spec(cfg.num_envs);
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let policy = ActorCritic::new(&ActorCriticConfig::default(), &spec, DType::F32, &mut rng)?;
    let dims: Vec<usize> = policy.inputs().iter().map(|g| g.1).collect();
    let mut storage = random_rollout(&cfg, &dims, spec.action_dim, &mut rng);
    let mut ppo = Ppo::new(cfg.ppo.clone(), &policy)?;
    let mut update = |indexed: bool| -> dppo_rl::Result<f64> {
        ppo.set_indexed_reads(indexed);
        let t0 = Instant::now();
        ppo.update(&policy, &mut storage, &mut rng)?;
        Ok(t0.elapsed().as_secs_f64())
    };
    update(true)?;
    update(false)?;
    let (mut gathered, mut in_place, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    for r in 0..rounds {
        // Alternate which goes first, so that neither always follows the other.
        let (g, i) = if r % 2 == 0 {
            let g = update(false)?;
            (g, update(true)?)
        } else {
            let i = update(true)?;
            (update(false)?, i)
        };
        println!("round {r}: gathered {g:.3} s, in place {i:.3} s");
        gathered.push(g);
        in_place.push(i);
        ratios.push(g / i);
    }
    println!(
        "medians over {rounds} rounds at {threads} threads: gathered {:.3} s, in place {:.3} s, ratio {:.4}",
        median(gathered),
        median(in_place),
        median(ratios)
    );
    Ok(())
}

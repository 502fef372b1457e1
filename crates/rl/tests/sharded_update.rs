//! A minibatch split into shards (one per thread, `algorithms::shards`) learns what the whole
//! minibatch learns on one thread: the same losses, gradient norm and parameters, up to float
//! rounding.

use dppo_rl::algorithms::shards::ShardPools;
use dppo_rl::tasks::pendulum::{Pendulum, ppo_config};
use dppo_rl::{OnPolicyRunner, TrainConfig, UpdateStats};
use dppo_vecenv::VecEnv;

/// 128 envs × 16 steps = 2048 rows in one minibatch: four shards of 512 on four threads.
const ROWS: usize = 2048;

/// One rollout and two updates on a pool of `threads` threads; the last update's stats and every
/// parameter after it.
fn train(threads: usize) -> (UpdateStats, Vec<Vec<f32>>) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        assert_eq!(ShardPools::shards_for(ROWS), threads.min(ROWS / 512));
        let mut env = Pendulum::new(128, 5);
        let mut cfg: TrainConfig = ppo_config(1);
        cfg.num_steps_per_env = ROWS / 128;
        cfg.ppo.num_learning_epochs = 2;
        cfg.ppo.num_mini_batches = 1;
        let mut runner = OnPolicyRunner::new(env.spec(), cfg).unwrap();
        env.reset();
        let mut stats = None;
        for _ in 0..2 {
            runner.collect(&mut env).unwrap();
            stats = Some(runner.update().unwrap().update);
        }
        let params = runner.policy().params();
        let values = params
            .names()
            .into_iter()
            .map(|n| {
                let t = params.get(&n).unwrap().as_tensor().clone();
                t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
            })
            .collect();
        (stats.unwrap(), values)
    })
}

fn close(a: f64, b: f64, what: &str) {
    assert!(
        (a - b).abs() <= 1e-4 * (1.0 + a.abs().max(b.abs())),
        "{what}: {a} vs {b}"
    );
}

#[test]
fn sharded_minibatches_learn_what_one_thread_learns() {
    let (s1, p1) = train(1);
    for threads in [2, 4] {
        let (s, p) = train(threads);
        close(s.grad_norm, s1.grad_norm, "grad norm");
        close(s.surrogate_loss, s1.surrogate_loss, "surrogate");
        close(s.value_loss, s1.value_loss, "value loss");
        close(s.entropy, s1.entropy, "entropy");
        close(s.kl, s1.kl, "kl");
        let worst = p
            .iter()
            .flatten()
            .zip(p1.iter().flatten())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(
            worst < 1e-4,
            "{threads} threads: parameters differ by {worst}"
        );
    }
}

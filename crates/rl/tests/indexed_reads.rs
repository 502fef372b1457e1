//! A PPO update of the paper's networks whose encoders read the minibatch's scan and history
//! rows in place from the rollout (`IndexedRows`) learns exactly what one over gathered copies
//! learns: the same parameters and stats, bit for bit, with and without mirror augmentation,
//! sharded over two threads.

use candle_core::DType;
use dppo_nn::modules::{ActorCritic, ActorCriticConfig};
use dppo_rl::UpdateStats;
use dppo_rl::algorithms::{PolicyMirror, Ppo, PpoConfig};
use dppo_rl::bench::{LearnBenchConfig, locomotion_spec, random_rollout};
use dppo_vecenv::SignedPermutation;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A random signed permutation of `n` entries.
fn random_mirror(n: usize, rng: &mut ChaCha8Rng) -> SignedPermutation {
    let mut src: Vec<usize> = (0..n).collect();
    src.shuffle(rng);
    let sign = (0..n)
        .map(|_| if rng.random_bool(0.5) { 1.0 } else { -1.0 })
        .collect();
    SignedPermutation { src, sign }
}

/// Two updates of a fresh policy (seed 0) on a random rollout of 64 envs × 32 steps, in two
/// minibatches of 1024 rows (two shards of 512 or more); every parameter after them and the
/// last update's stats.
fn learn(indexed: bool, mirror: bool) -> (Vec<Vec<f32>>, UpdateStats) {
    let cfg = LearnBenchConfig {
        num_envs: 64,
        num_steps: 32,
        ppo: PpoConfig {
            num_learning_epochs: 1,
            num_mini_batches: 2,
            mirror_augmentation: mirror,
            ..Default::default()
        },
        ..Default::default()
    };
    let spec = locomotion_spec(cfg.num_envs);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let policy = ActorCritic::new(&ActorCriticConfig::default(), &spec, DType::F32, &mut rng)
        .expect("the paper's networks");
    let dims: Vec<usize> = policy.inputs().iter().map(|g| g.1).collect();
    let mut ppo = Ppo::new(cfg.ppo.clone(), &policy).unwrap();
    ppo.set_indexed_reads(indexed);
    if mirror {
        ppo.set_mirror(Some(PolicyMirror {
            inputs: dims.iter().map(|&d| random_mirror(d, &mut rng)).collect(),
            actions: random_mirror(spec.action_dim, &mut rng),
        }));
    }
    let mut storage = random_rollout(&cfg, &dims, spec.action_dim, &mut rng);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let stats = pool.install(|| {
        ppo.update(&policy, &mut storage, &mut rng).unwrap();
        ppo.update(&policy, &mut storage, &mut rng).unwrap()
    });
    let params = policy
        .params()
        .iter()
        .map(|(_, v)| {
            v.as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
        })
        .collect();
    (params, stats)
}

#[test]
fn reading_rows_in_place_learns_what_gathered_copies_learn() {
    for mirror in [false, true] {
        let (p_in_place, s_in_place) = learn(true, mirror);
        let (p_gathered, s_gathered) = learn(false, mirror);
        assert_eq!(s_in_place.minibatches, 2);
        assert_eq!(
            s_in_place.grad_norm, s_gathered.grad_norm,
            "mirror {mirror}"
        );
        assert_eq!(s_in_place.kl, s_gathered.kl, "mirror {mirror}");
        assert_eq!(p_in_place, p_gathered, "mirror {mirror}: parameters");
    }
}

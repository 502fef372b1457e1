//! Throughput of the paper's networks on the CPU: actor inference and actor + critic
//! forward + backward + Adam, at one batch size.
//!
//! `cargo run -p dppo-rl --example bench_networks -- [batch] [repeats]`

use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use dppo_rl::modules::{Activation, ActorCritic, ActorCriticConfig, NetworkConfig};
use dppo_rl::optim::{Adam, AdamConfig};
use dppo_vecenv::{EnvSpec, ObsGroupSpec};
use rand::SeedableRng;

fn main() -> dppo_rl::Result<()> {
    dppo_rl::memory::keep_freed_memory();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let batch: usize = args.first().and_then(|s| s.parse().ok()).unwrap_or(4096);
    let reps: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(5);
    let g = |n: &str, dim| ObsGroupSpec {
        name: n.into(),
        dim,
    };
    let spec = EnvSpec {
        num_envs: batch,
        action_dim: 18,
        obs_groups: vec![
            g("proprio", 70),
            g("history", 3500),
            g("scan_clean", 441),
            g("privileged", 24),
        ],
        step_dt: 0.02,
        max_episode_steps: 1000,
    };
    let mlp_only = ActorCriticConfig {
        actor: NetworkConfig::mlp(
            &["proprio", "privileged"],
            &[512, 256, 128],
            Activation::Elu,
        ),
        critic: NetworkConfig::mlp(
            &["proprio", "privileged"],
            &[512, 256, 128],
            Activation::Elu,
        ),
        init_noise_std: 1.0,
    };
    for (label, cfg) in [
        (
            "paper actor-critic (scan + history encoders)",
            ActorCriticConfig::default(),
        ),
        ("MLP only (94→512→256→128)", mlp_only),
    ] {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let ac = ActorCritic::new(&cfg, &spec, DType::F32, &mut rng)?;
        let inputs: Vec<Tensor> = ac
            .inputs()
            .iter()
            .map(|(_, d)| Tensor::randn(0f32, 1f32, (batch, *d), &Device::Cpu))
            .collect::<candle_core::Result<_>>()?;
        let mut adam = Adam::new(ac.params().vars(), AdamConfig::default())?;
        let _ = ac.action_mean(&inputs)?;
        let t0 = Instant::now();
        for _ in 0..reps {
            let _ = ac.action_mean(&inputs)?.sum_all()?.to_scalar::<f32>()?;
        }
        let fwd = (reps * batch) as f64 / t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        for _ in 0..reps {
            let loss = (ac.action_mean(&inputs)?.sqr()?.mean_all()?
                + ac.value(&inputs)?.sqr()?.mean_all()?)?;
            let grads = loss.backward()?;
            adam.step(&grads, 1e-4, 1.0)?;
        }
        let train = (reps * batch) as f64 / t0.elapsed().as_secs_f64();
        println!(
            "{label}: {} parameters; batch {batch}: actor forward {fwd:.0} samples/s, actor+critic fwd+bwd+Adam {train:.0} samples/s",
            ac.params().num_scalars()
        );
    }
    Ok(())
}

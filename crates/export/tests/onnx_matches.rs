//! The exported actor, run by a runtime we did not write (tract), gives the actions the Rust
//! forward pass gives, to 1e-5, on random inputs — the paper's teacher networks with a trained
//! normaliser's statistics.

use candle_core::{DType, Device, Tensor};
use dppo_nn::modules::{ActorCritic, ActorCriticConfig, NormalizerConfig, ObsNormalizer};
use dppo_obs::layout::ObsLayout;
use dppo_vecenv::EnvSpec;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tract_onnx::prelude::*;

fn spec() -> EnvSpec {
    EnvSpec {
        num_envs: 1,
        action_dim: 18,
        obs_groups: ObsLayout::DEFAULT_ROBOT.groups(),
        step_dt: 0.02,
        max_episode_steps: 1000,
        mirror: None,
    }
}

fn random(rng: &mut ChaCha8Rng, n: usize, scale: f32) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-scale..scale)).collect()
}

#[test]
fn tract_runs_the_exported_actor_as_rust_does() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let policy =
        ActorCritic::new(&ActorCriticConfig::default(), &spec(), DType::F32, &mut rng).unwrap();
    let cfg = NormalizerConfig {
        clip: 5.0,
        ..Default::default()
    };
    let mut norm = ObsNormalizer::new(cfg, policy.inputs());
    for (g, (_, d)) in policy.inputs().iter().enumerate() {
        let batch: Vec<f32> = (0..64 * d)
            .map(|i| rng.random_range(-2.0..2.0) + (i % d) as f32 * 0.01)
            .collect();
        norm.update(g, &batch);
    }
    let model = dppo_export::actor_model(&policy, &norm).unwrap();
    let bytes = dppo_export::encode(&model);

    let n = 7;
    let actor = policy.actor();
    let raw: Vec<(String, usize, Vec<f32>)> = actor
        .groups()
        .iter()
        .map(|(name, d)| (name.clone(), *d, random(&mut rng, n * d, 3.0)))
        .collect();

    // Rust: normalise every input the policy reads, then the mean action.
    let inputs: Vec<Tensor> = policy
        .inputs()
        .iter()
        .enumerate()
        .map(|(g, (name, d))| {
            let x = raw
                .iter()
                .find(|r| &r.0 == name)
                .map(|r| r.2.clone())
                .unwrap_or_else(|| vec![0.0; n * d]);
            let mut y = vec![0.0; n * d];
            norm.normalize(g, &x, &mut y);
            Tensor::from_vec(y, (n, *d), &Device::Cpu).unwrap()
        })
        .collect();
    let want = policy
        .action_mean(&inputs)
        .unwrap()
        .to_vec2::<f32>()
        .unwrap();

    // tract on the ONNX bytes.
    let mut m = tract_onnx::onnx()
        .model_for_read(&mut bytes.as_slice())
        .unwrap();
    for (i, (_, d, _)) in raw.iter().enumerate() {
        m = m.with_input_fact(i, f32::fact([n, *d]).into()).unwrap();
    }
    let plan = m.into_optimized().unwrap().into_runnable().unwrap();
    let feeds: TVec<TValue> = raw
        .iter()
        .map(|(_, d, v)| {
            tract_ndarray::Array2::from_shape_vec((n, *d), v.clone())
                .unwrap()
                .into_tvalue()
        })
        .collect();
    let out = plan.run(feeds).unwrap();
    let got = out[0].to_array_view::<f32>().unwrap();
    assert_eq!(got.shape(), &[n, 18]);
    let mut worst = 0.0f32;
    for r in 0..n {
        for j in 0..18 {
            worst = worst.max((got[[r, j]] - want[r][j]).abs());
        }
    }
    assert!(worst < 1e-5, "largest difference {worst}");
}

//! Checkpoints: a resumed run is bit-identical to one that never stopped; broken checkpoints
//! are refused with an error that names what is wrong; NaN losses skip their minibatch.

use std::path::PathBuf;

use candle_core::{Device, Tensor};
use dppo_nn::modules::{Activation, NetworkConfig};
use dppo_rl::tasks::{Pendulum, pendulum};
use dppo_rl::{Error, OnPolicyRunner, TrainConfig};
use dppo_vecenv::{EnvSpec, Observations, StepOut, VecEnv};

fn small_config(seed: u64) -> TrainConfig {
    let mut cfg = pendulum::ppo_config(seed);
    cfg.num_steps_per_env = 8;
    cfg.policy.actor = NetworkConfig::mlp(&["proprio"], &[16, 16], Activation::Elu);
    cfg.policy.critic = NetworkConfig::mlp(&["proprio"], &[16, 16], Activation::Elu);
    // Exercise the adaptive schedule, entropy and clipped value loss too.
    cfg.ppo.schedule = dppo_rl::algorithms::LrSchedule::Adaptive;
    cfg.ppo.entropy_coef = 0.01;
    cfg.ppo.use_clipped_value_loss = true;
    cfg
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dppo-rl-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn weights(r: &OnPolicyRunner) -> Vec<(String, Vec<u32>)> {
    r.policy()
        .params()
        .iter()
        .map(|(n, v)| {
            (
                n.to_string(),
                v.flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap()
                    .iter()
                    .map(|x| x.to_bits())
                    .collect(),
            )
        })
        .collect()
}

fn moments(r: &OnPolicyRunner) -> Vec<Vec<u32>> {
    let a = r.ppo().optimizer();
    a.first_moments()
        .iter()
        .chain(a.second_moments())
        .map(|m| m.iter().map(|x| x.to_bits()).collect())
        .collect()
}

#[test]
fn same_seed_gives_bit_identical_weights() {
    let run = |seed| {
        let mut env = Pendulum::new(16, 3);
        let mut r = OnPolicyRunner::new(env.spec(), small_config(seed)).unwrap();
        r.learn(&mut env, 3, |_| {}).unwrap();
        weights(&r)
    };
    assert_eq!(run(5), run(5));
    assert_ne!(run(5), run(6));
}

#[test]
fn resumed_training_is_bit_identical_to_uninterrupted_training() {
    let dir = tmpdir("resume");
    let mut env = Pendulum::new(16, 3);
    let mut a = OnPolicyRunner::new(env.spec(), small_config(1)).unwrap();
    // Long enough for episodes (200 steps) to end, so time-out bootstrapping is exercised.
    a.learn(&mut env, 30, |_| {}).unwrap();
    let paths = a.save_checkpoint(dir.join("model_30")).unwrap();
    assert!(paths.weights.exists() && paths.optimizer.exists() && paths.sidecar.exists());
    let mut env_b = env.clone();

    let mut b = OnPolicyRunner::load_checkpoint(&paths.sidecar, env_b.spec()).unwrap();
    assert_eq!(b.iteration(), 30);
    assert_eq!(weights(&a), weights(&b));
    assert_eq!(moments(&a), moments(&b));
    assert_eq!(a.normalizer(), b.normalizer());
    assert_eq!(
        a.ppo().learning_rate().to_bits(),
        b.ppo().learning_rate().to_bits()
    );

    // Identical outputs on the same observations.
    let mut out_a = vec![0.0; 16];
    let mut out_b = vec![0.0; 16];
    a.act_deterministic(env.observations(), &mut out_a).unwrap();
    b.act_deterministic(env_b.observations(), &mut out_b)
        .unwrap();
    assert_eq!(out_a, out_b);

    // Identical subsequent training.
    b.set_observations(env_b.observations()).unwrap();
    let sa = a.learn(&mut env, 6, |_| {}).unwrap();
    let sb = b.learn(&mut env_b, 6, |_| {}).unwrap();
    for (x, y) in sa.iter().zip(&sb) {
        assert_eq!(x.update.value_loss.to_bits(), y.update.value_loss.to_bits());
        assert_eq!(
            x.update.surrogate_loss.to_bits(),
            y.update.surrogate_loss.to_bits()
        );
        assert_eq!(
            x.update.learning_rate.to_bits(),
            y.update.learning_rate.to_bits()
        );
        assert_eq!(x.mean_return.to_bits(), y.mean_return.to_bits());
        assert_eq!(x.iteration, y.iteration);
    }
    assert_eq!(weights(&a), weights(&b));
    assert_eq!(moments(&a), moments(&b));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Rewrites one tensor of a safetensors file (bypassing the writer's own checks).
fn rewrite(path: &std::path::Path, name: &str, replace: Option<Tensor>) {
    let mut ts = candle_core::safetensors::load(path, &Device::Cpu).unwrap();
    match replace {
        Some(t) => {
            ts.insert(name.to_string(), t);
        }
        None => {
            ts.remove(name);
        }
    }
    candle_core::safetensors::save(&ts, path).unwrap();
}

#[test]
fn broken_checkpoints_are_refused_with_the_reason() {
    let dir = tmpdir("broken");
    let mut env = Pendulum::new(8, 0);
    let mut r = OnPolicyRunner::new(env.spec(), small_config(0)).unwrap();
    r.learn(&mut env, 1, |_| {}).unwrap();
    let stem = dir.join("ckpt");
    let paths = r.save_checkpoint(&stem).unwrap();
    let spec = env.spec().clone();
    let load = || OnPolicyRunner::load_checkpoint(&stem, &spec).map(|_| ());
    load().unwrap();

    // A NaN in the weights.
    let good = std::fs::read(&paths.weights).unwrap();
    rewrite(
        &paths.weights,
        "actor.mlp.0.bias",
        Some(Tensor::new(&[f32::NAN; 16], &Device::Cpu).unwrap()),
    );
    match load() {
        // The weight file's checks are the network crate's.
        Err(Error::Nn(dppo_nn::Error::NonFinite { name, .. })) => {
            assert_eq!(name, "actor.mlp.0.bias")
        }
        other => panic!("expected NonFinite, got {other:?}"),
    }

    // A wrong shape.
    std::fs::write(&paths.weights, &good).unwrap();
    rewrite(
        &paths.weights,
        "critic.mlp.2.weight",
        Some(Tensor::zeros((16, 15), candle_core::DType::F32, &Device::Cpu).unwrap()),
    );
    let msg = load().unwrap_err().to_string();
    assert!(
        msg.contains("`critic.mlp.2.weight` has shape [16, 15], expected [16, 16]"),
        "{msg}"
    );

    // A missing tensor, and an unexpected one.
    std::fs::write(&paths.weights, &good).unwrap();
    rewrite(&paths.weights, "actor.log_std", None);
    let msg = load().unwrap_err().to_string();
    assert!(msg.contains("`actor.log_std` is missing"), "{msg}");
    std::fs::write(&paths.weights, &good).unwrap();
    rewrite(
        &paths.weights,
        "actor.mlp.9.weight",
        Some(Tensor::zeros(3, candle_core::DType::F32, &Device::Cpu).unwrap()),
    );
    let msg = load().unwrap_err().to_string();
    assert!(
        msg.contains("unexpected tensor `actor.mlp.9.weight`"),
        "{msg}"
    );

    // An env whose groups do not fit.
    std::fs::write(&paths.weights, &good).unwrap();
    let mut other = spec.clone();
    other.obs_groups[0].dim = 4;
    let msg = OnPolicyRunner::load_checkpoint(&stem, &other)
        .map(|_| ())
        .unwrap_err()
        .to_string();
    assert!(msg.contains("proprio"), "{msg}");

    // Weights with a NaN are not saved in the first place (and the old files stay intact).
    load().unwrap();
    let v = r.policy().params().get("actor.log_std").unwrap();
    v.set(&Tensor::new(&[f32::NAN], &Device::Cpu).unwrap())
        .unwrap();
    match r.save_checkpoint(&stem) {
        Err(Error::Nn(dppo_nn::Error::NonFinite { name, .. })) => {
            assert_eq!(name, "actor.log_std")
        }
        other => panic!("expected NonFinite, got {other:?}"),
    }
    load().unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Pendulum whose env 0 reports a NaN reward on one chosen step.
struct NanReward {
    inner: Pendulum,
    step: usize,
    nan_at: usize,
    rewards: Vec<f32>,
}

impl VecEnv for NanReward {
    fn spec(&self) -> &EnvSpec {
        self.inner.spec()
    }
    fn reset(&mut self) -> &Observations {
        self.inner.reset()
    }
    fn step(&mut self, actions: &[f32]) -> StepOut<'_> {
        self.step += 1;
        let out = self.inner.step(actions);
        self.rewards.copy_from_slice(out.rewards);
        if self.step == self.nan_at {
            self.rewards[0] = f32::NAN;
        }
        StepOut {
            rewards: &self.rewards,
            ..out
        }
    }
}

#[test]
fn a_nan_loss_skips_its_minibatches_and_is_counted() {
    let inner = Pendulum::new(8, 0);
    let mut env = NanReward {
        inner,
        step: 0,
        nan_at: 12,
        rewards: vec![0.0; 8],
    };
    let mut r = OnPolicyRunner::new(env.spec(), small_config(0)).unwrap();
    let s1 = r.learn(&mut env, 1, |_| {}).unwrap().remove(0);
    assert_eq!(s1.update.skipped_minibatches, 0);
    let before = weights(&r);
    // Step 12 falls in the second rollout: its NaN reaches every advantage through the batch
    // normalisation, so every minibatch of that update is skipped and nothing changes.
    let s2 = r.learn(&mut env, 1, |_| {}).unwrap().remove(0);
    assert_eq!(s2.update.skipped_minibatches, 5 * 4);
    assert_eq!(s2.update.minibatches, 0);
    assert_eq!(weights(&r), before);
    let s3 = r.learn(&mut env, 1, |_| {}).unwrap().remove(0);
    assert_eq!(s3.update.skipped_minibatches, 0);
    assert_ne!(weights(&r), before);
    assert!(r.policy().params().iter().all(|(_, v)| {
        v.flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .all(|x| x.is_finite())
    }));
}

#[test]
fn an_added_action_starts_at_zero_and_keeps_everything_saved() {
    let dir = tmpdir("widen");
    let mut env = Pendulum::new(16, 3);
    let mut a = OnPolicyRunner::new(env.spec(), small_config(2)).unwrap();
    a.learn(&mut env, 3, |_| {}).unwrap();
    a.save_checkpoint(dir.join("model_3")).unwrap();

    let mut wide = env.spec().clone();
    wide.action_dim += 1;
    let b = OnPolicyRunner::from_state(
        &wide,
        dppo_rl::checkpoint::LearnerState::read_adding_actions(dir.join("model_3"), &wide, None)
            .unwrap(),
    )
    .unwrap();
    assert_eq!(b.policy().action_dim(), 2);
    assert_eq!(b.iteration(), a.iteration());
    assert_eq!(b.total_env_steps(), a.total_env_steps());
    let (old, new) = (weights(&a), weights(&b));
    let init_log_std = (f64::from(small_config(2).policy.init_noise_std).ln()) as f32;
    for ((name, o), (_, n)) in old.iter().zip(&new) {
        if o.len() == n.len() {
            assert_eq!(o, n, "{name} changed");
            continue;
        }
        // Output rows: the saved ones first, unchanged; the added one at mean 0, σ fresh.
        assert_eq!(&n[..o.len()], &o[..], "{name}");
        let added = &n[o.len()..];
        if name == "actor.log_std" {
            assert_eq!(added, [init_log_std.to_bits()]);
        } else {
            assert!(added.iter().all(|&x| f32::from_bits(x) == 0.0), "{name}");
        }
    }
    assert!(
        old.iter().zip(&new).any(|(o, n)| o.1.len() != n.1.len()),
        "some parameter must have grown"
    );

    let Err(err) = dppo_rl::checkpoint::LearnerState::read_adding_actions(
        dir.join("model_3"),
        env.spec(),
        None,
    ) else {
        panic!("nothing to add is refused");
    };
    assert!(err.to_string().contains("no action to add"), "{err}");
}

//! Learning throughput on the paper's networks: one full PPO update and actor inference, timed
//! on random data, for `dppo bench learn`.
//!
//! The networks are [`ActorCriticConfig::default()`] over the locomotion env's observation
//! layout ([`locomotion_spec`]); the update is the real [`Ppo::update`] (every epoch and
//! minibatch, actor and critic forward + backward, gradient-norm clip, Adam) over a
//! [`RolloutStorage`] of `num_envs × num_steps` random transitions. Each measurement is repeated
//! and the median reported, because this machine's timings are noisy: compare numbers only
//! within one run.

use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use dppo_obs::layout::ObsLayout;
use dppo_vecenv::EnvSpec;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::Result;
use crate::algorithms::{Ppo, PpoConfig};
use crate::storage::RolloutStorage;
use dppo_nn::kernels::{self, no_backward};
use dppo_nn::modules::{ActorCritic, ActorCriticConfig};

/// What to time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnBenchConfig {
    /// Envs per rollout.
    pub num_envs: usize,
    /// Steps per env in a rollout.
    pub num_steps: usize,
    /// PPO's hyper-parameters (epochs, minibatches, …).
    pub ppo: PpoConfig,
    /// Batch of the inference measurement.
    pub inference_batch: usize,
    /// Timed PPO updates (after one warm-up update).
    pub update_runs: usize,
    /// Timed inference passes (after one warm-up pass).
    pub inference_runs: usize,
    /// Seed of the weights and the random data.
    pub seed: u64,
}

impl Default for LearnBenchConfig {
    fn default() -> Self {
        Self {
            num_envs: 1024,
            num_steps: 24,
            ppo: PpoConfig::default(),
            inference_batch: 4096,
            update_runs: 5,
            inference_runs: 20,
            seed: 0,
        }
    }
}

/// What [`learn_benchmark`] measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LearnBench {
    /// Threads of the compute pool (candle's gemm and the crate's kernels).
    pub threads: usize,
    /// Batch of the inference measurement.
    pub batch: usize,
    /// Transitions in the rollout.
    pub transitions: usize,
    /// Transitions per minibatch.
    pub minibatch_size: usize,
    /// Passes over the rollout per update.
    pub epochs: usize,
    /// Scalar parameters of actor and critic.
    pub parameters: usize,
    /// `transitions × epochs / seconds` of one PPO update: the median over the runs.
    pub update_samples_per_s: f64,
    /// Seconds of each timed update.
    pub update_runs_s: Vec<f64>,
    /// `batch / seconds` of one actor forward (mean action): the median over the runs.
    pub inference_samples_per_s: f64,
    /// Seconds of each timed inference pass.
    pub inference_runs_s: Vec<f64>,
    /// Multiply-accumulates of one actor forward pass per sample (element-wise work not counted).
    pub actor_macs: usize,
    /// Multiply-accumulates of one critic forward pass per sample.
    pub critic_macs: usize,
    /// Arithmetic rate of the update, counting a backward pass as twice the forward:
    /// `update_samples_per_s × 6 × (actor_macs + critic_macs)`, in GFLOP/s.
    pub update_gflop_per_s: f64,
    /// Arithmetic rate of inference: `inference_samples_per_s × 2 × actor_macs`, in GFLOP/s.
    pub inference_gflop_per_s: f64,
    /// What the matrix multiply itself reaches on this machine, measured in the same run on the
    /// MLP's largest product (`[minibatch × 512] · [512 × 256]`), in GFLOP/s: the ceiling the
    /// two rates above are to be read against.
    pub gemm_gflop_per_s: f64,
    /// Seconds of each timed product of the `gemm` measurement.
    pub gemm_runs_s: Vec<f64>,
    /// The update's GFLOP/s over the ceiling's, per timed update against the products timed
    /// right before and after it: the median. On a shared machine whose speed drifts, this is
    /// steadier than the ratio of the two medians.
    pub update_to_gemm: f64,
    /// The same for inference.
    pub inference_to_gemm: f64,
}

/// Products timed on each side of a timed update or inference pass.
const GEMM_BURST: usize = 5;

/// The ceiling's product: `[m × k] · [k × n]` on fixed random data.
struct GemmProbe {
    shape: (usize, usize, usize),
    lhs: Vec<f32>,
    rhs: Vec<f32>,
    runs_s: Vec<f64>,
}

impl GemmProbe {
    fn new(shape: (usize, usize, usize), rng: &mut ChaCha8Rng) -> Self {
        let (m, n, k) = shape;
        let lhs = (0..m * k).map(|_| rng.random_range(-1.0..1.0)).collect();
        let rhs = (0..k * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        Self {
            shape,
            lhs,
            rhs,
            runs_s: Vec::new(),
        }
    }

    /// Times [`GEMM_BURST`] products (recorded) and returns their median GFLOP/s.
    fn burst(&mut self) -> f64 {
        let mut s = Vec::with_capacity(GEMM_BURST);
        for _ in 0..GEMM_BURST {
            let t0 = Instant::now();
            let y = kernels::gemm_rows_f32(self.shape, &self.lhs, &self.rhs);
            std::hint::black_box(&y);
            s.push(t0.elapsed().as_secs_f64());
        }
        self.runs_s.extend_from_slice(&s);
        self.gflop_per_s(median(&s))
    }

    fn gflop_per_s(&self, seconds: f64) -> f64 {
        let (m, n, k) = self.shape;
        2.0 * (m * n * k) as f64 / seconds / 1e9
    }
}

/// Runs `f` `runs + 1` times (the first untimed) with a gemm burst on each side of every timed
/// run; returns the run times and, per run, `work_gflop / time` over the mean of its two bursts.
fn timed_against_gemm(
    runs: usize,
    work_gflop: f64,
    gemm: &mut GemmProbe,
    mut f: impl FnMut() -> Result<()>,
) -> Result<(Vec<f64>, Vec<f64>)> {
    f()?;
    let (mut times, mut ratios) = (Vec::with_capacity(runs), Vec::with_capacity(runs));
    let mut before = gemm.burst();
    for _ in 0..runs {
        let t0 = Instant::now();
        f()?;
        let t = t0.elapsed().as_secs_f64();
        let after = gemm.burst();
        times.push(t);
        ratios.push(work_gflop / t / (0.5 * (before + after)));
        before = after;
    }
    Ok((times, ratios))
}

/// The locomotion env's observation groups for the built-in humanoid
/// ([`ObsLayout::DEFAULT_ROBOT`]: proprio 70, 50-frame history 3500, scans 441, privileged 29)
/// and its 18 actions, for `num_envs` envs.
pub fn locomotion_spec(num_envs: usize) -> EnvSpec {
    let layout = ObsLayout::DEFAULT_ROBOT;
    EnvSpec {
        num_envs,
        action_dim: layout.joints,
        obs_groups: layout.groups(),
        step_dt: 0.02,
        max_episode_steps: 1000,
        mirror: None,
    }
}

/// Times one PPO update and actor inference of the default actor-critic (see the module docs).
pub fn learn_benchmark(cfg: &LearnBenchConfig) -> Result<LearnBench> {
    let spec = locomotion_spec(cfg.num_envs);
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let policy = ActorCritic::new(&ActorCriticConfig::default(), &spec, DType::F32, &mut rng)?;
    let mut ppo = Ppo::new(cfg.ppo.clone(), &policy)?;
    let dims: Vec<usize> = policy.inputs().iter().map(|g| g.1).collect();
    let mut storage = random_rollout(cfg, &dims, spec.action_dim, &mut rng);
    let transitions = storage.len();

    let (actor_macs, critic_macs) = (policy.actor().macs(), policy.critic().macs());
    let samples = (transitions * cfg.ppo.num_learning_epochs) as f64;
    let minibatch = transitions / cfg.ppo.num_mini_batches.max(1);
    let mut gemm = GemmProbe::new((minibatch, 256, 512), &mut rng);
    let update_gflop = samples * 6.0 * (actor_macs + critic_macs) as f64 / 1e9;
    let (update_runs_s, update_ratios) =
        timed_against_gemm(cfg.update_runs.max(1), update_gflop, &mut gemm, || {
            ppo.update(&policy, &mut storage, &mut rng).map(|_| ())
        })?;

    let b = cfg.inference_batch;
    let inputs: Vec<Tensor> = dims
        .iter()
        .map(|&d| {
            let v: Vec<f32> = (0..b * d).map(|_| rng.random_range(-1.0..1.0)).collect();
            Tensor::from_vec(v, (b, d), &Device::Cpu)
        })
        .collect::<candle_core::Result<_>>()?;
    let inference_gflop = b as f64 * 2.0 * actor_macs as f64 / 1e9;
    let (inference_runs_s, inference_ratios) = timed_against_gemm(
        cfg.inference_runs.max(1),
        inference_gflop,
        &mut gemm,
        || {
            std::hint::black_box(no_backward(|| policy.action_mean(&inputs))?);
            Ok(())
        },
    )?;

    let update_samples_per_s = samples / median(&update_runs_s);
    let inference_samples_per_s = b as f64 / median(&inference_runs_s);
    Ok(LearnBench {
        threads: rayon::current_num_threads(),
        batch: b,
        transitions,
        minibatch_size: minibatch,
        epochs: cfg.ppo.num_learning_epochs,
        parameters: policy.params().num_scalars(),
        update_samples_per_s,
        update_runs_s,
        inference_samples_per_s,
        inference_runs_s,
        actor_macs,
        critic_macs,
        update_gflop_per_s: update_samples_per_s * 6.0 * (actor_macs + critic_macs) as f64 / 1e9,
        inference_gflop_per_s: inference_samples_per_s * 2.0 * actor_macs as f64 / 1e9,
        gemm_gflop_per_s: gemm.gflop_per_s(median(&gemm.runs_s)),
        gemm_runs_s: gemm.runs_s,
        update_to_gemm: median(&update_ratios),
        inference_to_gemm: median(&inference_ratios),
    })
}

/// A full rollout of `cfg.num_envs × cfg.num_steps` random transitions over groups of widths
/// `dims` (observations in (−1, 1), unit-scale advantages).
pub fn random_rollout(
    cfg: &LearnBenchConfig,
    dims: &[usize],
    action_dim: usize,
    rng: &mut ChaCha8Rng,
) -> RolloutStorage {
    let mut s = RolloutStorage::new(cfg.num_steps, cfg.num_envs, action_dim, dims);
    let mut fill = |v: &mut [f32], scale: f32| {
        for x in v {
            *x = scale * rng.random_range(-1.0..1.0);
        }
    };
    for o in &mut s.obs {
        fill(std::sync::Arc::make_mut(o).as_mut_slice(), 1.0);
    }
    fill(&mut s.actions, 1.0);
    fill(&mut s.action_mean, 0.1);
    fill(&mut s.log_probs, 1.0);
    fill(&mut s.values, 1.0);
    fill(&mut s.returns, 1.0);
    fill(&mut s.advantages, 1.0);
    s.log_probs.iter_mut().for_each(|x| *x -= 18.0 * 0.92);
    while !s.is_full() {
        s.advance();
    }
    s
}

/// Median of a non-empty sample (mean of the two middle values for an even count); NaN if empty.
fn median(x: &[f64]) -> f64 {
    if x.is_empty() {
        return f64::NAN;
    }
    let mut v = x.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_benchmark_reports_every_field() {
        let cfg = LearnBenchConfig {
            num_envs: 16,
            num_steps: 4,
            inference_batch: 8,
            update_runs: 2,
            inference_runs: 3,
            ..Default::default()
        };
        let r = learn_benchmark(&cfg).unwrap();
        assert_eq!(r.transitions, 64);
        assert_eq!(r.minibatch_size, 16);
        assert_eq!(r.update_runs_s.len(), 2);
        assert_eq!(r.inference_runs_s.len(), 3);
        assert!(r.update_samples_per_s > 0.0 && r.inference_samples_per_s > 0.0);
        // A burst before the first timed run and after every timed run, for both parts.
        assert_eq!(r.gemm_runs_s.len(), GEMM_BURST * (2 + 1 + 3 + 1));
        assert!(r.update_to_gemm > 0.0 && r.update_to_gemm.is_finite());
        assert!(r.inference_to_gemm > 0.0 && r.inference_to_gemm.is_finite());
        assert!(
            serde_json::to_string(&r)
                .unwrap()
                .contains("update_samples_per_s")
        );
    }

    #[test]
    fn median_of_odd_and_even_samples() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&[]).is_nan());
    }
}

//! Proximal Policy Optimisation (clip version), with rsl_rl's defaults and loss.
//!
//! This file holds the whole PPO loss and update, and nothing else learns here:
//!
//! * the clipped surrogate `max(−A·r, −A·clip(r, 1 ± ε))` ([`surrogate_loss`]),
//! * the clipped value loss `max((V − R)², (V_old + clip(V − V_old, ±ε) − R)²)` ([`value_loss`]),
//! * the entropy bonus of the diagonal Gaussian,
//! * `loss = surrogate + c_v · value_loss − c_e · entropy`,
//! * the adaptive-KL learning-rate schedule ([`adapt_learning_rate`]): per minibatch, before the
//!   step, `lr ÷ 1.5` when `KL > 2·KL*`, `lr × 1.5` when `0 < KL < KL*/2`, kept in
//!   `[1e-5, 1e-2]`,
//! * a global gradient-norm clip (1.0) over actor and critic together, then [`Adam`].
//!
//! **Advantages are normalised once over the whole batch** (mean 0, std 1 over the valid
//! transitions), rsl_rl's default (`normalize_advantage_per_mini_batch = False`): with a few
//! minibatches per rollout the batch statistics are steadier and every minibatch sees the same
//! scale. Invalid transitions are left out of the minibatches altogether, so every loss is a
//! plain mean over the transitions that may be learned from.
//!
//! With **mirror augmentation** every minibatch is learned together with its mirror image
//! (observations and actions reflected left ↔ right by the env's maps), as rsl_rl's symmetry
//! option does for bipeds: the mirrored transitions reuse the advantages, returns, old values and
//! old log-probabilities of the originals (the policy is nearly symmetric, so its probability of
//! the mirrored action in the mirrored state is nearly the same), and the KL of the schedule is
//! measured on the originals only. Observations are stored normalised; the runner keeps the
//! normaliser symmetric, so mirroring a normalised row is mirroring the raw one.
//!
//! For a student (stage 2) the loss is `α · L_distill + β · (the PPO loss above)` with the
//! teacher's actions stored beside the rollout ([`Ppo::set_loss_weights`],
//! [`distillation`](super::distillation)); a teacher learns with α = 0, β = 1.
//!
//! A minibatch whose loss or gradient is NaN / inf is skipped (no parameter changes), counted in
//! [`UpdateStats::skipped_minibatches`], and reported once on stderr.

use std::ops::Range;
use std::sync::Arc;

use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor, Var};
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::distillation::{LossWeights, distillation_loss};
use super::shards::{ShardPools, combine_grads, shard_ranges};
use crate::collective::{Collective, Solo};
use crate::storage::RolloutStorage;
use crate::{Error, Result};
use dppo_nn::IndexedRows;
use dppo_nn::modules::GroupBatch;
use dppo_nn::modules::actor_critic::{
    ActorCritic, gaussian_entropy, gaussian_log_prob, gaussian_log_prob_masked,
};
use dppo_nn::optim::{Adam, AdamConfig, clip_coefficient, global_grad_norm};
use dppo_nn::util::{gather_rows_into, gather_rows_mirrored_into, with_f32_slice};
use dppo_vecenv::SignedPermutation;

/// The env's mirror maps in the policy's terms: one per input group (policy input order) and one
/// for the actions.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyMirror {
    /// Map of each input group.
    pub inputs: Vec<SignedPermutation>,
    /// Map of the actions.
    pub actions: SignedPermutation,
}

/// How the learning rate changes during training.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum LrSchedule {
    /// Adapted per minibatch to keep the KL divergence near `desired_kl`.
    #[default]
    Adaptive,
    /// Constant.
    Fixed,
}

/// PPO's hyper-parameters; defaults are rsl_rl's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// ε of the ratio clip (and of the value clip).
    pub clip_param: f64,
    /// Discount γ.
    pub gamma: f32,
    /// GAE λ.
    pub lambda: f32,
    /// Passes over the rollout per update.
    pub num_learning_epochs: usize,
    /// Minibatches per pass.
    pub num_mini_batches: usize,
    /// Initial learning rate.
    pub learning_rate: f64,
    /// Learning-rate schedule.
    pub schedule: LrSchedule,
    /// Target KL of the adaptive schedule.
    pub desired_kl: f64,
    /// Factor by which the adaptive schedule lowers / raises the learning rate.
    pub lr_factor: f64,
    /// Lower bound of the adaptive learning rate.
    pub min_learning_rate: f64,
    /// Upper bound of the adaptive learning rate.
    pub max_learning_rate: f64,
    /// Weight of the value loss.
    pub value_loss_coef: f64,
    /// Clip the value loss around the old values.
    pub use_clipped_value_loss: bool,
    /// Weight of the entropy bonus.
    pub entropy_coef: f64,
    /// Global gradient-norm clip; 0 disables.
    pub max_grad_norm: f64,
    /// Normalise advantages over the batch.
    pub normalize_advantage: bool,
    /// Adam's hyper-parameters.
    pub adam: AdamConfig,
    /// Learn from every minibatch and its left–right mirror image (rsl_rl's symmetry
    /// augmentation): needs an env that gives mirror maps.
    pub mirror_augmentation: bool,
    /// Leave the action entries an env reports as ignored (`StepOut::action_used`) out of the
    /// likelihood ratio. A gait-clock rate held between swings (`env.gait.phase_rate_per_swing`)
    /// acts at one step in ~20; its other samples would add only noise to every ratio and to
    /// the rate's gradient. No effect for envs that report none.
    pub mask_unused_actions: bool,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            clip_param: 0.2,
            gamma: 0.99,
            lambda: 0.95,
            num_learning_epochs: 5,
            num_mini_batches: 4,
            learning_rate: 1e-3,
            schedule: LrSchedule::Adaptive,
            desired_kl: 0.01,
            lr_factor: 1.5,
            min_learning_rate: 1e-5,
            max_learning_rate: 1e-2,
            value_loss_coef: 1.0,
            use_clipped_value_loss: true,
            entropy_coef: 0.01,
            max_grad_norm: 1.0,
            normalize_advantage: true,
            adam: AdamConfig::default(),
            mirror_augmentation: false,
            mask_unused_actions: true,
        }
    }
}

impl PpoConfig {
    /// Checks ranges.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: &str| Err(Error::Config(format!("ppo: {m}")));
        if self.num_learning_epochs == 0 || self.num_mini_batches == 0 {
            return bad("num_learning_epochs and num_mini_batches must be ≥ 1");
        }
        if !(0.0..=1.0).contains(&self.gamma) || !(0.0..=1.0).contains(&self.lambda) {
            return bad("gamma and lambda must lie in [0, 1]");
        }
        let positive = |x: f64| x.is_finite() && x > 0.0;
        if !positive(self.learning_rate)
            || self
                .min_learning_rate
                .partial_cmp(&self.max_learning_rate)
                .is_none_or(|o| o.is_gt())
        {
            return bad("learning rates must be > 0 with min ≤ max");
        }
        if !positive(self.clip_param) || self.lr_factor.is_nan() || self.lr_factor < 1.0 {
            return bad("clip_param must be > 0 and lr_factor ≥ 1");
        }
        Ok(())
    }
}

/// Means over the minibatches of one update.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    /// Clipped surrogate loss.
    pub surrogate_loss: f64,
    /// (Clipped) value loss.
    pub value_loss: f64,
    /// Policy entropy.
    pub entropy: f64,
    /// KL(old ‖ new), measured before each step.
    pub kl: f64,
    /// Gradient norm before clipping.
    pub grad_norm: f64,
    /// Learning rate after the update.
    pub learning_rate: f64,
    /// Minibatches skipped for a non-finite loss or gradient.
    pub skipped_minibatches: usize,
    /// Minibatch updates applied.
    pub minibatches: usize,
    /// Transitions learned from (valid ones).
    pub transitions: usize,
    /// The distillation term `‖π_teacher − π_student‖²` (0 without a teacher).
    #[serde(default)]
    pub distillation_loss: f64,
}

/// Clipped surrogate loss (to minimise): `mean(max(−A·r, −A·clip(r, 1−ε, 1+ε)))` with
/// `r = exp(log_prob − old_log_prob)`; all `[n]`.
pub fn surrogate_loss(
    log_prob: &Tensor,
    old_log_prob: &Tensor,
    advantages: &Tensor,
    clip: f64,
) -> Result<Tensor> {
    let ratio = log_prob.sub(old_log_prob)?.exp()?;
    let s = advantages.neg()?.mul(&ratio)?;
    let sc = advantages
        .neg()?
        .mul(&ratio.clamp(1.0 - clip, 1.0 + clip)?)?;
    Ok(s.maximum(&sc)?.mean_all()?)
}

/// Value loss: `mean((V − R)²)`, or with `clip = Some(ε)` rsl_rl's clipped form
/// `mean(max((V − R)², (V_old + clip(V − V_old, ±ε) − R)²))`; all `[n]`.
pub fn value_loss(
    values: &Tensor,
    old_values: &Tensor,
    returns: &Tensor,
    clip: Option<f64>,
) -> Result<Tensor> {
    let l = values.sub(returns)?.sqr()?;
    Ok(match clip {
        None => l.mean_all()?,
        Some(c) => {
            let vc = old_values.add(&values.sub(old_values)?.clamp(-c, c)?)?;
            let lc = vc.sub(returns)?.sqr()?;
            l.maximum(&lc)?.mean_all()?
        }
    })
}

/// Mean over rows of KL(old ‖ new) between diagonal Gaussians with state-independent `log σ`:
/// `Σ_j [ln(σ_j/σ_old,j) + (σ_old,j² + (μ_old − μ)²) / (2σ_j²) − ½]`, as rsl_rl computes it.
/// `old_mean` and `mean` are `[n × action_dim]`.
pub fn kl_diag_gaussian(
    old_mean: &[f32],
    old_log_std: &[f32],
    mean: &[f32],
    log_std: &[f32],
) -> f64 {
    let a = log_std.len();
    let n = mean.len() / a.max(1);
    if n == 0 {
        return 0.0;
    }
    let mut total = 0.0f64;
    let mut konst = 0.0f64;
    let inv2var: Vec<f64> = log_std
        .iter()
        .map(|&l| 0.5 * (-2.0 * l as f64).exp())
        .collect();
    for j in 0..a {
        let (l, lo) = (log_std[j] as f64, old_log_std[j] as f64);
        konst += l - lo + (2.0 * lo).exp() * inv2var[j] - 0.5;
    }
    for (mo, m) in old_mean.chunks_exact(a).zip(mean.chunks_exact(a)) {
        for j in 0..a {
            let d = (mo[j] - m[j]) as f64;
            total += d * d * inv2var[j];
        }
    }
    konst + total / n as f64
}

/// rsl_rl's adaptive schedule: `lr / factor` if `kl > 2·desired`, `lr · factor` if
/// `0 < kl < desired / 2`, clamped to `[min, max]`.
pub fn adapt_learning_rate(lr: f64, kl: f64, cfg: &PpoConfig) -> f64 {
    if kl > cfg.desired_kl * 2.0 {
        (lr / cfg.lr_factor).max(cfg.min_learning_rate)
    } else if kl < cfg.desired_kl / 2.0 && kl > 0.0 {
        (lr * cfg.lr_factor).min(cfg.max_learning_rate)
    } else {
        lr
    }
}

/// Preallocated minibatch gather buffers. The observation tensors are written in place from
/// minibatch to minibatch: a history minibatch is 86 MB, which freshly allocated would be
/// mapped and page-faulted in every time.
#[derive(Clone, Debug, Default)]
struct Minibatch {
    obs: Vec<Option<Tensor>>,
    actions: Vec<f32>,
    old_mean: Vec<f32>,
    old_log_prob: Vec<f32>,
    old_values: Vec<f32>,
    returns: Vec<f32>,
    advantages: Vec<f32>,
    mean: Vec<f32>,
    teacher_actions: Vec<f32>,
    action_mask: Vec<f32>,
}

/// The PPO learner: optimiser, learning rate and update loop.
#[derive(Debug)]
pub struct Ppo {
    cfg: PpoConfig,
    optimizer: Adam,
    learning_rate: f64,
    indices: Vec<u32>,
    mb: Minibatch,
    mirror: Option<PolicyMirror>,
    weights: LossWeights,
    warned_non_finite: bool,
    shard_pools: ShardPools,
    indexed_reads: bool,
    comm: Arc<dyn Collective>,
}

impl Ppo {
    /// A learner for the parameters of `policy`.
    pub fn new(cfg: PpoConfig, policy: &ActorCritic) -> Result<Self> {
        cfg.validate()?;
        let optimizer = Adam::new(policy.params().vars(), cfg.adam.clone())?;
        let learning_rate = cfg.learning_rate;
        Ok(Self {
            cfg,
            optimizer,
            learning_rate,
            indices: Vec::new(),
            mb: Minibatch::default(),
            mirror: None,
            weights: LossWeights::PPO_ONLY,
            warned_non_finite: false,
            shard_pools: ShardPools::default(),
            indexed_reads: true,
            comm: Arc::new(Solo),
        })
    }

    /// The ranks this learner trains with ([`Solo`] unless set): each minibatch's gradient,
    /// KL and finiteness are summed over them, so every rank takes the same step.
    pub fn set_collective(&mut self, comm: Arc<dyn Collective>) {
        self.comm = comm;
    }

    /// The hyper-parameters.
    pub fn config(&self) -> &PpoConfig {
        &self.cfg
    }

    /// The mirror maps it augments with, when [`PpoConfig::mirror_augmentation`] is on.
    pub fn mirror(&self) -> Option<&PolicyMirror> {
        self.mirror
            .as_ref()
            .filter(|_| self.cfg.mirror_augmentation)
    }

    /// Sets the mirror maps that [`PpoConfig::mirror_augmentation`] learns with.
    pub fn set_mirror(&mut self, mirror: Option<PolicyMirror>) {
        self.mirror = mirror;
    }

    /// Sets α and β of `α · L_distill + β · L_PPO` (PPO alone by default). With α > 0 the
    /// rollout storage must hold the teacher's actions.
    pub fn set_loss_weights(&mut self, weights: LossWeights) {
        self.weights = weights;
    }

    /// α and β.
    pub fn loss_weights(&self) -> LossWeights {
        self.weights
    }

    /// Whether minibatches hand the groups that only encoders read to the policy as
    /// rows of the rollout, read in place (on by default), instead of gathered copies. The two
    /// give the same update bit for bit; off is there to measure the difference.
    pub fn set_indexed_reads(&mut self, on: bool) {
        self.indexed_reads = on;
    }

    /// The current learning rate.
    pub fn learning_rate(&self) -> f64 {
        self.learning_rate
    }

    /// Sets the learning rate (e.g. restored from a checkpoint).
    pub fn set_learning_rate(&mut self, lr: f64) {
        self.learning_rate = lr;
    }

    /// The optimiser (its state is saved with checkpoints).
    pub fn optimizer(&self) -> &Adam {
        &self.optimizer
    }

    /// Mutable optimiser, to restore its state.
    pub fn optimizer_mut(&mut self) -> &mut Adam {
        &mut self.optimizer
    }

    /// Normalises the advantages of the valid transitions of `storage` in place.
    fn normalize_advantages(storage: &mut RolloutStorage, valid: &[u32]) {
        let n = valid.len();
        if n < 2 {
            return;
        }
        let mean = valid
            .iter()
            .map(|&i| storage.advantages[i as usize] as f64)
            .sum::<f64>()
            / n as f64;
        let var = valid
            .iter()
            .map(|&i| {
                let d = storage.advantages[i as usize] as f64 - mean;
                d * d
            })
            .sum::<f64>()
            / (n - 1) as f64;
        let inv = 1.0 / (var.sqrt() + 1e-8);
        for &i in valid {
            let a = &mut storage.advantages[i as usize];
            *a = ((*a as f64 - mean) * inv) as f32;
        }
    }

    /// Runs the epochs × minibatches of one update over a full `storage` whose returns are
    /// computed; minibatch order comes from `rng`.
    pub fn update(
        &mut self,
        policy: &ActorCritic,
        storage: &mut RolloutStorage,
        rng: &mut ChaCha8Rng,
    ) -> Result<UpdateStats> {
        let mut indices = std::mem::take(&mut self.indices);
        storage.valid_indices(&mut indices);
        let n = indices.len();
        let mut stats = UpdateStats {
            transitions: n,
            ..Default::default()
        };
        if self.cfg.normalize_advantage {
            Self::normalize_advantages(storage, &indices);
        }
        let nmb = self.cfg.num_mini_batches.min(n.max(1));
        for _ in 0..self.cfg.num_learning_epochs {
            indices.shuffle(rng);
            for b in 0..nmb {
                let mb = &indices[b * n / nmb..(b + 1) * n / nmb];
                if mb.is_empty() {
                    continue;
                }
                self.minibatch_step(policy, storage, mb, &mut stats)?;
            }
        }
        self.indices = indices;
        let k = stats.minibatches.max(1) as f64;
        stats.surrogate_loss /= k;
        stats.value_loss /= k;
        stats.entropy /= k;
        stats.kl /= k;
        stats.grad_norm /= k;
        stats.distillation_loss /= k;
        stats.learning_rate = self.learning_rate;
        Ok(stats)
    }

    /// The minibatch `mb` of `storage`: every group the policy reads through encoders only as
    /// indexed rows of the rollout (read in place), the others gathered into tensors, and the
    /// per-transition buffers of [`Minibatch`].
    fn gather(
        &mut self,
        policy: &ActorCritic,
        storage: &RolloutStorage,
        mb: &[u32],
    ) -> Result<Vec<GroupBatch>> {
        let a = storage.action_dim();
        let mirror = if self.cfg.mirror_augmentation {
            Some(self.mirror.as_ref().ok_or_else(|| {
                Error::Config(
                    "ppo.mirror_augmentation is on but the env gives no mirror maps".into(),
                )
            })?)
        } else {
            None
        };
        let m = &mut self.mb;
        m.obs.resize(storage.group_dims().len(), None);
        let mut picks: Option<Arc<[u32]>> = None;
        let inputs = storage
            .group_dims()
            .iter()
            .enumerate()
            .zip(&mut m.obs)
            .zip(&storage.obs)
            .map(|(((g, &d), slot), src)| {
                if self.indexed_reads && policy.reads_indexed(g) {
                    // A gathered copy would be written once more and read back: the history's
                    // is the largest buffer of the update (86 MB for a minibatch of 6144).
                    *slot = None;
                    let picks = picks.get_or_insert_with(|| Arc::from(mb)).clone();
                    let mirror = mirror.map(|mi| Arc::new(mi.inputs[g].clone()));
                    let rows = IndexedRows::new(src.clone(), d, picks, mirror)?;
                    return Ok(GroupBatch::Indexed(rows));
                }
                Ok(GroupBatch::Tensor(match mirror {
                    Some(mi) => gather_rows_mirrored_into(slot, src, mb, &mi.inputs[g])?.clone(),
                    None => gather_rows_into(slot, src, mb, d)?.clone(),
                }))
            })
            .collect::<Result<Vec<_>>>()?;
        // With the mirror, every per-transition quantity is laid out twice: originals, then
        // their mirror images (which share advantages, returns and old values / log-probs).
        let copies = 1 + mirror.is_some() as usize;
        let rows = |dst: &mut Vec<f32>, src: &[f32], w: usize, copies: usize| {
            dst.resize(copies * mb.len() * w, 0.0);
            for c in 0..copies {
                let at = c * mb.len() * w;
                for (r, &i) in mb.iter().enumerate() {
                    let i = i as usize;
                    dst[at + r * w..at + (r + 1) * w].copy_from_slice(&src[i * w..(i + 1) * w]);
                }
            }
        };
        rows(&mut m.actions, &storage.actions, a, 1);
        let masked = !storage.action_mask.is_empty();
        if masked {
            rows(&mut m.action_mask, &storage.action_mask, a, 1);
        }
        rows(&mut m.old_mean, &storage.action_mean, a, 1);
        rows(&mut m.old_log_prob, &storage.log_probs, 1, copies);
        rows(&mut m.old_values, &storage.values, 1, copies);
        rows(&mut m.returns, &storage.returns, 1, copies);
        rows(&mut m.advantages, &storage.advantages, 1, copies);
        let distill = self.weights.distill > 0.0;
        if distill {
            if storage.teacher_actions.len() != storage.actions.len() {
                return Err(Error::Config(
                    "the loss has a distillation term but the rollout holds no teacher actions"
                        .into(),
                ));
            }
            rows(&mut m.teacher_actions, &storage.teacher_actions, a, 1);
        }
        if let Some(mi) = mirror {
            let n = mb.len() * a;
            for (on, buf) in [(true, &mut m.actions), (distill, &mut m.teacher_actions)] {
                if on {
                    buf.resize(2 * n, 0.0);
                    let (orig, mirrored) = buf.split_at_mut(n);
                    mi.actions.apply_rows(orig, mirrored);
                }
            }
            if masked {
                // A mirrored entry was used where its source was (no sign: it is a flag).
                m.action_mask.resize(2 * n, 0.0);
                let (orig, mirrored) = m.action_mask.split_at_mut(n);
                for (o, src) in mirrored.chunks_exact_mut(a).zip(orig.chunks_exact(a)) {
                    for (x, &j) in o.iter_mut().zip(&mi.actions.src) {
                        *x = src[j];
                    }
                }
            }
        }
        Ok(inputs)
    }

    fn minibatch_step(
        &mut self,
        policy: &ActorCritic,
        storage: &RolloutStorage,
        mb: &[u32],
        stats: &mut UpdateStats,
    ) -> Result<()> {
        let inputs = self.gather(policy, storage, mb)?;
        // Rows learned from: the minibatch, and its mirror image when augmenting.
        let n = inputs[0].rows()?;
        let originals = mb.len();
        let a = storage.action_dim();
        let ranges = shard_ranges(n, ShardPools::shards_for(n));
        let masked = !storage.action_mask.is_empty();
        self.shard_pools.ensure(ranges.len())?;
        let outs = self.shard_pools.run(&ranges, |rows| {
            self.shard_loss(policy, &inputs, a, masked, rows)
        })?;
        let weights: Vec<f64> = ranges.iter().map(|r| r.len() as f64 / n as f64).collect();
        let weighted = |f: &dyn Fn(&ShardOut) -> f64| -> f64 {
            outs.iter().zip(&weights).map(|(o, w)| w * f(o)).sum()
        };

        // KL of the policy before this step (on the original rows), and the learning rate for it.
        let mut mean_buf = std::mem::take(&mut self.mb.mean);
        mean_buf.resize(n * a, 0.0);
        for (o, r) in outs.iter().zip(&ranges) {
            dppo_nn::util::copy_to_slice(&o.mean, &mut mean_buf[r.start * a..r.end * a])?;
        }
        let kl = with_f32_slice(policy.log_std(), |ls| {
            kl_diag_gaussian(
                &self.mb.old_mean,
                &storage.log_std,
                &mean_buf[..originals * a],
                ls,
            )
        })?;
        self.mb.mean = mean_buf;

        let mut loss_v = weighted(&|o| o.loss);
        let (mut surrogate, mut vloss, mut entropy) = (
            weighted(&|o| o.surrogate),
            weighted(&|o| o.value_loss),
            weighted(&|o| o.entropy),
        );
        let mut distill = outs[0]
            .distillation
            .is_some()
            .then(|| weighted(&|o| o.distillation.unwrap_or(0.0)));
        let mut skip = !loss_v.is_finite() || outs.iter().any(|o| o.grads.is_none());
        let mut kl = kl;
        // Over ranks: row-weighted means of the KL and the losses, and a skip if any rank's
        // gradient is not finite; then (below) the row-weighted mean gradient.
        let mut share = 1.0;
        if self.comm.size() > 1 {
            let rows = originals as f64;
            let finite = |x: f64| if x.is_finite() { x } else { 0.0 };
            let mut sums = [
                rows,
                f64::from(u8::from(skip || !kl.is_finite())),
                rows * finite(kl),
                rows * finite(loss_v),
                rows * finite(surrogate),
                rows * finite(vloss),
                rows * finite(entropy),
                rows * finite(distill.unwrap_or(0.0)),
            ];
            self.comm.sum_f64(&mut sums);
            let total = sums[0].max(1.0);
            skip = sums[1] > 0.0;
            (kl, loss_v, surrogate, vloss, entropy) = (
                sums[2] / total,
                sums[3] / total,
                sums[4] / total,
                sums[5] / total,
                sums[6] / total,
            );
            distill = distill.map(|_| sums[7] / total);
            share = rows / total;
        }
        if self.cfg.schedule == LrSchedule::Adaptive && kl.is_finite() {
            self.learning_rate = adapt_learning_rate(self.learning_rate, kl, &self.cfg);
        }
        let mut norm = 0.0;
        let grads = if skip {
            None
        } else {
            let stores = outs.into_iter().filter_map(|o| o.grads).collect();
            let mut g = combine_grads(stores, &weights, self.optimizer.vars())?;
            if self.comm.size() > 1 {
                sum_over_ranks(&*self.comm, &mut g, self.optimizer.vars(), share)?;
            }
            Some(g)
        };
        if let Some(g) = &grads {
            norm = global_grad_norm(self.optimizer.vars(), g)?;
            skip = !norm.is_finite();
        }
        if skip {
            stats.skipped_minibatches += 1;
            if !self.warned_non_finite {
                self.warned_non_finite = true;
                eprintln!(
                    "dppo-rl: warning: non-finite PPO loss or gradient (loss = {loss_v}); skipping that minibatch \
                     (further ones are counted in the stats, not reported)"
                );
            }
            return Ok(());
        }
        let coef = if self.cfg.max_grad_norm > 0.0 {
            clip_coefficient(norm, self.cfg.max_grad_norm)
        } else {
            1.0
        };
        self.optimizer.step(
            grads.as_ref().expect("grads present"),
            self.learning_rate,
            coef,
        )?;
        stats.minibatches += 1;
        stats.surrogate_loss += surrogate;
        stats.value_loss += vloss;
        stats.entropy += entropy;
        stats.kl += kl;
        stats.grad_norm += norm;
        if let Some(d) = distill {
            stats.distillation_loss += d;
        }
        Ok(())
    }

    /// Forward, loss and backward over rows `rows` of the gathered minibatch: each loss is the
    /// mean over those rows (see [`shards`](super::shards)).
    fn shard_loss(
        &self,
        policy: &ActorCritic,
        inputs: &[GroupBatch],
        a: usize,
        masked: bool,
        rows: Range<usize>,
    ) -> Result<ShardOut> {
        let dev = Device::Cpu;
        let len = rows.len();
        let x = inputs
            .iter()
            .map(|t| t.narrow(rows.start, len))
            .collect::<dppo_nn::Result<Vec<_>>>()?;
        let mean = policy.action_mean_batch(&x)?;
        let values = policy.value_batch(&x)?;
        let log_std = policy.log_std();
        let m = &self.mb;
        let actions = Tensor::from_slice(per_row(&m.actions, a, &rows), (len, a), &dev)?;
        let old_lp = Tensor::from_slice(per_row(&m.old_log_prob, 1, &rows), len, &dev)?;
        let old_v = Tensor::from_slice(per_row(&m.old_values, 1, &rows), len, &dev)?;
        let ret = Tensor::from_slice(per_row(&m.returns, 1, &rows), len, &dev)?;
        let adv = Tensor::from_slice(per_row(&m.advantages, 1, &rows), len, &dev)?;

        let lp = if masked {
            let used = Tensor::from_slice(per_row(&m.action_mask, a, &rows), (len, a), &dev)?;
            gaussian_log_prob_masked(&actions, &mean, log_std, &used)?
        } else {
            gaussian_log_prob(&actions, &mean, log_std)?
        };
        let surrogate = surrogate_loss(&lp, &old_lp, &adv, self.cfg.clip_param)?;
        let vclip = self
            .cfg
            .use_clipped_value_loss
            .then_some(self.cfg.clip_param);
        let vloss = value_loss(&values, &old_v, &ret, vclip)?;
        let entropy = gaussian_entropy(log_std)?;
        let ppo_loss = ((&surrogate + (&vloss * self.cfg.value_loss_coef)?)?
            - (&entropy * self.cfg.entropy_coef)?)?;
        let w = self.weights;
        let (loss, distill) = if w.distill > 0.0 {
            let teacher =
                Tensor::from_slice(per_row(&m.teacher_actions, a, &rows), (len, a), &dev)?;
            let d = distillation_loss(&mean, &teacher)?;
            (((&d * w.distill)? + (&ppo_loss * w.ppo)?)?, Some(d))
        } else if w.ppo != 1.0 {
            ((&ppo_loss * w.ppo)?, None)
        } else {
            (ppo_loss, None)
        };

        let loss_v = loss.to_scalar::<f32>()?;
        let grads = if loss_v.is_finite() {
            Some(loss.backward()?)
        } else {
            None
        };
        Ok(ShardOut {
            loss: loss_v as f64,
            surrogate: surrogate.to_scalar::<f32>()? as f64,
            value_loss: vloss.to_scalar::<f32>()? as f64,
            entropy: entropy.to_scalar::<f32>()? as f64,
            distillation: distill
                .map(|d| d.to_scalar::<f32>().map(f64::from))
                .transpose()?,
            grads,
            mean,
        })
    }
}

/// Rows `rows` of a buffer laid out `w` values per row.
fn per_row<'a>(v: &'a [f32], w: usize, rows: &Range<usize>) -> &'a [f32] {
    &v[rows.start * w..rows.end * w]
}

/// What one shard of a minibatch gives back: its losses (means over its rows), its gradients
/// (none when its loss is not finite) and the policy's action means on its rows.
struct ShardOut {
    loss: f64,
    surrogate: f64,
    value_loss: f64,
    entropy: f64,
    distillation: Option<f64>,
    grads: Option<GradStore>,
    mean: Tensor,
}

/// `grads ← Σ_ranks share_r · grads_r` for every var that has a gradient (the same vars on
/// every rank: one network, one loss), as one sum over ranks of all of them flattened.
fn sum_over_ranks(
    comm: &dyn Collective,
    grads: &mut GradStore,
    vars: &[Var],
    share: f64,
) -> Result<()> {
    let present: Vec<&Var> = vars
        .iter()
        .filter(|v| grads.get(v.as_tensor()).is_some())
        .collect();
    let mut flat = Vec::new();
    for v in &present {
        let g = grads.get(v.as_tensor()).expect("present");
        with_f32_slice(&g.flatten_all()?, |s| {
            flat.extend(s.iter().map(|&x| (x as f64 * share) as f32))
        })?;
    }
    comm.sum_f32(&mut flat);
    let mut at = 0;
    for v in present {
        let dims = v.as_tensor().dims().to_vec();
        let n: usize = dims.iter().product();
        let t = Tensor::from_slice(&flat[at..at + n], dims.as_slice(), &Device::Cpu)?;
        grads.insert(v.as_tensor(), t);
        at += n;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::DType;
    use dppo_nn::modules::testing::{assert_grads_match_fd, random_tensor};
    use rand::SeedableRng;

    fn t(v: &[f64]) -> Tensor {
        Tensor::new(v, &Device::Cpu).unwrap()
    }

    #[test]
    fn surrogate_loss_matches_hand_values() {
        // ratios e^{0.5} ≈ 1.6487 (clipped to 1.2), e^{−0.5} ≈ 0.6065 (clipped to 0.8), 1.1, 1.1
        let lp = t(&[0.5, -0.5, 1.1f64.ln(), 1.1f64.ln()]);
        let old = t(&[0.0; 4]);
        let adv = t(&[1.0, 1.0, -2.0, 2.0]);
        let l = surrogate_loss(&lp, &old, &adv, 0.2)
            .unwrap()
            .to_scalar::<f64>()
            .unwrap();
        // sample 0: A>0, r>1+ε → −A·1.2 = −1.2 (max of −1.6487, −1.2)
        // sample 1: A>0, r<1−ε → −A·r = −0.6065 (max of −0.6065, −0.8)
        // sample 2: A<0, r=1.1 → 2.2;  sample 3: A>0, r=1.1 → −2.2
        let want = (-1.2 + -(-0.5f64).exp() + 2.2 - 2.2) / 4.0;
        assert!((l - want).abs() < 1e-12, "{l} vs {want}");
    }

    #[test]
    fn clipped_value_loss_matches_hand_values() {
        let v = t(&[1.0, 0.0, 2.0]);
        let old = t(&[0.5, 0.5, 1.9]);
        let ret = t(&[3.0, -1.0, 2.5]);
        // sample 0: unclipped (1−3)² = 4; clipped V = 0.5 + 0.2 = 0.7 → (0.7−3)² = 5.29 → 5.29
        // sample 1: unclipped 1; clipped 0.5 − 0.2 = 0.3 → 1.69 → 1.69
        // sample 2: |V − V_old| = 0.1 inside: 0.25 both
        let l = value_loss(&v, &old, &ret, Some(0.2))
            .unwrap()
            .to_scalar::<f64>()
            .unwrap();
        assert!((l - (5.29 + 1.69 + 0.25) / 3.0).abs() < 1e-12, "{l}");
        let u = value_loss(&v, &old, &ret, None)
            .unwrap()
            .to_scalar::<f64>()
            .unwrap();
        assert!((u - (4.0 + 1.0 + 0.25) / 3.0).abs() < 1e-12);
    }

    #[test]
    fn entropy_matches_closed_form() {
        let e = gaussian_entropy(&t(&[0.0, 0.0]))
            .unwrap()
            .to_scalar::<f64>()
            .unwrap();
        // one standard normal has entropy ½ ln(2πe) ≈ 1.4189385
        assert!((e - 2.0 * 1.418_938_533_204_672_7).abs() < 1e-12);
    }

    #[test]
    fn loss_gradients_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        // Values away from the clip kinks: ratios near 1, value moves < ε.
        let lp = (random_tensor(&[6], DType::F64, &mut rng) * 0.1).unwrap();
        let old = (random_tensor(&[6], DType::F64, &mut rng) * 0.05).unwrap();
        let adv = random_tensor(&[6], DType::F64, &mut rng);
        let v = random_tensor(&[6], DType::F64, &mut rng);
        let vo = (&v + 0.05).unwrap();
        let ret = random_tensor(&[6], DType::F64, &mut rng);
        assert_grads_match_fd(&[lp, v], |x| {
            let s = surrogate_loss(&x[0], &old, &adv, 0.2).unwrap();
            let l = value_loss(&x[1], &vo, &ret, Some(0.2)).unwrap();
            Ok((s + l)?)
        });
        // Far outside the clip the surrogate has no gradient.
        let lp = t(&[1.0]);
        let var = candle_core::Var::from_tensor(&lp).unwrap();
        let g = surrogate_loss(var.as_tensor(), &t(&[0.0]), &t(&[1.0]), 0.2)
            .unwrap()
            .backward()
            .unwrap();
        assert_eq!(
            g.get(var.as_tensor()).unwrap().to_vec1::<f64>().unwrap(),
            vec![0.0]
        );
    }

    #[test]
    fn kl_schedule_follows_rsl_rl() {
        let cfg = PpoConfig::default();
        assert!((adapt_learning_rate(1e-3, 0.03, &cfg) - 1e-3 / 1.5).abs() < 1e-15);
        assert!((adapt_learning_rate(1e-3, 0.001, &cfg) - 1.5e-3).abs() < 1e-15);
        assert_eq!(adapt_learning_rate(1e-3, 0.01, &cfg), 1e-3);
        assert_eq!(
            adapt_learning_rate(1e-3, 0.0, &cfg),
            1e-3,
            "zero KL leaves lr alone"
        );
        assert_eq!(adapt_learning_rate(1.2e-5, 1.0, &cfg), 1e-5, "floor");
        assert_eq!(adapt_learning_rate(9e-3, 1e-4, &cfg), 1e-2, "ceiling");
        // Exactly 2·KL* is not "above", exactly KL*/2 is not "below".
        assert_eq!(adapt_learning_rate(1e-3, 0.02, &cfg), 1e-3);
        assert_eq!(adapt_learning_rate(1e-3, 0.005, &cfg), 1e-3);
    }

    #[test]
    fn kl_matches_hand_value() {
        // one action dim, σ_old = 1, σ = e^{0.5}; means differ by 1 on row 0 and 0 on row 1
        let kl = kl_diag_gaussian(&[1.0, 0.0], &[0.0], &[0.0, 0.0], &[0.5]);
        let s2 = 1f64.exp();
        let want = 0.5 + (1.0 + 0.5) / (2.0 * s2) - 0.5;
        assert!((kl - want).abs() < 1e-7, "{kl} vs {want}");
        assert_eq!(
            kl_diag_gaussian(&[0.3, 0.2], &[0.1], &[0.3, 0.2], &[0.1]),
            0.0
        );
    }

    /// A rollout of `envs` envs over one `[proprio]` group of width 3, random contents.
    fn random_storage(envs: usize, rng: &mut ChaCha8Rng) -> RolloutStorage {
        use rand::Rng;
        let mut s = RolloutStorage::new(2, envs, 2, &[3]);
        let mut fill = |v: &mut [f32]| v.iter_mut().for_each(|x| *x = rng.random_range(-1.0..1.0));
        fill(Arc::make_mut(&mut s.obs[0]).as_mut_slice());
        fill(&mut s.actions);
        fill(&mut s.action_mean);
        fill(&mut s.log_probs);
        fill(&mut s.values);
        fill(&mut s.returns);
        fill(&mut s.advantages);
        while !s.is_full() {
            s.advance();
        }
        s
    }

    #[test]
    fn mirror_augmentation_learns_as_if_the_mirror_images_were_in_the_batch() {
        mirror_augmentation_matches_the_doubled_batch(
            SignedPermutation {
                src: vec![0, 1],
                sign: vec![1.0, -1.0],
            },
            false,
        );
    }

    #[test]
    fn a_mirrored_action_mask_follows_its_entries() {
        // The two action entries swap under the mirror, and one in three is ignored.
        mirror_augmentation_matches_the_doubled_batch(
            SignedPermutation {
                src: vec![1, 0],
                sign: vec![1.0, -1.0],
            },
            true,
        );
    }

    /// One update with mirror augmentation equals one on the batch with its mirror images
    /// written in as more envs (with `masked`, under an action mask).
    fn mirror_augmentation_matches_the_doubled_batch(actions: SignedPermutation, masked: bool) {
        use dppo_nn::modules::{ActorCriticConfig, NetworkConfig, layers::Activation};
        use dppo_vecenv::{EnvSpec, ObsGroupSpec};
        let spec = EnvSpec {
            num_envs: 4,
            action_dim: 2,
            obs_groups: vec![ObsGroupSpec {
                name: "proprio".into(),
                dim: 3,
            }],
            step_dt: 0.02,
            max_episode_steps: 10,
            mirror: None,
        };
        let net = ActorCriticConfig {
            actor: NetworkConfig::mlp(&["proprio"], &[8], Activation::Elu),
            critic: NetworkConfig::mlp(&["proprio"], &[8], Activation::Elu),
            init_noise_std: 1.0,
            actor_output_init_scale: 1.0,
        };
        let mirror = PolicyMirror {
            inputs: vec![SignedPermutation {
                src: vec![1, 0, 2],
                sign: vec![1.0, 1.0, -1.0],
            }],
            actions,
        };
        let cfg = PpoConfig {
            num_learning_epochs: 1,
            num_mini_batches: 1,
            schedule: LrSchedule::Fixed,
            normalize_advantage: false,
            ..Default::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut batch = random_storage(4, &mut rng);
        if masked {
            batch.action_mask = (0..batch.actions.len())
                .map(|i| if i % 3 == 0 { 0.0 } else { 1.0 })
                .collect();
        }
        // The same batch with the mirror images written in as four more envs.
        let mut doubled = RolloutStorage::new(2, 8, 2, &[3]);
        if masked {
            doubled.action_mask = vec![1.0; doubled.actions.len()];
        }
        for t in 0..2 {
            for e in 0..8 {
                let (src, dst) = ((t * 4 + e % 4) as usize, (t * 8 + e) as usize);
                let m = e >= 4;
                let obs = &batch.obs[0][src * 3..src * 3 + 3];
                let act = &batch.actions[src * 2..src * 2 + 2];
                if m {
                    mirror.inputs[0].apply(
                        obs,
                        &mut Arc::make_mut(&mut doubled.obs[0])[dst * 3..dst * 3 + 3],
                    );
                    mirror
                        .actions
                        .apply(act, &mut doubled.actions[dst * 2..dst * 2 + 2]);
                } else {
                    Arc::make_mut(&mut doubled.obs[0])[dst * 3..dst * 3 + 3].copy_from_slice(obs);
                    doubled.actions[dst * 2..dst * 2 + 2].copy_from_slice(act);
                }
                doubled.action_mean[dst * 2..dst * 2 + 2]
                    .copy_from_slice(&batch.action_mean[src * 2..src * 2 + 2]);
                if masked {
                    let used = &batch.action_mask[src * 2..src * 2 + 2];
                    for j in 0..2 {
                        let from = if m { mirror.actions.src[j] } else { j };
                        doubled.action_mask[dst * 2 + j] = used[from];
                    }
                }
                doubled.log_probs[dst] = batch.log_probs[src];
                doubled.values[dst] = batch.values[src];
                doubled.returns[dst] = batch.returns[src];
                doubled.advantages[dst] = batch.advantages[src];
            }
        }
        while !doubled.is_full() {
            doubled.advance();
        }
        let params_after = |storage: &mut RolloutStorage, augment: bool| {
            let policy =
                ActorCritic::new(&net, &spec, DType::F32, &mut ChaCha8Rng::seed_from_u64(9))
                    .unwrap();
            let mut ppo = Ppo::new(
                PpoConfig {
                    mirror_augmentation: augment,
                    ..cfg.clone()
                },
                &policy,
            )
            .unwrap();
            ppo.set_mirror(Some(mirror.clone()));
            ppo.update(&policy, storage, &mut ChaCha8Rng::seed_from_u64(1))
                .unwrap();
            policy
                .params()
                .vars()
                .iter()
                .flat_map(|v| {
                    v.as_tensor()
                        .flatten_all()
                        .unwrap()
                        .to_vec1::<f32>()
                        .unwrap()
                })
                .collect::<Vec<f32>>()
        };
        let augmented = params_after(&mut batch, true);
        let explicit = params_after(&mut doubled, false);
        let plain = params_after(&mut batch.clone(), false);
        let diff = |a: &[f32], b: &[f32]| {
            a.iter()
                .zip(b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f32::max)
        };
        assert!(
            diff(&augmented, &explicit) < 1e-6,
            "{}",
            diff(&augmented, &explicit)
        );
        assert!(
            diff(&augmented, &plain) > 1e-4,
            "the mirror images change the update"
        );
    }
}

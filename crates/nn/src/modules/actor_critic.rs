//! The actor (a diagonal-Gaussian policy) and the critic, each a [`Network`] over the
//! observation groups its config names.
//!
//! A network's input is `[raw groups…, scan latent, history latent]`: the raw groups (e.g.
//! `proprio`, `privileged`) are concatenated as they are, the scan group (e.g. `scan_clean` for
//! the teacher, `scan` for the student) goes through a [`ScanEncoder`], the history group
//! through a [`HistoryEncoder`], and an MLP (512-256-128 ELU by default) maps the concatenation
//! to the action mean (actor) or the value (critic). Both encoders are optional per network, so
//! the paper's actor (proprio + clean scan + history), its critic (proprio + clean scan +
//! privileged, no history) and a blind MLP for a toy task are the same type with different
//! configs. Actor and critic share nothing (as in rsl_rl), each has its own encoders.
//!
//! The policy's standard deviation is state-independent: one learned `log_std` per action
//! dimension (`actor.log_std`, initialised to `ln(init_noise_std)`). The Gaussian log-density
//! and entropy used by PPO live here beside it.

use candle_core::{DType, Tensor};
use dppo_vecenv::EnvSpec;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::encoders::{HistoryEncoder, HistoryEncoderConfig, ScanEncoder, ScanEncoderConfig};
use super::group_batch::GroupBatch;
use super::layers::{Activation, Mlp};
use super::params::ParamStore;
use crate::{Error, Result};

/// `0.5 · ln(2π)`.
pub const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

/// Which observation groups feed one network, and its sizes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkConfig {
    /// Groups fed to the MLP as they are, concatenated in this order.
    pub groups: Vec<String>,
    /// Group passed through the scan encoder (`scan_clean`, `scan`); `""` for none.
    pub scan_group: String,
    /// Group passed through the history encoder (`history`); `""` for none.
    pub history_group: String,
    /// Hidden widths of the MLP.
    pub hidden: Vec<usize>,
    /// Activation between MLP layers.
    pub activation: Activation,
    /// Shape of the scan encoder (used when `scan_group` is set).
    pub scan_encoder: ScanEncoderConfig,
    /// Shape of the history encoder (used when `history_group` is set).
    pub history_encoder: HistoryEncoderConfig,
}

impl NetworkConfig {
    /// The paper's teacher actor: `proprio` + `scan_clean` (encoded) + `history` (encoded).
    pub fn teacher_actor() -> Self {
        Self {
            groups: vec!["proprio".into()],
            scan_group: "scan_clean".into(),
            history_group: "history".into(),
            hidden: vec![512, 256, 128],
            activation: Activation::Elu,
            scan_encoder: ScanEncoderConfig::default(),
            history_encoder: HistoryEncoderConfig::default(),
        }
    }

    /// The paper's critic: `proprio` + `privileged` + `scan_clean` (encoded), no history.
    pub fn teacher_critic() -> Self {
        Self {
            groups: vec!["proprio".into(), "privileged".into()],
            history_group: String::new(),
            ..Self::teacher_actor()
        }
    }

    /// A plain MLP over `groups`, no encoders.
    pub fn mlp(groups: &[&str], hidden: &[usize], activation: Activation) -> Self {
        Self {
            groups: groups.iter().map(|s| s.to_string()).collect(),
            scan_group: String::new(),
            history_group: String::new(),
            hidden: hidden.to_vec(),
            activation,
            ..Self::teacher_actor()
        }
    }

    /// Every group this network reads, in input order.
    pub fn all_groups(&self) -> Vec<String> {
        let mut g = self.groups.clone();
        for extra in [&self.scan_group, &self.history_group] {
            if !extra.is_empty() {
                g.push(extra.clone());
            }
        }
        g
    }
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self::teacher_actor()
    }
}

/// Actor and critic configs and the initial policy noise.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActorCriticConfig {
    /// The policy network.
    pub actor: NetworkConfig,
    /// The value network.
    pub critic: NetworkConfig,
    /// Initial standard deviation of the Gaussian policy.
    pub init_noise_std: f32,
    /// Factor on the initial weights and bias of the actor's output layer (1: PyTorch's default
    /// initialisation). A small factor starts the policy near the zero action, i.e. the robot's
    /// default pose, instead of a random posture (as Brax and CleanRL initialise policy heads).
    pub actor_output_init_scale: f32,
}

impl Default for ActorCriticConfig {
    fn default() -> Self {
        Self {
            actor: NetworkConfig::teacher_actor(),
            critic: NetworkConfig::teacher_critic(),
            init_noise_std: 1.0,
            actor_output_init_scale: 1.0,
        }
    }
}

/// An MLP over raw groups and optional encoded scan / history groups.
#[derive(Clone, Debug)]
pub struct Network {
    groups: Vec<(String, usize)>,
    num_raw: usize,
    scan: Option<ScanEncoder>,
    history: Option<HistoryEncoder>,
    mlp: Mlp,
}

impl Network {
    /// Builds `{prefix}.mlp`, `{prefix}.scan_encoder`, `{prefix}.history_encoder` for the groups
    /// in `cfg`, with widths looked up in `spec`.
    pub fn new(
        store: &mut ParamStore,
        prefix: &str,
        cfg: &NetworkConfig,
        spec: &EnvSpec,
        out_dim: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        let names = cfg.all_groups();
        if names.is_empty() {
            return Err(Error::Config(format!(
                "{prefix}: reads no observation group"
            )));
        }
        for (i, n) in names.iter().enumerate() {
            if names[..i].contains(n) {
                return Err(Error::Config(format!(
                    "{prefix}: group `{n}` is listed twice"
                )));
            }
        }
        let groups = names
            .iter()
            .map(|n| {
                spec.group_dim(n)
                    .map(|d| (n.clone(), d))
                    .ok_or_else(|| Error::MissingGroup {
                        group: n.clone(),
                        network: prefix.to_string(),
                        available: spec
                            .obs_groups
                            .iter()
                            .map(|g| g.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", "),
                    })
            })
            .collect::<Result<Vec<_>>>()?;
        let num_raw = cfg.groups.len();
        let mut in_dim: usize = groups[..num_raw].iter().map(|g| g.1).sum();
        let mut k = num_raw;
        let scan = if cfg.scan_group.is_empty() {
            None
        } else {
            let dots = groups[k].1;
            k += 1;
            let e = ScanEncoder::new(
                store,
                &format!("{prefix}.scan_encoder"),
                dots,
                &cfg.scan_encoder,
                rng,
            )
            .map_err(|e| rename_group(e, &cfg.scan_group))?;
            in_dim += e.latent_dim();
            Some(e)
        };
        let history = if cfg.history_group.is_empty() {
            None
        } else {
            let dim = groups[k].1;
            let e = HistoryEncoder::new(
                store,
                &format!("{prefix}.history_encoder"),
                dim,
                &cfg.history_encoder,
                rng,
            )
            .map_err(|e| rename_group(e, &cfg.history_group))?;
            in_dim += e.latent_dim();
            Some(e)
        };
        let mlp = Mlp::new(
            store,
            &format!("{prefix}.mlp"),
            in_dim,
            &cfg.hidden,
            out_dim,
            cfg.activation,
            rng,
        )?;
        Ok(Self {
            groups,
            num_raw,
            scan,
            history,
            mlp,
        })
    }

    /// The groups this network reads (name, width), in the order [`forward`](Self::forward) takes them.
    pub fn groups(&self) -> &[(String, usize)] {
        &self.groups
    }

    /// Output width.
    pub fn out_dim(&self) -> usize {
        self.mlp.out_dim()
    }

    /// How many of [`groups`](Self::groups) (the first ones) enter the MLP as they are; the
    /// scan group, then the history group, follow when the network encodes them.
    pub fn num_raw_groups(&self) -> usize {
        self.num_raw
    }

    /// The scan encoder, if the network reads a scan group.
    pub fn scan_encoder(&self) -> Option<&ScanEncoder> {
        self.scan.as_ref()
    }

    /// The history encoder, if the network reads a history group.
    pub fn history_encoder(&self) -> Option<&HistoryEncoder> {
        self.history.as_ref()
    }

    /// The MLP over the raw groups and the latents, concatenated in that order.
    pub fn mlp(&self) -> &Mlp {
        &self.mlp
    }

    /// Multiply-accumulates of the forward pass per sample (encoders and MLP; the element-wise
    /// work is not counted).
    pub fn macs(&self) -> usize {
        self.scan.as_ref().map_or(0, ScanEncoder::macs)
            + self.history.as_ref().map_or(0, HistoryEncoder::macs)
            + self.mlp.macs()
    }

    /// `inputs[i]` is `[n, width_i]` for group `i` of [`groups`](Self::groups); returns `[n, out]`.
    pub fn forward(&self, inputs: &[Tensor]) -> Result<Tensor> {
        self.forward_batch(&tensor_batches(inputs))
    }

    /// [`forward`](Self::forward) over group batches: indexed rows go to the encoders as they
    /// are and are gathered for the MLP's raw groups.
    pub fn forward_batch(&self, inputs: &[GroupBatch]) -> Result<Tensor> {
        if inputs.len() != self.groups.len() {
            return Err(Error::Config(format!(
                "network expects {} input groups, got {}",
                self.groups.len(),
                inputs.len()
            )));
        }
        let mut parts: Vec<Tensor> = inputs[..self.num_raw]
            .iter()
            .map(GroupBatch::to_tensor)
            .collect::<Result<_>>()?;
        let mut k = self.num_raw;
        if let Some(e) = &self.scan {
            parts.push(e.forward_batch(&inputs[k])?);
            k += 1;
        }
        if let Some(e) = &self.history {
            parts.push(e.forward_batch(&inputs[k])?);
        }
        self.mlp.forward_cat(&parts)
    }

    /// Whether input `i` (of [`groups`](Self::groups)) is read by an encoder, which takes
    /// indexed rows without gathering them (the raw groups enter the MLP's input as tensors).
    pub fn reads_indexed(&self, i: usize) -> bool {
        i >= self.num_raw && i < self.groups.len()
    }
}

/// Tensors as group batches (handles cloned: no data is copied).
fn tensor_batches(inputs: &[Tensor]) -> Vec<GroupBatch> {
    inputs.iter().cloned().map(GroupBatch::from).collect()
}

fn rename_group(e: Error, group: &str) -> Error {
    match e {
        Error::GroupShape { reason, .. } => Error::GroupShape {
            group: group.to_string(),
            reason,
        },
        other => other,
    }
}

/// The policy (Gaussian over actions) and the value function.
#[derive(Clone, Debug)]
pub struct ActorCritic {
    cfg: ActorCriticConfig,
    store: ParamStore,
    actor: Network,
    critic: Network,
    log_std: Tensor,
    inputs: Vec<(String, usize)>,
    actor_idx: Vec<usize>,
    critic_idx: Vec<usize>,
}

impl ActorCritic {
    /// Builds both networks for `spec`, initialising every weight from `rng`.
    pub fn new(
        cfg: &ActorCriticConfig,
        spec: &EnvSpec,
        dtype: DType,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        if !(cfg.init_noise_std > 0.0 && cfg.init_noise_std.is_finite()) {
            return Err(Error::Config(format!(
                "init_noise_std must be > 0, got {}",
                cfg.init_noise_std
            )));
        }
        let scale = cfg.actor_output_init_scale;
        if !(scale > 0.0 && scale.is_finite()) {
            return Err(Error::Config(format!(
                "actor_output_init_scale must be > 0, got {scale}"
            )));
        }
        let mut store = ParamStore::new(dtype);
        let actor = Network::new(&mut store, "actor", &cfg.actor, spec, spec.action_dim, rng)?;
        if scale != 1.0 {
            let last = format!("actor.mlp.{}", 2 * cfg.actor.hidden.len());
            for part in ["weight", "bias"] {
                let var = store
                    .get(&format!("{last}.{part}"))
                    .expect("the actor's output layer exists");
                var.set(&(var.as_tensor() * scale as f64)?)?;
            }
        }
        let log_std = store.add_const(
            "actor.log_std",
            &[spec.action_dim],
            (cfg.init_noise_std as f64).ln(),
        )?;
        let critic = Network::new(&mut store, "critic", &cfg.critic, spec, 1, rng)?;
        let mut inputs: Vec<(String, usize)> = Vec::new();
        let mut index_of = |g: &(String, usize)| match inputs.iter().position(|x| x.0 == g.0) {
            Some(i) => i,
            None => {
                inputs.push(g.clone());
                inputs.len() - 1
            }
        };
        let actor_idx: Vec<usize> = actor.groups().iter().map(&mut index_of).collect();
        let critic_idx: Vec<usize> = critic.groups().iter().map(&mut index_of).collect();
        Ok(Self {
            cfg: cfg.clone(),
            store,
            actor,
            critic,
            log_std,
            inputs,
            actor_idx,
            critic_idx,
        })
    }

    /// The config it was built from.
    pub fn config(&self) -> &ActorCriticConfig {
        &self.cfg
    }

    /// Every parameter, in a fixed order, under its checkpoint name.
    pub fn params(&self) -> &ParamStore {
        &self.store
    }

    /// The union of the groups both networks read (name, width): the order of `inputs` in
    /// [`action_mean`](Self::action_mean) and [`value`](Self::value).
    pub fn inputs(&self) -> &[(String, usize)] {
        &self.inputs
    }

    /// Indices into [`inputs`](Self::inputs) of the critic's groups, in its order.
    pub fn critic_inputs(&self) -> &[usize] {
        &self.critic_idx
    }

    /// Indices into [`inputs`](Self::inputs) of the actor's groups, in its order.
    pub fn actor_inputs(&self) -> &[usize] {
        &self.actor_idx
    }

    /// The actor network.
    pub fn actor(&self) -> &Network {
        &self.actor
    }

    /// The critic network.
    pub fn critic(&self) -> &Network {
        &self.critic
    }

    /// Action width.
    pub fn action_dim(&self) -> usize {
        self.actor.out_dim()
    }

    /// The learned `log σ`, `[action_dim]`.
    pub fn log_std(&self) -> &Tensor {
        &self.log_std
    }

    /// Mean action `[n, action_dim]`; `inputs` follows [`inputs`](Self::inputs).
    pub fn action_mean(&self, inputs: &[Tensor]) -> Result<Tensor> {
        self.action_mean_batch(&tensor_batches(inputs))
    }

    /// Value `[n]`; `inputs` follows [`inputs`](Self::inputs).
    pub fn value(&self, inputs: &[Tensor]) -> Result<Tensor> {
        self.value_batch(&tensor_batches(inputs))
    }

    /// [`action_mean`](Self::action_mean) over group batches.
    pub fn action_mean_batch(&self, inputs: &[GroupBatch]) -> Result<Tensor> {
        let x: Vec<GroupBatch> = self.actor_idx.iter().map(|&i| inputs[i].clone()).collect();
        self.actor.forward_batch(&x)
    }

    /// [`value`](Self::value) over group batches.
    pub fn value_batch(&self, inputs: &[GroupBatch]) -> Result<Tensor> {
        let x: Vec<GroupBatch> = self.critic_idx.iter().map(|&i| inputs[i].clone()).collect();
        Ok(self.critic.forward_batch(&x)?.squeeze(1)?)
    }

    /// Whether input `i` (of [`inputs`](Self::inputs)) is read by encoders only, so that a
    /// minibatch may hand it over as indexed rows ([`GroupBatch::Indexed`]) at no gathering
    /// cost.
    pub fn reads_indexed(&self, i: usize) -> bool {
        let uses = |net: &Network, idx: &[usize]| {
            idx.iter()
                .position(|&j| j == i)
                .map(|k| net.reads_indexed(k))
        };
        let (a, c) = (
            uses(&self.actor, &self.actor_idx),
            uses(&self.critic, &self.critic_idx),
        );
        a.unwrap_or(true) && c.unwrap_or(true) && (a.is_some() || c.is_some())
    }
}

/// Log-density of `actions` `[n, A]` under N(mean, exp(log_std)²) (diagonal): `[n]`.
pub fn gaussian_log_prob(actions: &Tensor, mean: &Tensor, log_std: &Tensor) -> Result<Tensor> {
    let a = actions.dims2()?.1;
    let z = actions.sub(mean)?.broadcast_mul(&log_std.neg()?.exp()?)?;
    let quad = (z.sqr()?.sum(1)? * -0.5)?;
    let norm = (log_std.sum_all()? + a as f64 * HALF_LN_2PI)?;
    Ok(quad.broadcast_sub(&norm)?)
}

/// As [`gaussian_log_prob`], over the entries where `used` `[n, A]` is 1 only (0 elsewhere):
/// the density of the part of each action that took effect.
pub fn gaussian_log_prob_masked(
    actions: &Tensor,
    mean: &Tensor,
    log_std: &Tensor,
    used: &Tensor,
) -> Result<Tensor> {
    let z = actions.sub(mean)?.broadcast_mul(&log_std.neg()?.exp()?)?;
    let per_entry = (z.sqr()? * -0.5)?.broadcast_sub(&(log_std + HALF_LN_2PI)?)?;
    Ok(per_entry.mul(used)?.sum(1)?)
}

/// One action's log-density over its `used` entries (the value [`gaussian_log_prob_masked`]
/// gives for the row), summed in f64 as [`sample_gaussian`] does.
pub fn gaussian_log_prob_row(action: &[f32], mean: &[f32], log_std: &[f32], used: &[bool]) -> f32 {
    let mut lp = 0.0f64;
    for j in (0..log_std.len()).filter(|&j| used[j]) {
        let l = log_std[j] as f64;
        let z = (action[j] as f64 - mean[j] as f64) * (-l).exp();
        lp += -0.5 * z * z - l - HALF_LN_2PI;
    }
    lp as f32
}

/// Samples the diagonal Gaussian policy for a batch: `actions = mean + σ ⊙ z` with `z` drawn
/// from `rng` row by row, value by value, and each row's log-density `log_probs` (the value
/// [`gaussian_log_prob`] gives, computed from `z` directly). `mean` and `actions` are
/// `[n × A]`, `log_std` is `[A]`, `log_probs` is `[n]`.
pub fn sample_gaussian(
    mean: &[f32],
    log_std: &[f32],
    rng: &mut impl rand::Rng,
    actions: &mut [f32],
    log_probs: &mut [f32],
) {
    use rand_distr::{Distribution, StandardNormal};
    let a = log_std.len();
    let std: Vec<f32> = log_std.iter().map(|l| l.exp()).collect();
    let norm = log_std.iter().map(|&l| l as f64).sum::<f64>() + a as f64 * HALF_LN_2PI;
    for ((mu, act), lp) in mean
        .chunks_exact(a)
        .zip(actions.chunks_exact_mut(a))
        .zip(log_probs.iter_mut())
    {
        let mut quad = 0.0f64;
        for j in 0..a {
            let z: f32 = StandardNormal.sample(rng);
            act[j] = mu[j] + std[j] * z;
            quad += (z as f64) * (z as f64);
        }
        *lp = (-0.5 * quad - norm) as f32;
    }
}

/// Entropy of the diagonal Gaussian with `log_std` (state-independent): a scalar,
/// `Σ log σ + A · (½ + ½ ln 2π)`.
pub fn gaussian_entropy(log_std: &Tensor) -> Result<Tensor> {
    let a = log_std.elem_count();
    Ok((log_std.sum_all()? + a as f64 * (0.5 + HALF_LN_2PI))?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::modules::testing::{assert_grads_match_fd, random_tensor};
    use rand::SeedableRng;

    #[test]
    fn sampled_log_probs_match_the_density() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let mean = [0.1f32, -0.3, 0.5, 0.0, 0.2, -0.1];
        let log_std = [-0.5f32, 0.2, 0.0];
        let (mut act, mut lp) = ([0.0f32; 6], [0.0f32; 2]);
        sample_gaussian(&mean, &log_std, &mut rng, &mut act, &mut lp);
        let dev = candle_core::Device::Cpu;
        let t = |v: &[f32], s: (usize, usize)| Tensor::from_slice(v, s, &dev).unwrap();
        let want = gaussian_log_prob(
            &t(&act, (2, 3)),
            &t(&mean, (2, 3)),
            &Tensor::new(&log_std, &dev).unwrap(),
        )
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
        for (a, b) in lp.iter().zip(&want) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
        assert_ne!(act[..3], mean[..3], "noise was added");
    }

    fn locomotion_spec() -> EnvSpec {
        let layout = dppo_obs::layout::ObsLayout::DEFAULT_ROBOT;
        EnvSpec {
            num_envs: 4,
            action_dim: layout.joints,
            obs_groups: layout.groups(),
            step_dt: 0.02,
            max_episode_steps: 1000,
            mirror: None,
        }
    }

    #[test]
    fn paper_actor_and_critic_have_the_expected_shapes() {
        let spec = locomotion_spec();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let ac =
            ActorCritic::new(&ActorCriticConfig::default(), &spec, DType::F32, &mut rng).unwrap();
        let names: Vec<&str> = ac.inputs().iter().map(|g| g.0.as_str()).collect();
        assert_eq!(names, ["proprio", "scan_clean", "history", "privileged"]);
        let inputs: Vec<Tensor> = ac
            .inputs()
            .iter()
            .map(|(_, d)| random_tensor(&[3, *d], DType::F32, &mut rng))
            .collect();
        assert_eq!(ac.action_mean(&inputs).unwrap().dims(), &[3, 18]);
        assert_eq!(ac.value(&inputs).unwrap().dims(), &[3]);
        let p = ac.params();
        assert_eq!(
            p.get("actor.mlp.0.weight").unwrap().dims(),
            &[512, 70 + 32 + 32]
        );
        assert_eq!(p.get("actor.mlp.6.weight").unwrap().dims(), &[18, 128]);
        assert_eq!(
            p.get("critic.mlp.0.weight").unwrap().dims(),
            &[512, 70 + 29 + 32]
        );
        assert_eq!(p.get("critic.mlp.6.weight").unwrap().dims(), &[1, 128]);
        assert!(p.get("critic.history_encoder.embed.weight").is_none());
        assert_eq!(
            p.get("actor.log_std").unwrap().to_vec1::<f32>().unwrap(),
            vec![0.0; 18]
        );
    }

    #[test]
    fn indexed_rows_give_the_gathered_batch_bit_for_bit() {
        use crate::IndexedRows;
        use std::sync::Arc;
        let spec = locomotion_spec();
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let ac =
            ActorCritic::new(&ActorCriticConfig::default(), &spec, DType::F32, &mut rng).unwrap();
        // The scan and the history are read by encoders alone; proprio and privileged enter
        // the MLPs as they are.
        let indexed: Vec<bool> = (0..ac.inputs().len())
            .map(|i| ac.reads_indexed(i))
            .collect();
        assert_eq!(indexed, [false, true, true, false]);
        // A table of 50 rows, 70 picked (some twice): the same actions and values as the
        // gathered rows, and the same gradients.
        let picks: Arc<[u32]> = (0..70).map(|i| (i * 7 % 50) as u32).collect();
        let (batch, dense): (Vec<GroupBatch>, Vec<Tensor>) = ac
            .inputs()
            .iter()
            .map(|(_, d)| {
                let table = random_tensor(&[50, *d], DType::F32, &mut rng);
                let table = Arc::new(table.flatten_all().unwrap().to_vec1::<f32>().unwrap());
                let rows = IndexedRows::new(table, *d, picks.clone(), None).unwrap();
                let t = rows.to_tensor().unwrap();
                (GroupBatch::Indexed(rows), t)
            })
            .unzip();
        let flat = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let (m_i, m_d) = (
            ac.action_mean_batch(&batch).unwrap(),
            ac.action_mean(&dense).unwrap(),
        );
        assert_eq!(flat(&m_i), flat(&m_d));
        let (v_i, v_d) = (ac.value_batch(&batch).unwrap(), ac.value(&dense).unwrap());
        assert_eq!(flat(&v_i), flat(&v_d));
        let loss = |m: Tensor, v: Tensor| (m.sum_all().unwrap() + v.sum_all().unwrap()).unwrap();
        let (g_i, g_d) = (
            loss(m_i, v_i).backward().unwrap(),
            loss(m_d, v_d).backward().unwrap(),
        );
        for (name, var) in ac.params().iter() {
            let (a, b) = (g_i.get(var.as_tensor()), g_d.get(var.as_tensor()));
            assert_eq!(a.map(flat), b.map(flat), "{name}");
        }
    }

    #[test]
    fn multiply_accumulates_are_counted_layer_by_layer() {
        let spec = locomotion_spec();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let ac =
            ActorCritic::new(&ActorCriticConfig::default(), &spec, DType::F32, &mut rng).unwrap();
        // Scan: 21 rows × (21 → 16), 10 positions × (3·16 → 16), 160 → 32.
        let scan = 21 * 21 * 16 + 10 * 48 * 16 + 160 * 32;
        // History: 50 frames × (70 → 30), then 11 × (8·30 → 20), 7 × (5·20 → 10),
        // 3 × (5·10 → 10), 30 → 32.
        let history = 50 * 70 * 30 + 11 * 240 * 20 + 7 * 100 * 10 + 3 * 50 * 10 + 30 * 32;
        let mlp = |d_in: usize, out: usize| d_in * 512 + 512 * 256 + 256 * 128 + 128 * out;
        assert_eq!(ac.actor().macs(), scan + history + mlp(70 + 32 + 32, 18));
        assert_eq!(ac.critic().macs(), scan + mlp(70 + 29 + 32, 1));
    }

    #[test]
    fn output_init_scale_shrinks_only_the_actor_head() {
        let spec = locomotion_spec();
        let build = |scale: f32| {
            let cfg = ActorCriticConfig {
                actor_output_init_scale: scale,
                ..ActorCriticConfig::default()
            };
            ActorCritic::new(&cfg, &spec, DType::F32, &mut ChaCha8Rng::seed_from_u64(9)).unwrap()
        };
        let (full, small) = (build(1.0), build(0.01));
        let head = format!(
            "actor.mlp.{}",
            2 * NetworkConfig::teacher_actor().hidden.len()
        );
        for ((name, a), (_, b)) in full.params().iter().zip(small.params().iter()) {
            let x = a.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let y = b.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let factor = if name.starts_with(&head) { 0.01 } else { 1.0 };
            for (p, q) in x.iter().zip(&y) {
                assert!((p * factor - q).abs() <= 1e-7 * p.abs().max(1.0), "{name}");
            }
        }
        let bad = ActorCriticConfig {
            actor_output_init_scale: 0.0,
            ..ActorCriticConfig::default()
        };
        let err = ActorCritic::new(&bad, &spec, DType::F32, &mut ChaCha8Rng::seed_from_u64(9));
        assert!(
            err.unwrap_err()
                .to_string()
                .contains("actor_output_init_scale")
        );
    }

    #[test]
    fn same_seed_same_weights() {
        let spec = locomotion_spec();
        let a = ActorCritic::new(
            &ActorCriticConfig::default(),
            &spec,
            DType::F32,
            &mut ChaCha8Rng::seed_from_u64(9),
        )
        .unwrap();
        let b = ActorCritic::new(
            &ActorCriticConfig::default(),
            &spec,
            DType::F32,
            &mut ChaCha8Rng::seed_from_u64(9),
        )
        .unwrap();
        for ((na, va), (nb, vb)) in a.params().iter().zip(b.params().iter()) {
            assert_eq!(na, nb);
            let x = va.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let y = vb.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            assert!(
                x.iter().zip(&y).all(|(p, q)| p.to_bits() == q.to_bits()),
                "{na}"
            );
        }
    }

    #[test]
    fn missing_group_is_named() {
        let mut spec = locomotion_spec();
        spec.obs_groups.retain(|g| g.name != "privileged");
        let err = ActorCritic::new(
            &ActorCriticConfig::default(),
            &spec,
            DType::F32,
            &mut ChaCha8Rng::seed_from_u64(0),
        )
        .unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("`privileged`") && msg.contains("critic"),
            "{msg}"
        );
    }

    #[test]
    fn log_prob_and_entropy_match_hand_values() {
        let dev = candle_core::Device::Cpu;
        let a = Tensor::new(&[[1.0f64, -1.0]], &dev).unwrap();
        let m = Tensor::new(&[[0.5f64, 0.0]], &dev).unwrap();
        let ls = Tensor::new(&[0.0f64, 2f64.ln()], &dev).unwrap();
        // z = (0.5, -0.5): -0.5·(0.25 + 0.25) - ln 2 - 2·0.9189385
        let lp = gaussian_log_prob(&a, &m, &ls)
            .unwrap()
            .to_vec1::<f64>()
            .unwrap()[0];
        let want = -0.25 - 2f64.ln() - 2.0 * HALF_LN_2PI;
        assert!((lp - want).abs() < 1e-12, "{lp} vs {want}");
        let h = gaussian_entropy(&ls).unwrap().to_scalar::<f64>().unwrap();
        assert!((h - (2f64.ln() + 2.0 * (0.5 + HALF_LN_2PI))).abs() < 1e-12);
    }

    #[test]
    fn log_prob_gradients_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let a = random_tensor(&[5, 3], DType::F64, &mut rng);
        let m = random_tensor(&[5, 3], DType::F64, &mut rng);
        let ls = random_tensor(&[3], DType::F64, &mut rng);
        let w = random_tensor(&[5], DType::F64, &mut rng);
        assert_grads_match_fd(&[a, m, ls], |t| {
            Ok((gaussian_log_prob(&t[0], &t[1], &t[2])? * &w)?.sum_all()?)
        });
    }

    #[test]
    fn a_masked_log_prob_counts_the_used_entries_only() {
        let dev = candle_core::Device::Cpu;
        let a = Tensor::new(&[[1.0f64, -1.0], [1.0, 7.0]], &dev).unwrap();
        let m = Tensor::new(&[[0.5f64, 0.0], [0.5, 0.0]], &dev).unwrap();
        let ls = Tensor::new(&[0.0f64, 2f64.ln()], &dev).unwrap();
        let used = Tensor::new(&[[1.0f64, 1.0], [1.0, 0.0]], &dev).unwrap();
        let lp = gaussian_log_prob_masked(&a, &m, &ls, &used)
            .unwrap()
            .to_vec1::<f64>()
            .unwrap();
        // All used: the plain density; the second row's unused entry (however far) adds nothing.
        let full = gaussian_log_prob(&a, &m, &ls)
            .unwrap()
            .to_vec1::<f64>()
            .unwrap();
        assert!((lp[0] - full[0]).abs() < 1e-12, "{lp:?} vs {full:?}");
        let first_only = -0.5 * 0.25 - HALF_LN_2PI;
        assert!((lp[1] - first_only).abs() < 1e-12, "{lp:?}");
        // The row form agrees (in f32).
        let row =
            gaussian_log_prob_row(&[1.0, 7.0], &[0.5, 0.0], &[0.0, 2f32.ln()], &[true, false]);
        assert!((row as f64 - first_only).abs() < 1e-6, "{row}");
        let row =
            gaussian_log_prob_row(&[1.0, -1.0], &[0.5, 0.0], &[0.0, 2f32.ln()], &[true, true]);
        assert!((row as f64 - full[0]).abs() < 1e-6, "{row}");
    }

    #[test]
    fn masked_log_prob_gradients_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let a = random_tensor(&[5, 3], DType::F64, &mut rng);
        let m = random_tensor(&[5, 3], DType::F64, &mut rng);
        let ls = random_tensor(&[3], DType::F64, &mut rng);
        let w = random_tensor(&[5], DType::F64, &mut rng);
        let used: Vec<f64> = (0..15).map(|i| (i % 4 != 1) as u8 as f64).collect();
        let used = Tensor::from_vec(used, (5, 3), &candle_core::Device::Cpu).unwrap();
        assert_grads_match_fd(&[a, m, ls], |t| {
            Ok((gaussian_log_prob_masked(&t[0], &t[1], &t[2], &used)? * &w)?.sum_all()?)
        });
    }
}

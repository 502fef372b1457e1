//! Checkpoints: weights PyTorch can open, plus everything needed to resume bit for bit.
//!
//! What a checkpoint holds is one plain [`LearnerState`] — policy, observation statistics,
//! optimiser, counters, RNG streams, episode window — that a runner
//! ([`OnPolicyRunner::from_state`](crate::OnPolicyRunner::from_state)) or a frozen teacher
//! ([`Teacher::from_state`](crate::Teacher::from_state)) is built from; this module knows
//! neither.
//!
//! A checkpoint `STEM` is three files:
//!
//! * `STEM.safetensors` — the actor-critic's weights under their module names
//!   (`actor.mlp.0.weight`, `actor.log_std`, `critic.scan_encoder.conv.0.weight`, …), f32, in
//!   PyTorch's layouts: `safetensors.torch.load_file` opens it as it is.
//! * `STEM.optim.safetensors` — Adam's moments, `exp_avg.NAME` and `exp_avg_sq.NAME`.
//! * `STEM.json` — the sidecar: format version, the full [`TrainConfig`], iteration and step
//!   counters, the observation-group layout, the parameter list with shapes, Adam's step counts,
//!   the adaptive learning rate, the normaliser's statistics, the RNG states and the episode
//!   window. Floats are written so that they parse back to the same bits.
//!
//! Every file is written to a temporary name in the same folder, synced, then renamed, so a
//! crash never leaves a half-written checkpoint under the real name; the sidecar goes last and
//! is the file that says the checkpoint is complete. Loading checks every name and shape against
//! the network the sidecar's config builds and reports the first mismatch by name; weights (or
//! moments) holding NaN or inf are refused, on save as on load.

use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use dppo_vecenv::EnvSpec;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use candle_core::DType;
use dppo_nn::modules::{ActorCritic, NormalizerState, ObsNormalizer};
use dppo_nn::util::with_f32_slice;
use dppo_nn::weights::write_atomic;
pub use dppo_nn::weights::{
    load_params, read_safetensors, save_params, validate_tensors, write_safetensors,
};

use crate::config::TrainConfig;
use crate::{Error, Result};

/// Value of [`CheckpointMeta::format`].
pub const FORMAT: &str = "dppo-rl-checkpoint";
/// Current sidecar version.
pub const VERSION: u32 = 1;

/// The three files of a checkpoint.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CheckpointPaths {
    /// `STEM.safetensors`.
    pub weights: PathBuf,
    /// `STEM.optim.safetensors`.
    pub optimizer: PathBuf,
    /// `STEM.json`.
    pub sidecar: PathBuf,
}

impl CheckpointPaths {
    /// Paths for `stem`; a trailing `.json`, `.optim.safetensors` or `.safetensors` is stripped,
    /// so any of the three files names the checkpoint.
    pub fn new(stem: impl AsRef<Path>) -> Self {
        let s = stem.as_ref().to_string_lossy().into_owned();
        let base = [".optim.safetensors", ".safetensors", ".json"]
            .iter()
            .find_map(|ext| s.strip_suffix(ext))
            .unwrap_or(&s)
            .to_string();
        Self {
            weights: PathBuf::from(format!("{base}.safetensors")),
            optimizer: PathBuf::from(format!("{base}.optim.safetensors")),
            sidecar: PathBuf::from(format!("{base}.json")),
        }
    }
}

/// Name and shape of one parameter.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParamMeta {
    /// Checkpoint name.
    pub name: String,
    /// Shape.
    pub shape: Vec<usize>,
}

/// The JSON sidecar.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointMeta {
    /// Always [`FORMAT`].
    pub format: String,
    /// Sidecar version.
    pub version: u32,
    /// Iterations completed.
    pub iteration: u64,
    /// Env steps collected.
    pub total_env_steps: u64,
    /// The config the runner was built from.
    pub config: TrainConfig,
    /// Observation groups the networks read (name, width).
    pub inputs: Vec<(String, usize)>,
    /// Action width.
    pub action_dim: usize,
    /// Weights file name (beside the sidecar).
    pub weights_file: String,
    /// Optimiser file name (beside the sidecar).
    pub optimizer_file: String,
    /// Parameters in optimiser order.
    pub parameters: Vec<ParamMeta>,
    /// Adam's per-parameter step counts.
    pub adam_steps: Vec<u64>,
    /// PPO's (adaptive) learning rate.
    pub learning_rate: f64,
    /// Observation statistics.
    pub normalizer: NormalizerState,
    /// Action-sampling RNG.
    pub sample_rng: ChaCha8Rng,
    /// Minibatch-shuffle RNG.
    pub shuffle_rng: ChaCha8Rng,
    /// Returns of the last finished episodes.
    pub episode_returns: Vec<f64>,
    /// Lengths of the last finished episodes.
    pub episode_lengths: Vec<f64>,
}

/// Adam's moments and step counts and PPO's learning rate, in parameter order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct OptimizerState {
    /// First moments.
    pub first: Vec<Vec<f32>>,
    /// Second moments.
    pub second: Vec<Vec<f32>>,
    /// Step count per parameter.
    pub steps: Vec<u64>,
    /// PPO's (adaptive) learning rate.
    pub learning_rate: f64,
}

/// Everything a learner is and a checkpoint holds: what a runner resumes from, a teacher
/// labels with, and [`LearnerState::write`] saves.
#[derive(Clone, Debug)]
pub struct LearnerState {
    /// The config the learner trains with.
    pub config: TrainConfig,
    /// Actor and critic.
    pub policy: ActorCritic,
    /// Observation statistics.
    pub normalizer: ObsNormalizer,
    /// The optimiser's state; `None` for a fresh learner (zero moments, the config's rate).
    pub optimizer: Option<OptimizerState>,
    /// Iterations completed.
    pub iteration: u64,
    /// Env steps collected.
    pub total_env_steps: u64,
    /// Action-sampling RNG.
    pub sample_rng: ChaCha8Rng,
    /// Minibatch-shuffle RNG.
    pub shuffle_rng: ChaCha8Rng,
    /// Returns of the last finished episodes.
    pub episode_returns: Vec<f64>,
    /// Lengths of the last finished episodes.
    pub episode_lengths: Vec<f64>,
}

impl LearnerState {
    /// A fresh learner for envs laid out as `spec`: weights initialised from `config.seed`,
    /// empty statistics, counters at 0.
    pub fn new(spec: &EnvSpec, config: TrainConfig) -> Result<Self> {
        config.validate()?;
        let policy = ActorCritic::new(
            &config.policy,
            spec,
            DType::F32,
            &mut seeded(config.seed, 0),
        )?;
        if policy.action_dim() != spec.action_dim {
            return Err(Error::Config(
                "actor output width differs from the action width".into(),
            ));
        }
        let normalizer = ObsNormalizer::new(config.normalizer.clone(), policy.inputs());
        Ok(Self {
            sample_rng: seeded(config.seed, 1),
            shuffle_rng: seeded(config.seed, 2),
            config,
            policy,
            normalizer,
            optimizer: None,
            iteration: 0,
            total_env_steps: 0,
            episode_returns: Vec::new(),
            episode_lengths: Vec::new(),
        })
    }

    /// Writes this state to the files of `stem` (weights, optimiser, sidecar last), each
    /// written whole or not at all. A fresh learner's optimiser is saved as zero moments.
    pub fn write(&self, stem: impl AsRef<Path>) -> Result<CheckpointPaths> {
        let paths = CheckpointPaths::new(stem);
        let store = self.policy.params();
        save_params(store, &paths.weights)?;
        let fresh;
        let optimizer = match &self.optimizer {
            Some(o) => o,
            None => {
                fresh = OptimizerState {
                    first: store
                        .iter()
                        .map(|(_, v)| vec![0.0; v.elem_count()])
                        .collect(),
                    second: store
                        .iter()
                        .map(|(_, v)| vec![0.0; v.elem_count()])
                        .collect(),
                    steps: vec![0; store.len()],
                    learning_rate: self.config.ppo.learning_rate,
                };
                &fresh
            }
        };
        let mut moments = Vec::with_capacity(2 * store.len());
        for (i, (name, var)) in store.iter().enumerate() {
            let shape = var.dims();
            moments.push((
                format!("exp_avg.{name}"),
                Tensor::from_slice(&optimizer.first[i], shape, &Device::Cpu)?,
            ));
            moments.push((
                format!("exp_avg_sq.{name}"),
                Tensor::from_slice(&optimizer.second[i], shape, &Device::Cpu)?,
            ));
        }
        write_safetensors(&paths.optimizer, &moments)?;
        let file = |p: &Path| {
            p.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        };
        let meta = CheckpointMeta {
            format: FORMAT.into(),
            version: VERSION,
            iteration: self.iteration,
            total_env_steps: self.total_env_steps,
            config: self.config.clone(),
            inputs: self.policy.inputs().to_vec(),
            action_dim: self.policy.action_dim(),
            weights_file: file(&paths.weights),
            optimizer_file: file(&paths.optimizer),
            parameters: store
                .iter()
                .map(|(n, v)| ParamMeta {
                    name: n.into(),
                    shape: v.dims().to_vec(),
                })
                .collect(),
            adam_steps: optimizer.steps.clone(),
            learning_rate: optimizer.learning_rate,
            normalizer: self.normalizer.state(),
            sample_rng: self.sample_rng.clone(),
            shuffle_rng: self.shuffle_rng.clone(),
            episode_returns: self.episode_returns.clone(),
            episode_lengths: self.episode_lengths.clone(),
        };
        if !meta.learning_rate.is_finite() {
            return Err(dppo_nn::Error::NonFinite {
                path: paths.sidecar.clone(),
                name: "learning_rate".into(),
            }
            .into());
        }
        let json = serde_json::to_vec_pretty(&meta).map_err(|source| Error::Json {
            path: paths.sidecar.clone(),
            source,
        })?;
        write_atomic(&paths.sidecar, &json)?;
        Ok(paths)
    }

    /// Reads the checkpoint `stem` for envs laid out as `spec`. With `config` the learner
    /// goes on with it (e.g. the run's edited `config.toml`) instead of the config saved with
    /// it; its networks must be those the checkpoint holds. Every name and shape is checked
    /// against the network the config builds and the first mismatch is named.
    pub fn read(
        stem: impl AsRef<Path>,
        spec: &EnvSpec,
        config: Option<TrainConfig>,
    ) -> Result<Self> {
        let paths = CheckpointPaths::new(stem);
        let meta = read_meta(&paths.sidecar)?;
        let dir = paths.sidecar.parent().unwrap_or(Path::new(""));
        let weights = dir.join(&meta.weights_file);
        let optim = dir.join(&meta.optimizer_file);
        let mut state = Self::new(spec, config.unwrap_or_else(|| meta.config.clone()))?;
        let mismatch = |p: &Path, reason: String| {
            Error::from(dppo_nn::Error::CheckpointMismatch {
                path: p.to_path_buf(),
                reason,
            })
        };
        if state.policy.inputs() != meta.inputs.as_slice()
            || state.policy.action_dim() != meta.action_dim
        {
            return Err(mismatch(
                &paths.sidecar,
                format!(
                    "saved for observation groups {:?} and {} actions, the env gives {:?} and {}",
                    meta.inputs,
                    meta.action_dim,
                    state.policy.inputs(),
                    state.policy.action_dim()
                ),
            ));
        }
        let expected: Vec<(String, Vec<usize>)> = state
            .policy
            .params()
            .iter()
            .map(|(n, v)| (n.to_string(), v.dims().to_vec()))
            .collect();
        let listed: Vec<(String, Vec<usize>)> = meta
            .parameters
            .iter()
            .map(|p| (p.name.clone(), p.shape.clone()))
            .collect();
        if listed != expected {
            return Err(mismatch(
                &paths.sidecar,
                "parameter list differs from the network its config builds".into(),
            ));
        }
        load_params(state.policy.params(), &weights)?;

        let moments = read_safetensors(&optim)?;
        let mut mexp = Vec::with_capacity(2 * expected.len());
        for (n, s) in &expected {
            mexp.push((format!("exp_avg.{n}"), s.clone()));
            mexp.push((format!("exp_avg_sq.{n}"), s.clone()));
        }
        validate_tensors(&optim, &mexp, &moments)?;
        let to_vec = |name: &str| with_f32_slice(&moments[name], |s| s.to_vec());
        let mut first = Vec::with_capacity(expected.len());
        let mut second = Vec::with_capacity(expected.len());
        for (n, _) in &expected {
            first.push(to_vec(&format!("exp_avg.{n}"))?);
            second.push(to_vec(&format!("exp_avg_sq.{n}"))?);
        }
        if meta.adam_steps.len() != expected.len() {
            return Err(mismatch(
                &paths.sidecar,
                format!(
                    "{} Adam step counts for {} parameters",
                    meta.adam_steps.len(),
                    expected.len()
                ),
            ));
        }
        if !meta.learning_rate.is_finite() {
            return Err(dppo_nn::Error::NonFinite {
                path: paths.sidecar.clone(),
                name: "learning_rate".into(),
            }
            .into());
        }
        state.optimizer = Some(OptimizerState {
            first,
            second,
            steps: meta.adam_steps.clone(),
            learning_rate: meta.learning_rate,
        });
        state
            .normalizer
            .set_state(meta.normalizer.clone())
            .map_err(|r| mismatch(&paths.sidecar, r))?;
        state.sample_rng = meta.sample_rng.clone();
        state.shuffle_rng = meta.shuffle_rng.clone();
        state.iteration = meta.iteration;
        state.total_env_steps = meta.total_env_steps;
        state.episode_returns = meta.episode_returns.clone();
        state.episode_lengths = meta.episode_lengths.clone();
        Ok(state)
    }

    /// As [`Self::read`], for envs with more actions than the checkpoint `stem` was saved
    /// with: [`Self::with_added_actions`] of what it holds.
    pub fn read_adding_actions(
        stem: impl AsRef<Path>,
        spec: &EnvSpec,
        config: Option<TrainConfig>,
    ) -> Result<Self> {
        let stem = stem.as_ref();
        let paths = CheckpointPaths::new(stem);
        let meta = read_meta(&paths.sidecar)?;
        let mismatch = |reason: String| {
            Error::from(dppo_nn::Error::CheckpointMismatch {
                path: paths.sidecar.clone(),
                reason,
            })
        };
        if meta.action_dim >= spec.action_dim {
            return Err(mismatch(format!(
                "saved with {} actions, the env gives {}: there is no action to add",
                meta.action_dim, spec.action_dim
            )));
        }
        let saved = Self::read(stem, &narrowed(spec, meta.action_dim), config)?;
        saved.with_added_actions(spec).map_err(|e| match e {
            Error::Config(reason) => mismatch(reason),
            e => e,
        })
    }

    /// This learner for envs laid out as `spec`, which has more actions than its policy: the
    /// actions added after the present ones (e.g. the gait's phase rate,
    /// `env.gait.phase_rate_action`) start at mean 0 (zero output weights and bias) with the
    /// config's `init_noise_std` and no optimiser history, and every other value — weights,
    /// moments, normaliser, RNGs, counters — is kept, so the present actions stay what they
    /// were. A stage of a run's schedule that adds an action, and `--init-from` a checkpoint
    /// with fewer actions, both come here.
    pub fn with_added_actions(self, spec: &EnvSpec) -> Result<Self> {
        let saved = self;
        if saved.policy.action_dim() >= spec.action_dim {
            return Err(Error::Config(format!(
                "the learner has {} actions, the env {}: there is no action to add",
                saved.policy.action_dim(),
                spec.action_dim
            )));
        }
        let saved_optimizer = saved.optimizer.clone().unwrap_or_default();
        let mut wide = Self::new(spec, saved.config.clone())?;
        let widened = |name: &str, dims: &[usize], from: &[usize]| {
            Error::Config(format!(
                "`{name}` is {from:?} in the checkpoint and {dims:?} with the added actions; \
                 only the actor's output rows may grow"
            ))
        };
        let (mut first, mut second) = (Vec::new(), Vec::new());
        for (i, ((name, new), (_, old))) in wide
            .policy
            .params()
            .iter()
            .zip(saved.policy.params().iter())
            .enumerate()
        {
            let (dims, from) = (new.dims().to_vec(), old.dims().to_vec());
            // A fresh learner has no moments yet: zeros, as Adam starts.
            let (mut mi, mut vi) = match saved_optimizer.first.get(i) {
                Some(m) => (m.clone(), saved_optimizer.second[i].clone()),
                None => {
                    let n = from.iter().product();
                    (vec![0.0; n], vec![0.0; n])
                }
            };
            if dims != from {
                if dims.len() != from.len() || dims[1..] != from[1..] || dims[0] < from[0] {
                    return Err(widened(name, &dims, &from));
                }
                let fresh = with_f32_slice(&new.as_tensor().flatten_all()?, |s| s.to_vec())?;
                let mut values = with_f32_slice(&old.as_tensor().flatten_all()?, |s| s.to_vec())?;
                // σ of an added action is the fresh network's (init_noise_std); its mean
                // starts at 0.
                let added = if name.ends_with("log_std") {
                    fresh[values.len()..].to_vec()
                } else {
                    vec![0.0; fresh.len() - values.len()]
                };
                values.extend_from_slice(&added);
                mi.resize(values.len(), 0.0);
                vi.resize(values.len(), 0.0);
                new.set(&Tensor::from_vec(values, dims.as_slice(), &Device::Cpu)?)?;
            } else {
                new.set(old.as_tensor())?;
            }
            first.push(mi);
            second.push(vi);
        }
        let steps = if saved_optimizer.steps.is_empty() {
            vec![0; first.len()]
        } else {
            saved_optimizer.steps.clone()
        };
        wide.optimizer = saved.optimizer.as_ref().map(|o| OptimizerState {
            first,
            second,
            steps,
            learning_rate: o.learning_rate,
        });
        wide.normalizer
            .set_state(saved.normalizer.state())
            .map_err(Error::Config)?;
        wide.sample_rng = saved.sample_rng;
        wide.shuffle_rng = saved.shuffle_rng;
        wide.iteration = saved.iteration;
        wide.total_env_steps = saved.total_env_steps;
        wide.episode_returns = saved.episode_returns;
        wide.episode_lengths = saved.episode_lengths;
        Ok(wide)
    }
}

/// `spec` with only its first `action_dim` actions (the added ones come last and map onto
/// themselves under the mirror; the others keep their map).
fn narrowed(spec: &EnvSpec, action_dim: usize) -> EnvSpec {
    let mut narrow = spec.clone();
    narrow.action_dim = action_dim;
    if let Some(m) = &mut narrow.mirror {
        m.actions.src.truncate(action_dim);
        m.actions.sign.truncate(action_dim);
    }
    narrow
}

/// Reads a checkpoint's sidecar.
pub fn read_meta(stem: impl AsRef<Path>) -> Result<CheckpointMeta> {
    let paths = CheckpointPaths::new(stem);
    let bytes = std::fs::read(&paths.sidecar).map_err(|e| Error::io(&paths.sidecar, e))?;
    let meta: CheckpointMeta = serde_json::from_slice(&bytes).map_err(|source| Error::Json {
        path: paths.sidecar.clone(),
        source,
    })?;
    if meta.format != FORMAT || meta.version != VERSION {
        return Err(dppo_nn::Error::CheckpointMismatch {
            path: paths.sidecar,
            reason: format!(
                "format `{}` v{}, this build reads `{FORMAT}` v{VERSION}",
                meta.format, meta.version
            ),
        }
        .into());
    }
    Ok(meta)
}

/// The training config saved in the checkpoint `stem`.
pub fn saved_config(stem: impl AsRef<Path>) -> Result<TrainConfig> {
    Ok(read_meta(&CheckpointPaths::new(stem).sidecar)?.config)
}

/// A ChaCha8 stream for `seed`: stream 0 initialises weights, 1 samples actions, 2 shuffles
/// minibatches.
pub(crate) fn seeded(seed: u64, stream: u64) -> ChaCha8Rng {
    use rand::SeedableRng;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn any_file_of_a_checkpoint_names_it() {
        let a = CheckpointPaths::new("runs/x/model_10");
        assert_eq!(a, CheckpointPaths::new("runs/x/model_10.json"));
        assert_eq!(a, CheckpointPaths::new("runs/x/model_10.optim.safetensors"));
        assert_eq!(a, CheckpointPaths::new("runs/x/model_10.safetensors"));
        assert_eq!(a.weights, PathBuf::from("runs/x/model_10.safetensors"));
    }
}

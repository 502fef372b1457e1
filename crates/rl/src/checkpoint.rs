//! Checkpoints: weights PyTorch can open, plus everything needed to resume bit for bit.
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

use dppo_nn::modules::NormalizerState;
use dppo_nn::util::with_f32_slice;
use dppo_nn::weights::write_atomic;
pub use dppo_nn::weights::{
    load_params, read_safetensors, save_params, validate_tensors, write_safetensors,
};

use crate::config::TrainConfig;
use crate::runner::OnPolicyRunner;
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

/// Writes the checkpoint of `runner` to the files of `stem`.
pub fn save(runner: &OnPolicyRunner, stem: impl AsRef<Path>) -> Result<CheckpointPaths> {
    let paths = CheckpointPaths::new(stem);
    let store = runner.policy.params();
    save_params(store, &paths.weights)?;
    let adam = runner.ppo.optimizer();
    let mut moments = Vec::with_capacity(2 * store.len());
    for (i, (name, var)) in store.iter().enumerate() {
        let shape = var.dims();
        moments.push((
            format!("exp_avg.{name}"),
            Tensor::from_slice(&adam.first_moments()[i], shape, &Device::Cpu)?,
        ));
        moments.push((
            format!("exp_avg_sq.{name}"),
            Tensor::from_slice(&adam.second_moments()[i], shape, &Device::Cpu)?,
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
        iteration: runner.iteration,
        total_env_steps: runner.total_env_steps,
        config: runner.cfg.clone(),
        inputs: runner.policy.inputs().to_vec(),
        action_dim: runner.policy.action_dim(),
        weights_file: file(&paths.weights),
        optimizer_file: file(&paths.optimizer),
        parameters: store
            .iter()
            .map(|(n, v)| ParamMeta {
                name: n.into(),
                shape: v.dims().to_vec(),
            })
            .collect(),
        adam_steps: adam.steps().to_vec(),
        learning_rate: runner.ppo.learning_rate(),
        normalizer: runner.normalizer.state(),
        sample_rng: runner.sample_rng.clone(),
        shuffle_rng: runner.shuffle_rng.clone(),
        episode_returns: runner.episode_returns.iter().copied().collect(),
        episode_lengths: runner.episode_lengths.iter().copied().collect(),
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

/// Rebuilds a runner for envs laid out as `spec` from the checkpoint `stem`: same config,
/// weights, optimiser, normaliser, RNGs and counters. The next collect resets the env (or call
/// [`OnPolicyRunner::set_observations`] to continue a running one).
pub fn load(stem: impl AsRef<Path>, spec: &EnvSpec) -> Result<OnPolicyRunner> {
    load_with_config(stem, spec, None)
}

/// The training config saved in the checkpoint `stem`.
pub fn saved_config(stem: impl AsRef<Path>) -> Result<TrainConfig> {
    Ok(read_meta(&CheckpointPaths::new(stem).sidecar)?.config)
}

/// As [`load`], but the runner learns with `config` (e.g. the run's edited `config.toml`, to go
/// on from a checkpoint with other PPO settings) instead of the config saved with it; its
/// networks must be those the checkpoint holds.
pub fn load_with_config(
    stem: impl AsRef<Path>,
    spec: &EnvSpec,
    config: Option<TrainConfig>,
) -> Result<OnPolicyRunner> {
    let paths = CheckpointPaths::new(stem);
    let meta = read_meta(&paths.sidecar)?;
    let dir = paths.sidecar.parent().unwrap_or(Path::new(""));
    let weights = dir.join(&meta.weights_file);
    let optim = dir.join(&meta.optimizer_file);
    let mut runner = OnPolicyRunner::new(spec, config.unwrap_or_else(|| meta.config.clone()))?;
    let mismatch = |p: &Path, reason: String| {
        Error::from(dppo_nn::Error::CheckpointMismatch {
            path: p.to_path_buf(),
            reason,
        })
    };
    if runner.policy.inputs() != meta.inputs.as_slice()
        || runner.policy.action_dim() != meta.action_dim
    {
        return Err(mismatch(
            &paths.sidecar,
            format!(
                "saved for observation groups {:?} and {} actions, the env gives {:?} and {}",
                meta.inputs,
                meta.action_dim,
                runner.policy.inputs(),
                runner.policy.action_dim()
            ),
        ));
    }
    let expected: Vec<(String, Vec<usize>)> = runner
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
    load_params(runner.policy.params(), &weights)?;

    let moments = read_safetensors(&optim)?;
    let mut mexp = Vec::with_capacity(2 * expected.len());
    for (n, s) in &expected {
        mexp.push((format!("exp_avg.{n}"), s.clone()));
        mexp.push((format!("exp_avg_sq.{n}"), s.clone()));
    }
    validate_tensors(&optim, &mexp, &moments)?;
    let to_vec = |name: &str| with_f32_slice(&moments[name], |s| s.to_vec());
    let mut m = Vec::with_capacity(expected.len());
    let mut v = Vec::with_capacity(expected.len());
    for (n, _) in &expected {
        m.push(to_vec(&format!("exp_avg.{n}"))?);
        v.push(to_vec(&format!("exp_avg_sq.{n}"))?);
    }
    runner
        .ppo
        .optimizer_mut()
        .set_state(m, v, meta.adam_steps.clone())
        .map_err(|e| mismatch(&paths.sidecar, e.to_string()))?;
    if !meta.learning_rate.is_finite() {
        return Err(dppo_nn::Error::NonFinite {
            path: paths.sidecar.clone(),
            name: "learning_rate".into(),
        }
        .into());
    }
    runner.ppo.set_learning_rate(meta.learning_rate);
    runner
        .normalizer
        .set_state(meta.normalizer.clone())
        .map_err(|r| mismatch(&paths.sidecar, r))?;
    runner.sample_rng = meta.sample_rng.clone();
    runner.shuffle_rng = meta.shuffle_rng.clone();
    runner.iteration = meta.iteration;
    runner.total_env_steps = meta.total_env_steps;
    runner.episode_returns = meta.episode_returns.iter().copied().collect();
    runner.episode_lengths = meta.episode_lengths.iter().copied().collect();
    Ok(runner)
}

/// As [`load_with_config`], for envs with more actions than the checkpoint `stem` was saved
/// with: the actions added after the saved ones (e.g. the gait's phase rate,
/// `env.gait.phase_rate_action`) start at mean 0 (zero output weights and bias) with the config's
/// `init_noise_std` and no optimiser history, and every saved value — weights, moments,
/// normaliser, RNGs, counters — is kept, so the saved actions stay what they were.
pub fn load_adding_actions(
    stem: impl AsRef<Path>,
    spec: &EnvSpec,
    config: Option<TrainConfig>,
) -> Result<OnPolicyRunner> {
    let stem = stem.as_ref();
    let paths = CheckpointPaths::new(stem);
    let meta = read_meta(&paths.sidecar)?;
    if meta.action_dim >= spec.action_dim {
        return Err(dppo_nn::Error::CheckpointMismatch {
            path: paths.sidecar,
            reason: format!(
                "saved with {} actions, the env gives {}: there is no action to add",
                meta.action_dim, spec.action_dim
            ),
        }
        .into());
    }
    let mut narrow = spec.clone();
    narrow.action_dim = meta.action_dim;
    if let Some(m) = &mut narrow.mirror {
        // The added actions come last and map onto themselves; the saved ones keep their map.
        m.actions.src.truncate(meta.action_dim);
        m.actions.sign.truncate(meta.action_dim);
    }
    let saved = load_with_config(stem, &narrow, config.clone())?;
    let mut runner = OnPolicyRunner::new(spec, config.unwrap_or_else(|| meta.config.clone()))?;
    let widened = |name: &str, dims: &[usize], from: &[usize]| {
        Error::from(dppo_nn::Error::CheckpointMismatch {
            path: paths.sidecar.clone(),
            reason: format!(
                "`{name}` is {from:?} in the checkpoint and {dims:?} with the added actions; only \
                 the actor's output rows may grow"
            ),
        })
    };
    let adam = saved.ppo.optimizer();
    let (mut m, mut v) = (Vec::new(), Vec::new());
    for (i, ((name, new), (_, old))) in runner
        .policy
        .params()
        .iter()
        .zip(saved.policy.params().iter())
        .enumerate()
    {
        let (dims, from) = (new.dims().to_vec(), old.dims().to_vec());
        let (mut mi, mut vi) = (
            adam.first_moments()[i].clone(),
            adam.second_moments()[i].clone(),
        );
        if dims != from {
            if dims.len() != from.len() || dims[1..] != from[1..] || dims[0] < from[0] {
                return Err(widened(name, &dims, &from));
            }
            let fresh = with_f32_slice(&new.as_tensor().flatten_all()?, |s| s.to_vec())?;
            let mut values = with_f32_slice(&old.as_tensor().flatten_all()?, |s| s.to_vec())?;
            // σ of an added action is the fresh network's (init_noise_std); its mean starts at 0.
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
        m.push(mi);
        v.push(vi);
    }
    runner
        .ppo
        .optimizer_mut()
        .set_state(m, v, adam.steps().to_vec())?;
    runner.ppo.set_learning_rate(saved.ppo.learning_rate());
    runner
        .normalizer
        .set_state(saved.normalizer.state())
        .map_err(|r| {
            Error::from(dppo_nn::Error::CheckpointMismatch {
                path: paths.sidecar.clone(),
                reason: r,
            })
        })?;
    runner.sample_rng = saved.sample_rng.clone();
    runner.shuffle_rng = saved.shuffle_rng.clone();
    runner.iteration = saved.iteration;
    runner.total_env_steps = saved.total_env_steps;
    runner.episode_returns = saved.episode_returns.clone();
    runner.episode_lengths = saved.episode_lengths.clone();
    Ok(runner)
}

impl OnPolicyRunner {
    /// Writes a checkpoint (see [`save`]).
    pub fn save_checkpoint(&self, stem: impl AsRef<Path>) -> Result<CheckpointPaths> {
        save(self, stem)
    }

    /// Loads a checkpoint (see [`load`]).
    pub fn load_checkpoint(stem: impl AsRef<Path>, spec: &EnvSpec) -> Result<Self> {
        load(stem, spec)
    }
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

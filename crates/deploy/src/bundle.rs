//! A policy bundle: the folder a robot loads. `deploy.json` holds the networks' config, the
//! observation groups they read and their statistics, and the [`DeployConfig`]; the weights are
//! `policy.safetensors`, under the same names as in a training checkpoint (PyTorch opens it).

use std::path::{Path, PathBuf};

use candle_core::DType;
use dppo_nn::modules::{
    ActorCritic, ActorCriticConfig, NormalizerConfig, NormalizerState, ObsNormalizer,
};
use dppo_nn::weights::{load_params, save_params, write_atomic};
use dppo_obs::ObservationConfig;
use dppo_perception::{ElevationMapConfig, ScanGridConfig};
use dppo_vecenv::{EnvSpec, ObsGroupSpec};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// What the controller must know of the training besides the weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeployConfig {
    /// Actuated joints, in policy order (the order of `q`, `qd` and the targets).
    pub joint_names: Vec<String>,
    /// Default joint positions (rad): the targets of the zero action.
    pub q_default: Vec<f64>,
    /// PD stiffness per joint (N·m/rad), as trained.
    pub kp: Vec<f64>,
    /// PD damping per joint (N·m·s/rad), as trained.
    pub kd: Vec<f64>,
    /// `q_target = q_default + action_scale · clip(action)`.
    pub action_scale: f64,
    /// The clip of the action.
    pub action_clip: f64,
    /// Seconds between controller steps (the policy period).
    pub policy_dt: f64,
    /// Observation scales and clips (the noise amplitudes are not used on a robot).
    pub observations: ObservationConfig,
    /// Gait cycle time (s); training drew it from a range, deployment fixes it.
    pub cycle_time: f64,
    /// Gait swing ratio ρ.
    pub swing_ratio: f64,
    /// The gait's phase-rate action (`env.gait.phase_rate_action`): absent, the policy's
    /// actions are the joints'; `[lo, hi]`, one more action follows them and the clock runs at
    /// `clamp(1 + a, lo, hi)` times its nominal rate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub phase_rate_action: Option<[f64; 2]>,
    /// The rate is set when a leg begins its swing and held until the next one does
    /// (`env.gait.phase_rate_per_swing`), instead of at every step.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub phase_rate_per_swing: bool,
    /// Phase offset of each leg (cycles), in foot order: where the legs' swings begin (written
    /// only for a per-swing rate, the one thing that reads it).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub leg_offsets: Vec<f64>,
    /// Scan-dot pattern around the robot.
    pub scan: ScanGridConfig,
    /// The elevation map the dots are read from.
    pub map: ElevationMapConfig,
    /// `α_d` of the depth noise model `σ² = α_d · d²` (d: range), the variance of a point.
    pub depth_alpha_d: f64,
    /// Base height above the feet when standing (m): unknown ground reads at this depth
    /// below the base.
    pub nominal_base_height: f64,
}

/// Everything in `deploy.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BundleFile {
    /// Always `dppo-policy-bundle`.
    pub format: String,
    /// Version of the format.
    pub version: u32,
    /// The networks.
    pub policy: ActorCriticConfig,
    /// Observation groups the networks read (name, width).
    pub inputs: Vec<(String, usize)>,
    /// Action width.
    pub action_dim: usize,
    /// Observation normalisation settings.
    pub normalizer_config: NormalizerConfig,
    /// Observation statistics.
    pub normalizer: NormalizerState,
    /// The controller's settings.
    pub deploy: DeployConfig,
    /// Where it came from (a checkpoint path, for people).
    pub source: String,
}

const FORMAT: &str = "dppo-policy-bundle";
const VERSION: u32 = 1;
const META: &str = "deploy.json";
const WEIGHTS: &str = "policy.safetensors";

/// A loaded bundle: the networks with their weights and statistics, and the settings. Clones
/// share the weights (inference only reads them).
#[derive(Clone, Debug)]
pub struct PolicyBundle {
    /// The file's contents.
    pub file: BundleFile,
    /// The networks, weights loaded.
    pub policy: ActorCritic,
    /// The observation normaliser, statistics loaded.
    pub normalizer: ObsNormalizer,
}

fn spec(inputs: &[(String, usize)], action_dim: usize) -> EnvSpec {
    EnvSpec {
        num_envs: 1,
        action_dim,
        obs_groups: inputs
            .iter()
            .map(|(name, dim)| ObsGroupSpec {
                name: name.clone(),
                dim: *dim,
            })
            .collect(),
        step_dt: 0.02,
        max_episode_steps: 1,
        mirror: None,
    }
}

impl PolicyBundle {
    /// A bundle of `policy` (its weights are copied) and `normalizer`.
    pub fn new(
        policy: &ActorCritic,
        normalizer: &ObsNormalizer,
        deploy: DeployConfig,
        source: String,
    ) -> Result<Self> {
        let file = BundleFile {
            format: FORMAT.into(),
            version: VERSION,
            policy: policy.config().clone(),
            inputs: policy.inputs().to_vec(),
            action_dim: policy.action_dim(),
            normalizer_config: normalizer.config().clone(),
            normalizer: normalizer.state(),
            deploy,
            source,
        };
        let (copy, norm) = build(&file, None)?;
        copy.params().copy_from(policy.params())?;
        Ok(Self {
            file,
            policy: copy,
            normalizer: norm,
        })
    }

    /// Writes `DIR/deploy.json` and `DIR/policy.safetensors` (each atomically).
    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|source| Error::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        save_params(self.policy.params(), &dir.join(WEIGHTS))?;
        let json = serde_json::to_vec_pretty(&self.file).expect("the bundle serialises");
        write_atomic(&dir.join(META), &json)?;
        Ok(())
    }

    /// Reads a bundle folder; a missing, malformed or mismatched file is an error naming it.
    pub fn load(dir: &Path) -> Result<Self> {
        let meta = dir.join(META);
        let bytes = std::fs::read(&meta).map_err(|source| Error::Io {
            path: meta.clone(),
            source,
        })?;
        let bad = |reason: String| Error::Bundle {
            path: meta.clone(),
            reason,
        };
        let file: BundleFile = serde_json::from_slice(&bytes).map_err(|e| bad(e.to_string()))?;
        if file.format != FORMAT || file.version != VERSION {
            return Err(bad(format!(
                "format `{}` v{}, this build reads `{FORMAT}` v{VERSION}",
                file.format, file.version
            )));
        }
        let weights: PathBuf = dir.join(WEIGHTS);
        let (policy, normalizer) = build(&file, Some(&weights)).map_err(|e| match e {
            Error::Nn(n) => bad(n.to_string()),
            other => other,
        })?;
        Ok(Self {
            file,
            policy,
            normalizer,
        })
    }

    /// The controller's settings.
    pub fn deploy(&self) -> &DeployConfig {
        &self.file.deploy
    }
}

/// The networks and normaliser of `file`, weights from `weights` when given.
fn build(file: &BundleFile, weights: Option<&Path>) -> Result<(ActorCritic, ObsNormalizer)> {
    let spec = spec(&file.inputs, file.action_dim);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let policy = ActorCritic::new(&file.policy, &spec, DType::F32, &mut rng)?;
    if policy.inputs() != file.inputs.as_slice() {
        return Err(dppo_nn::Error::Config(format!(
            "the networks read {:?}, the bundle lists {:?}",
            policy.inputs(),
            file.inputs
        ))
        .into());
    }
    if let Some(w) = weights {
        load_params(policy.params(), w)?;
    }
    let mut normalizer = ObsNormalizer::new(file.normalizer_config.clone(), policy.inputs());
    normalizer
        .set_state(file.normalizer.clone())
        .map_err(dppo_nn::Error::Config)?;
    Ok((policy, normalizer))
}

//! The training configuration: one serde tree, every field with a default.
//!
//! Each part is defined beside the code that reads it (network shapes in
//! [`modules`](dppo_nn::modules), PPO's hyper-parameters in [`algorithms::ppo`](crate::algorithms::ppo),
//! …); this module only composes them. Every struct denies unknown fields, so a misspelt key in
//! a TOML file is an error rather than a silently ignored setting, and every field has the
//! paper's / legged_gym's / rsl_rl's default so a config file names only what it changes.

use serde::{Deserialize, Serialize};

use crate::algorithms::{PpoConfig, StudentConfig};
use crate::{Error, Result};
use dppo_nn::modules::{ActorCriticConfig, NormalizerConfig};

/// Everything the on-policy runner needs besides the env.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Seed of weight initialisation, action sampling and minibatch shuffles.
    pub seed: u64,
    /// Env steps per env in one rollout (rsl_rl's `num_steps_per_env`).
    pub num_steps_per_env: usize,
    /// Rewards are multiplied by this before learning (episode returns are reported unscaled).
    pub reward_scale: f32,
    /// Actor and critic.
    pub policy: ActorCriticConfig,
    /// The PPO learner.
    pub ppo: PpoConfig,
    /// Observation normalisation.
    pub normalizer: NormalizerConfig,
    /// Stage 2 (a student): the method, its teacher and the loss weights; absent for a teacher.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub student: Option<StudentConfig>,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            num_steps_per_env: 24,
            reward_scale: 1.0,
            policy: ActorCriticConfig::default(),
            ppo: PpoConfig::default(),
            normalizer: NormalizerConfig::default(),
            student: None,
        }
    }
}

impl TrainConfig {
    /// Parses a TOML document (missing keys take their defaults, unknown keys are errors).
    pub fn from_toml_str(s: &str) -> Result<Self> {
        let cfg: Self = toml::from_str(s).map_err(|e| Error::Config(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The config as TOML.
    pub fn to_toml_string(&self) -> Result<String> {
        toml::to_string(self).map_err(|e| Error::Config(e.to_string()))
    }

    /// Checks ranges that serde cannot.
    pub fn validate(&self) -> Result<()> {
        if self.num_steps_per_env == 0 {
            return Err(Error::Config("num_steps_per_env must be ≥ 1".into()));
        }
        if !self.reward_scale.is_finite() {
            return Err(Error::Config("reward_scale must be finite".into()));
        }
        if let Some(s) = &self.student {
            s.validate()?;
        }
        self.ppo.validate()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_round_trip_through_toml() {
        let cfg = TrainConfig::default();
        let s = cfg.to_toml_string().unwrap();
        assert_eq!(TrainConfig::from_toml_str(&s).unwrap(), cfg);
        assert_eq!(TrainConfig::from_toml_str("").unwrap(), cfg);
    }

    #[test]
    fn unknown_keys_are_rejected() {
        let err = TrainConfig::from_toml_str("[ppo]\nclip = 0.1\n").unwrap_err();
        assert!(err.to_string().contains("clip"), "{err}");
        let err = TrainConfig::from_toml_str("[policy.actor]\nhiden = [64]\n").unwrap_err();
        assert!(err.to_string().contains("hiden"), "{err}");
    }

    #[test]
    fn partial_files_keep_other_defaults() {
        let cfg = TrainConfig::from_toml_str(
            "seed = 7\n[ppo]\nentropy_coef = 0.0\n[policy.actor]\nhistory_group = \"\"\nhidden = [64, 64]\n",
        )
        .unwrap();
        assert_eq!(cfg.seed, 7);
        assert_eq!(cfg.ppo.entropy_coef, 0.0);
        assert_eq!(cfg.ppo.clip_param, 0.2);
        assert_eq!(cfg.policy.actor.hidden, vec![64, 64]);
        assert_eq!(cfg.policy.actor.scan_group, "scan_clean");
        assert!(cfg.policy.actor.history_group.is_empty());
        assert_eq!(cfg.policy.critic.groups, vec!["proprio", "privileged"]);
    }
}

//! The interface every batched environment offers to the learners.
//!
//! A learner (PPO, D-PPO, DAgger) is handed a [`VecEnv`]; it never names a concrete environment.
//! Observations come in *groups* (`proprio`, `history`, `scan_clean`, `scan`, `privileged`, …),
//! each a row-major `[num_envs × dim]` buffer, so that the teacher, the student and the critic can
//! each read the groups they are allowed to see. This crate holds only plain data types and the
//! trait, so that the locomotion env (which links MuJoCo) and the RL crate (which links candle)
//! depend on it and not on each other.
#![warn(missing_docs)]

pub mod mirror;

pub use mirror::{Mirror, SignedPermutation};

use std::fmt;

/// Name and width of one observation group.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ObsGroupSpec {
    /// Group name, e.g. `"proprio"`.
    pub name: String,
    /// Values per env in this group.
    pub dim: usize,
}

/// Static facts about a batched environment.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvSpec {
    /// Number of environments stepped together.
    pub num_envs: usize,
    /// Values per env in an action.
    pub action_dim: usize,
    /// Observation groups, in buffer order.
    pub obs_groups: Vec<ObsGroupSpec>,
    /// Seconds of simulated time per env step (the policy period).
    pub step_dt: f64,
    /// Env steps after which an episode is truncated (time-out).
    pub max_episode_steps: usize,
    /// How observations and actions reflect left ↔ right, for an env whose robot and task are
    /// mirror-symmetric; `None` where they are not (or the env does not say).
    pub mirror: Option<Mirror>,
}

impl EnvSpec {
    /// Index of the group called `name`.
    pub fn group_index(&self, name: &str) -> Option<usize> {
        self.obs_groups.iter().position(|g| g.name == name)
    }

    /// Width of the group called `name`.
    pub fn group_dim(&self, name: &str) -> Option<usize> {
        self.obs_groups
            .iter()
            .find(|g| g.name == name)
            .map(|g| g.dim)
    }
}

/// The observation buffers of all envs, one row-major `[num_envs × dim]` buffer per group.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Observations {
    /// Group names, parallel to `buffers`.
    pub names: Vec<String>,
    /// Values per env of each group, parallel to `buffers`.
    pub dims: Vec<usize>,
    /// One buffer per group.
    pub buffers: Vec<Vec<f32>>,
}

impl Observations {
    /// Zeroed buffers laid out as `spec` says.
    pub fn zeros(spec: &EnvSpec) -> Self {
        Self {
            names: spec.obs_groups.iter().map(|g| g.name.clone()).collect(),
            dims: spec.obs_groups.iter().map(|g| g.dim).collect(),
            buffers: spec
                .obs_groups
                .iter()
                .map(|g| vec![0.0; g.dim * spec.num_envs])
                .collect(),
        }
    }

    /// The whole buffer of group `name`.
    pub fn group(&self, name: &str) -> Option<&[f32]> {
        let i = self.names.iter().position(|n| n == name)?;
        Some(&self.buffers[i])
    }

    /// The row of env `env` in group `name`.
    pub fn row(&self, name: &str, env: usize) -> Option<&[f32]> {
        let i = self.names.iter().position(|n| n == name)?;
        let d = self.dims[i];
        self.buffers[i].get(env * d..(env + 1) * d)
    }
}

/// Why an episode ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EpisodeEnd {
    /// A failure (fall, forbidden contact): its value is zero, not bootstrapped.
    Terminated,
    /// The time limit: the value of the last state is bootstrapped.
    TimeOut,
    /// The simulation became unstable; the transition must not reach the learner.
    Unstable,
}

/// Summary of one finished episode, reported on the step where it ended.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeInfo {
    /// Which env it ran in.
    pub env: usize,
    /// Undiscounted sum of rewards.
    pub return_: f64,
    /// Env steps it lasted.
    pub length: usize,
    /// How it ended.
    pub end: EpisodeEnd,
    /// Named extra scalars (per-term reward sums, terrain level, …).
    pub extras: Vec<(String, f64)>,
}

/// What one env step returns. Buffers are indexed by env.
pub struct StepOut<'a> {
    /// Observations *after* the step; for envs that were reset, those of the new episode.
    pub obs: &'a Observations,
    /// Reward of the step.
    pub rewards: &'a [f32],
    /// The episode ended in failure (do not bootstrap).
    pub terminated: &'a [bool],
    /// The episode hit its time limit (bootstrap from `final_obs`).
    pub truncated: &'a [bool],
    /// The transition is invalid (unstable simulation): drop it from the learner's data.
    pub invalid: &'a [bool],
    /// For truncated envs, the observations of the last state before the reset, so its value
    /// can be bootstrapped; the same layout as `obs`, rows of other envs are unspecified.
    pub final_obs: &'a Observations,
    /// Episodes that ended on this step.
    pub episodes: &'a [EpisodeInfo],
    /// Which entries of the step's actions took effect, `[num_envs × action_dim]`; `None`
    /// when all did. An entry the env ignored (e.g. a gait-clock rate held until the next
    /// swing) did not shape the transition, so a learner may leave it out of the likelihood.
    pub action_used: Option<&'a [bool]>,
}

/// A batched environment stepped in lock-step; envs that end are reset automatically.
pub trait VecEnv {
    /// Static layout of actions and observations.
    fn spec(&self) -> &EnvSpec;
    /// Resets every env and returns the first observations.
    fn reset(&mut self) -> &Observations;
    /// Applies `actions` (`[num_envs × action_dim]`, row-major) and advances one env step.
    fn step(&mut self, actions: &[f32]) -> StepOut<'_>;
}

impl fmt::Display for EpisodeEnd {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            EpisodeEnd::Terminated => "terminated",
            EpisodeEnd::TimeOut => "time-out",
            EpisodeEnd::Unstable => "unstable",
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_follow_the_spec_layout() {
        let spec = EnvSpec {
            num_envs: 3,
            action_dim: 2,
            obs_groups: vec![
                ObsGroupSpec {
                    name: "a".into(),
                    dim: 2,
                },
                ObsGroupSpec {
                    name: "b".into(),
                    dim: 4,
                },
            ],
            step_dt: 0.02,
            max_episode_steps: 10,
            mirror: None,
        };
        let mut obs = Observations::zeros(&spec);
        obs.buffers[1][4..8].copy_from_slice(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(obs.row("b", 1), Some(&[1.0, 2.0, 3.0, 4.0][..]));
        assert_eq!(obs.row("a", 2), Some(&[0.0, 0.0][..]));
        assert_eq!(obs.row("a", 3), None);
        assert_eq!(spec.group_dim("b"), Some(4));
        assert_eq!(spec.group_index("c"), None);
    }
}

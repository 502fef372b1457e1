//! What a task brings to the one training driver ([`super::drive`]): its env, how the env
//! restarts and carries a curriculum, its training-time evaluation and its log columns.
//! Everything else — run folders, resume, schedule stages, ranks, logs, checkpoints — is the
//! driver's, the same for every task.

use anyhow::{Result, bail};
use dppo_rl::OnPolicyRunner;
use dppo_rl::collective::Collective;
use dppo_terrain::Curriculum;
use dppo_vecenv::{Observations, VecEnv};

use crate::config::Config;

/// What a training-time evaluation reports.
pub(crate) struct Evaluation {
    /// Its scalars (`Eval/…`), for TensorBoard and the CSV.
    pub scalars: Vec<(String, f64)>,
    /// One line for the log, after `eval at iteration N: `.
    pub summary: String,
}

/// A task `dppo train` trains on.
pub(crate) trait TrainTask {
    /// The env it trains in.
    type Env: VecEnv;

    /// `--task …` and what else the run's first line says of the task (e.g. the noise).
    fn describe(&self, stage: &Config) -> (String, String);

    /// The env this rank trains in under the config `stage`: `env.num_envs / ranks` envs,
    /// seeded by rank ([`crate::ranks`]). Called at the start and at each schedule stage.
    fn env(&mut self, stage: &Config, comm: &dyn Collective) -> Result<Self::Env>;

    /// Restarts every episode of `env` from `seed` (at a checkpoint boundary, so a resumed run
    /// goes on exactly as one that never stopped).
    fn restart<'e>(&self, env: &'e mut Self::Env, seed: u64) -> &'e Observations;

    /// Whether a checkpoint with fewer actions than the env gets the missing ones added.
    fn adds_actions(&self, _stage: &Config) -> bool {
        false
    }

    /// The env's curriculum, saved beside every checkpoint; `None` for a task without one.
    fn curriculum<'e>(&self, _env: &'e Self::Env) -> Option<&'e Curriculum> {
        None
    }

    /// Puts a saved curriculum into `env`.
    fn set_curriculum(&self, _env: &mut Self::Env, _curriculum: Curriculum) -> Result<()> {
        bail!("this task has no curriculum")
    }

    /// Episodes `env` has reset because the simulation went wrong, since it was built.
    fn unstable_resets(&self, _env: &Self::Env) -> u64 {
        0
    }

    /// The task's own columns of `progress.csv`, after the learner's.
    fn columns(&self) -> Vec<String>;

    /// The training-time evaluation of `runner`'s deterministic policy under `stage` (on rank
    /// 0, in an env of its own: it draws nothing from the run's streams).
    fn evaluate(&self, stage: &Config, runner: &OnPolicyRunner) -> Result<Evaluation>;
}

//! `dppo train --task pit-jumper`: the built-in perceptive toy task ([`PitJumper`]) under the
//! same driver as the humanoid (run folder, `progress.csv` under the same column names,
//! `model_N` checkpoints, exact resume, ranks), so that `dppo compare` and `dppo plot` read
//! both. A run takes seconds.

use anyhow::{Result, bail};
use dppo_rl::OnPolicyRunner;
use dppo_rl::collective::Collective;
use dppo_rl::tasks::pit_jumper::PitJumper;
use dppo_vecenv::{Observations, VecEnv};

use super::task::{Evaluation, TrainTask};
use crate::config::Config;

/// Steps after which an evaluation gives up on unfinished episodes (episodes last 160).
const EVAL_MAX_STEPS: usize = 1_000;
/// Seed of the evaluation tracks (none of the training streams).
pub const EVAL_SEED: u64 = 0x5EED_E7A1;

/// `(success rate, mean return)` of the runner's deterministic policy over `episodes` tracks
/// with `noise_scale` × the nominal scan noise.
pub fn evaluate(runner: &OnPolicyRunner, episodes: usize, noise_scale: f64) -> Result<(f64, f64)> {
    let mut env = PitJumper::new(episodes.max(1), EVAL_SEED, noise_scale);
    let s = runner.evaluate(&mut env, EVAL_MAX_STEPS)?;
    Ok((s.success_rate(), s.mean_return))
}

/// The toy task.
pub(crate) struct PitJumperTask;

impl PitJumperTask {
    /// The task of `cfg`, which trains with one config.
    pub(crate) fn new(cfg: &Config) -> Result<Self> {
        if !cfg.schedule.is_empty() {
            bail!(
                "invalid config: schedule: stages are for the humanoid task (pit-jumper trains with one config)"
            );
        }
        Ok(Self)
    }
}

impl TrainTask for PitJumperTask {
    type Env = PitJumper;

    fn describe(&self, stage: &Config) -> (String, String) {
        (
            " --task pit-jumper".into(),
            format!(", scan noise × {}", stage.env.scan_noise.scale),
        )
    }

    fn env(&mut self, stage: &Config, comm: &dyn Collective) -> Result<PitJumper> {
        let n = stage.env.num_envs / comm.size();
        let seed = crate::ranks::env_seed(stage.seed, comm.rank());
        Ok(PitJumper::new(n, seed, stage.env.scan_noise.scale))
    }

    fn restart<'e>(&self, env: &'e mut PitJumper, seed: u64) -> &'e Observations {
        *env = PitJumper::new(env.spec().num_envs, seed, env.noise_scale());
        env.reset()
    }

    fn columns(&self) -> Vec<String> {
        ["Eval/success_rate", "Eval/mean_return"]
            .map(String::from)
            .to_vec()
    }

    fn evaluate(&self, stage: &Config, runner: &OnPolicyRunner) -> Result<Evaluation> {
        let scale = stage.env.scan_noise.scale;
        let episodes = stage.runner.eval_episodes;
        let (success, ret) = evaluate(runner, episodes, scale)?;
        Ok(Evaluation {
            scalars: vec![
                ("Eval/success_rate".into(), success),
                ("Eval/mean_return".into(), ret),
            ],
            summary: format!(
                "success {success:.2}, return {ret:.1} ({} tracks)",
                episodes.max(1)
            ),
        })
    }
}

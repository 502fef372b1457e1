//! The humanoid task: the MuJoCo locomotion env over the terrain curriculum, and its
//! training-time evaluation (a small `dppo eval` suite).

use std::time::Instant;

use anyhow::{Result, bail};
use dppo_locomotion::{LocomotionEnv, RobotDescription};
use dppo_rl::OnPolicyRunner;
use dppo_rl::collective::Collective;
use dppo_terrain::Curriculum;
use dppo_vecenv::Observations;

use super::task::{Evaluation, TrainTask};
use crate::config::Config;
use crate::run_dir::adds_phase_action;
use crate::runtime;

/// The humanoid of the run's robot description.
pub(crate) struct Humanoid {
    robot: RobotDescription,
}

impl Humanoid {
    /// The task of the robot `cfg` names (MuJoCo checked first).
    pub(crate) fn new(cfg: &Config) -> Result<Self> {
        runtime::check_mujoco()?;
        Ok(Self {
            robot: runtime::robot(cfg)?,
        })
    }
}

impl TrainTask for Humanoid {
    type Env = LocomotionEnv;

    fn describe(&self, _stage: &Config) -> (String, String) {
        (String::new(), String::new())
    }

    fn env(&mut self, stage: &Config, comm: &dyn Collective) -> Result<LocomotionEnv> {
        let mut env = if comm.size() == 1 {
            runtime::env(stage, &self.robot)?
        } else {
            let mut local = stage.clone();
            local.env.num_envs /= comm.size();
            local.seed = crate::ranks::env_seed(stage.seed, comm.rank());
            runtime::env(&local, &self.robot)?
        };
        env.set_stagger_first_episodes(true);
        if stage.train.ppo.mirror_augmentation
            && let Some(why) = env.mirror_unavailable()
        {
            bail!("train.ppo.mirror_augmentation: the env has no mirror maps: {why}");
        }
        Ok(env)
    }

    fn restart<'e>(&self, env: &'e mut LocomotionEnv, seed: u64) -> &'e Observations {
        env.restart(seed)
    }

    fn adds_actions(&self, stage: &Config) -> bool {
        adds_phase_action(stage)
    }

    fn curriculum<'e>(&self, env: &'e LocomotionEnv) -> Option<&'e Curriculum> {
        Some(env.curriculum())
    }

    fn set_curriculum(&self, env: &mut LocomotionEnv, curriculum: Curriculum) -> Result<()> {
        Ok(env.set_curriculum(curriculum)?)
    }

    fn unstable_resets(&self, env: &LocomotionEnv) -> u64 {
        env.counters().unstable_resets
    }

    /// The episode means of every reward term, distance, fall cause and tracking error, and
    /// the evaluation's (empty between evaluations).
    fn columns(&self) -> Vec<String> {
        let mut c: Vec<String> = dppo_locomotion::rewards::TERM_NAMES
            .iter()
            .map(|n| format!("Episode/rew_{n}"))
            .collect();
        c.push("Episode/distance_m".into());
        c.extend(
            [
                "fall_tilt",
                "fall_height",
                "fall_contact",
                "fall_stall",
                "out_of_bounds",
            ]
            .iter()
            .map(|n| format!("Episode/{n}")),
        );
        c.extend(
            dppo_locomotion::TRACKING_ERROR_NAMES
                .iter()
                .map(|n| format!("Episode/{n}")),
        );
        c.extend(EVAL_COLUMNS.iter().map(|s| s.to_string()));
        c
    }

    fn evaluate(&self, stage: &Config, runner: &OnPolicyRunner) -> Result<Evaluation> {
        let r = evaluate(stage, &self.robot, runner, 1.0)?;
        Ok(Evaluation {
            summary: format!(
                "success {:.2}, falls {:.2}, distance {:.2} m, vx error {:.3} m/s ({} episodes, {:.1} s)",
                r.success_rate,
                r.fall_rate,
                r.distance_m,
                r.tracking_error_vx,
                r.episodes,
                r.seconds
            ),
            scalars: r.scalars(),
        })
    }
}

/// The evaluation's means over its rows.
const EVAL_COLUMNS: [&str; 6] = [
    "Eval/success_rate",
    "Eval/fall_rate",
    "Eval/distance_m",
    "Eval/tracking_error_vx",
    "Eval/episodes",
    "Eval/mean_return",
];

/// What a training-time evaluation of the humanoid measured.
pub(crate) struct EvalReport {
    rows: Vec<dppo_locomotion::eval::EvalRow>,
    pub success_rate: f64,
    fall_rate: f64,
    distance_m: f64,
    pub tracking_error_vx: f64,
    episodes: usize,
    pub mean_return: f64,
    seconds: f64,
}

impl EvalReport {
    fn scalars(&self) -> Vec<(String, f64)> {
        let mut v: Vec<(String, f64)> = EVAL_COLUMNS
            .iter()
            .zip([
                self.success_rate,
                self.fall_rate,
                self.distance_m,
                self.tracking_error_vx,
                self.episodes as f64,
                self.mean_return,
            ])
            .map(|(k, x)| (k.to_string(), x))
            .collect();
        v.extend(self.rows.iter().map(|r| {
            (
                format!("Eval/success/{}_{}", r.terrain, r.level),
                r.success_rate,
            )
        }));
        v
    }
}

/// The suite of `dppo eval`, small: every terrain type at level 0 and at two thirds of the
/// way up, `runner.eval_episodes` episodes each, under `runner.eval_perturb`, on the learner's
/// deterministic policy, with `noise_scale` × the config's observation and scan noise. It builds its own env and draws
/// nothing from the run's random streams, so resuming stays exact.
pub(crate) fn evaluate(
    cfg: &Config,
    robot: &RobotDescription,
    runner: &OnPolicyRunner,
    noise_scale: f64,
) -> Result<EvalReport> {
    use dppo_locomotion::eval::{self, EvalCase, SuiteConfig};
    let t0 = Instant::now();
    let levels = eval::default_levels(&cfg.terrain);
    let hard = levels[levels.len().saturating_sub(2)];
    let mut types = cfg.terrain.types.clone();
    types.dedup();
    let mut cases = Vec::new();
    for t in types {
        for level in [0, hard] {
            let case = EvalCase { terrain: t, level };
            if !cases.contains(&case) {
                cases.push(case);
            }
        }
    }
    let suite = SuiteConfig {
        cases,
        episodes: cfg.runner.eval_episodes.max(1),
        commands: eval::DEFAULT_COMMANDS.to_vec(),
        noise_scale,
        seed: cfg.seed,
        perturbations: vec![
            dppo_locomotion::perturbation::Perturbation::parse(&cfg.runner.eval_perturb)
                .map_err(|e| anyhow::anyhow!("runner.eval_perturb: {e}"))?,
        ],
    };
    let rows = eval::evaluate(&cfg.env, &cfg.terrain, robot, &suite, |obs, actions| {
        runner
            .act_deterministic(obs, actions)
            .map_err(|e| e.to_string())
    })?;
    let mean = |f: &dyn Fn(&eval::EvalRow) -> f64| {
        rows.iter().map(f).sum::<f64>() / rows.len().max(1) as f64
    };
    Ok(EvalReport {
        success_rate: mean(&|r| r.success_rate),
        fall_rate: mean(&|r| r.fall_rate),
        distance_m: mean(&|r| r.mean_distance_m),
        tracking_error_vx: mean(&|r| r.tracking_error.vx),
        episodes: rows.iter().map(|r| r.episodes).sum(),
        mean_return: mean(&|r| r.mean_return),
        seconds: t0.elapsed().as_secs_f64(),
        rows,
    })
}

//! A checkpoint's policy and the config it was trained with, for the commands that run one
//! (`eval`, `play`).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use dppo_rl::{OnPolicyRunner, checkpoint};
use dppo_vecenv::VecEnv;

use crate::config::Config;
use crate::run_dir;
use crate::{CommonArgs, runtime};

/// A checkpoint stem from a path: a run folder gives its newest complete checkpoint; the bare
/// names `teacher`, `teacher-robust` and `student` give the built-in ones (unless a path of
/// that name exists).
pub fn resolve_checkpoint(path: &Path) -> Result<PathBuf> {
    let builtin = crate::builtin::resolve(path)?;
    let path = builtin.as_deref().unwrap_or(path);
    if path.is_dir() {
        return match run_dir::newest_checkpoint(path)? {
            Some((_, stem)) => Ok(stem),
            None => bail!("{} holds no checkpoint (model_N.json)", path.display()),
        };
    }
    let paths = checkpoint::CheckpointPaths::new(path);
    if !paths.sidecar.is_file() {
        bail!(
            "no checkpoint at {} ({} is missing; built-in checkpoints: {})",
            path.display(),
            paths.sidecar.display(),
            crate::builtin::shipped_names()
        );
    }
    Ok(paths.sidecar.with_extension(""))
}

/// The config a checkpoint was trained with: its run folder's `config.toml` unless `--config`
/// names another, then `--set` and `--seed` on top.
pub fn run_config(common: &CommonArgs, stem: &Path) -> Result<Config> {
    let saved = stem.parent().map(|d| d.join(run_dir::CONFIG_FILE));
    let mut common = common.clone();
    if common.config.is_none() {
        common.config = saved.filter(|p| p.is_file());
    }
    common.config()
}

/// Loads the checkpoint's learner for the env of `cfg` (built with one env, for its layout).
pub fn load_policy(
    cfg: &Config,
    robot: &dppo_locomotion::RobotDescription,
    stem: &Path,
) -> Result<OnPolicyRunner> {
    let mut one = cfg.clone();
    one.env.num_envs = 1;
    let spec = runtime::env(&one, robot)?.spec().clone();
    OnPolicyRunner::load_checkpoint(stem, &spec)
        .with_context(|| format!("cannot load {}", stem.display()))
}

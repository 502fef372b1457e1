//! Small, fast env setups shared by the integration tests.
#![allow(dead_code)]

use dppo_locomotion::{EnvConfig, LocomotionEnv, RobotDescription};
use dppo_terrain::{CurriculumConfig, TerrainConfig, TerrainType};

/// A flat world of a few small tiles.
pub fn flat_terrain() -> TerrainConfig {
    TerrainConfig {
        tile_length: 6.0,
        tile_width: 6.0,
        num_levels: 5,
        border: 2.0,
        types: vec![TerrainType::Flat],
        ..Default::default()
    }
}

/// An env config without randomness that would blur what a test looks at.
pub fn quiet_config(num_envs: usize) -> EnvConfig {
    let mut cfg = EnvConfig {
        num_envs,
        ..Default::default()
    };
    cfg.domain_rand.enabled = false;
    cfg.observations.noise_level = 0.0;
    cfg.scan_noise.scale = 0.0;
    cfg
}

/// Builds an env over `terrain` with the default robot.
pub fn env(cfg: EnvConfig, terrain: &TerrainConfig, seed: u64) -> LocomotionEnv {
    LocomotionEnv::new(
        cfg,
        terrain,
        &CurriculumConfig::default(),
        &RobotDescription::default_humanoid(),
        seed,
    )
    .expect("env builds")
}

/// Ends env 0's episode after one more step of zero actions and returns its logged
/// `rew_{term}` (a per-second value: the episode lasts that one step).
pub fn one_step_reward(env: &mut LocomotionEnv, term: &str) -> f64 {
    use dppo_vecenv::VecEnv;
    env.envs_mut()[0].shorten_episode(1);
    let actions = vec![0.0; env.spec().action_dim * env.envs().len()];
    let out = env.step(&actions);
    let ep = out.episodes.first().expect("the one-step episode ends");
    let key = format!("rew_{term}");
    ep.extras
        .iter()
        .find(|(k, _)| *k == key)
        .unwrap_or_else(|| panic!("{key}"))
        .1
}

//! The bridge from a training run to the robot-side controller (`dppo-deploy`): its settings
//! from the run's config and robot, and its bundle from a checkpoint.

use std::path::Path;

use anyhow::{Result, bail};
use dppo_deploy::{DeployConfig, PolicyBundle};
use dppo_locomotion::RobotDescription;
use dppo_rl::OnPolicyRunner;

use crate::config::Config;

/// The controller's settings for the robot and env of `cfg`: the joints, default pose, gains
/// and action scale of the robot; the env's observation scales, policy period, scan dots and
/// map; the gait fixed at the middle of the ranges training drew it from.
pub fn deploy_config(cfg: &Config, robot: &RobotDescription) -> Result<DeployConfig> {
    let joints = &robot.config.joints;
    if joints.is_empty() {
        bail!("the robot has no actuated joints");
    }
    let mid = |r: [f64; 2]| 0.5 * (r[0] + r[1]);
    let env = &cfg.env;
    Ok(DeployConfig {
        joint_names: joints.iter().map(|j| j.name.clone()).collect(),
        q_default: joints.iter().map(|j| j.default).collect(),
        kp: joints.iter().map(|j| j.kp).collect(),
        kd: joints.iter().map(|j| j.kd).collect(),
        action_scale: robot.config.action_scale,
        action_clip: env.action_clip,
        policy_dt: env.step_dt(),
        observations: env.observations.clone(),
        cycle_time: mid(env.gait.cycle_time),
        swing_ratio: mid(env.gait.swing_ratio),
        phase_rate_action: env.gait.phase_rate_action,
        phase_rate_per_swing: env.gait.phase_rate_per_swing,
        leg_offsets: if env.gait.phase_rate_per_swing {
            env.gait.leg_offsets.clone()
        } else {
            Vec::new()
        },
        scan: env.scan.clone(),
        map: env.perception.map.clone(),
        depth_alpha_d: env.perception.camera.alpha_d,
        nominal_base_height: env.rewards.base_height_target,
    })
}

/// The bundle of `runner`'s policy (from the checkpoint `stem`) for the robot and env of `cfg`.
pub fn bundle(
    cfg: &Config,
    robot: &RobotDescription,
    runner: &OnPolicyRunner,
    stem: &Path,
) -> Result<PolicyBundle> {
    Ok(PolicyBundle::new(
        runner.policy(),
        runner.normalizer(),
        deploy_config(cfg, robot)?,
        stem.display().to_string(),
    )?)
}

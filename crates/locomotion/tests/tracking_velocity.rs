//! Which velocity the tracking terms read: the base's at this step (the default) or its mean
//! over the last gait cycle (`env.rewards.tracking_velocity = "cycle-mean"`).

mod common;

use dppo_locomotion::config::TrackingVelocity;
use dppo_vecenv::VecEnv;

/// `rew_tracking_x` of a one-step episode whose base was set moving forward at 1 m/s, the
/// command being 1 m/s.
fn tracking_x(source: TrackingVelocity) -> f64 {
    let mut cfg = common::quiet_config(1);
    cfg.rewards.tracking_velocity = source;
    cfg.commands.lin_vel_x = [1.0, 1.0];
    cfg.commands.standing_fraction = 0.0;
    let mut env = common::env(cfg, &common::flat_terrain(), 4);
    env.envs_mut()[0].pin_heading(Some(0.0));
    env.reset();
    env.envs_mut()[0].pin_command(Some([1.0, 0.0, 0.0]));
    let adr = env.world().index.base_dof;
    env.envs_mut()[0].data_mut().qvel_mut()[adr] = 1.0;
    common::one_step_reward(&mut env, "tracking_x")
}

#[test]
fn cycle_mean_tracking_reads_the_cycle_not_the_step() {
    let instant = tracking_x(TrackingVelocity::Instant);
    let cycle = tracking_x(TrackingVelocity::CycleMean);
    // At this step the base moves at about the command: close to the full weight (1 per
    // second of episode). Over the cycle, one step at 1 m/s among ~40 at rest: far from it.
    assert!(instant > 0.7, "instant {instant}");
    assert!(cycle < 0.1, "cycle mean {cycle}");
}

//! Heading commands (`env.commands.heading`, legged_gym's `heading_command`): the yaw-rate
//! command steers the robot back to a heading, `heading_gain` × the error, clipped to the
//! yaw-rate range; a pinned command with no yaw rate holds the spawn heading.

mod common;

use dppo_locomotion::LocomotionEnv;
use dppo_vecenv::VecEnv;

/// An env of one robot spawned facing +x, standing, its command pinned to `command`, under
/// heading commands when `heading`.
fn env(heading: bool, command: [f64; 3]) -> LocomotionEnv {
    let mut cfg = common::quiet_config(1);
    cfg.commands.heading = heading;
    cfg.commands.ang_vel_yaw = [-0.3, 0.3];
    let mut env = common::env(cfg, &common::flat_terrain(), 4);
    env.envs_mut()[0].pin_heading(Some(0.0));
    env.envs_mut()[0].pin_command(Some(command));
    env.reset();
    env
}

/// Turns the base to `yaw` (rad) about the vertical, in place.
fn turn(env: &mut LocomotionEnv, yaw: f64) {
    let adr = env.world().index.base_qpos;
    let q = &mut env.envs_mut()[0].data_mut().qpos_mut()[adr + 3..adr + 7];
    q.copy_from_slice(&[(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()]);
}

fn yaw_rate_command_after_a_step(env: &mut LocomotionEnv) -> f64 {
    let actions = vec![0.0f32; env.spec().action_dim];
    env.step(&actions);
    env.envs()[0].command()[2]
}

#[test]
fn a_pinned_command_holds_the_spawn_heading() {
    let mut e = env(true, [0.5, 0.0, 0.0]);
    turn(&mut e, 0.2);
    // Half a radian per second per radian of error, back towards 0.
    let wz = yaw_rate_command_after_a_step(&mut e);
    assert!((wz + 0.1).abs() < 0.02, "{wz}");
    // A larger error is clipped to the yaw-rate range.
    turn(&mut e, -1.5);
    let wz = yaw_rate_command_after_a_step(&mut e);
    assert_eq!(wz, 0.3);
}

#[test]
fn without_heading_commands_or_with_a_pinned_yaw_rate_the_command_is_kept() {
    for (heading, command) in [(false, [0.5, 0.0, 0.0]), (true, [0.5, 0.0, 0.2])] {
        let mut e = env(heading, command);
        turn(&mut e, 0.8);
        assert_eq!(yaw_rate_command_after_a_step(&mut e), command[2]);
    }
}

#[test]
fn a_negative_gain_is_refused_by_name() {
    let mut cfg = common::quiet_config(1);
    cfg.commands.heading_gain = -1.0;
    let err = cfg.validate().unwrap_err();
    assert!(err.contains("env.commands.heading_gain"), "{err}");
}

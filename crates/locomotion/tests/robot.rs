//! The default humanoid matches the Tien Kung figures and stands under PD control.

// 0.5236 is the published ankle limit, not an approximation of π/6.
#![allow(clippy::approx_constant)]

mod common;

use dppo_locomotion::robot::{Drive, HeightfieldInput, RobotDescription, SimSettings, build_model};
use dppo_vecenv::VecEnv;

/// (joint, lower, upper, effort limit) from the robot facts (Tien Kung 2 Lite, 18-joint reduction).
const FACTS: [(&str, f64, f64, f64); 18] = [
    ("hip_roll_l_joint", -0.79, 0.79, 180.0),
    ("hip_pitch_l_joint", -2.79, 2.09, 300.0),
    ("hip_yaw_l_joint", -1.04, 1.04, 180.0),
    ("knee_pitch_l_joint", 0.0, 2.39, 300.0),
    ("ankle_pitch_l_joint", -1.22, 0.5236, 60.0),
    ("ankle_roll_l_joint", -0.4363, 0.4363, 30.0),
    ("hip_roll_r_joint", -0.79, 0.79, 180.0),
    ("hip_pitch_r_joint", -2.79, 2.09, 300.0),
    ("hip_yaw_r_joint", -1.04, 1.04, 180.0),
    ("knee_pitch_r_joint", 0.0, 2.39, 300.0),
    ("ankle_pitch_r_joint", -1.22, 0.5236, 60.0),
    ("ankle_roll_r_joint", -0.4363, 0.4363, 30.0),
    ("shoulder_pitch_l_joint", -2.96, 2.96, 52.5),
    ("shoulder_roll_l_joint", -0.2618, 3.4, 52.5),
    ("elbow_pitch_l_joint", -2.61, 0.261, 52.5),
    ("shoulder_pitch_r_joint", -2.96, 2.96, 52.5),
    ("shoulder_roll_r_joint", -3.4, 0.2618, 52.5),
    ("elbow_pitch_r_joint", -2.61, 0.261, 52.5),
];

/// Tien Kung 2 Lite total (61.760 kg) with shoulder yaw merged into the upper arm: unchanged.
const TOTAL_MASS: f64 = 61.760;

#[test]
fn joint_ranges_torque_limits_and_mass_match_the_facts() {
    let heights = vec![0.0f32; 21 * 21];
    let hf = HeightfieldInput {
        heights: &heights,
        nx: 21,
        ny: 21,
        scale: 0.1,
    };
    let robot = RobotDescription::default_humanoid();
    let (model, index) = build_model(
        &robot,
        &hf,
        SimSettings {
            dt: 0.005,
            memory_bytes: Some(1 << 20),
            plane_when_flat: false,
        },
    )
    .unwrap();
    assert_eq!(index.joints.len(), 18);
    assert!(index.held.is_empty());
    for (j, (name, lo, hi, tau)) in index.joints.iter().zip(FACTS) {
        assert_eq!(
            robot.config.joints[index.joints.iter().position(|k| k == j).unwrap()].name,
            name
        );
        assert!(
            (j.range[0] - lo).abs() < 1e-9 && (j.range[1] - hi).abs() < 1e-9,
            "{name} range {:?}",
            j.range
        );
        assert!(
            (j.torque_limit - tau).abs() < 1e-9,
            "{name} torque {}",
            j.torque_limit
        );
        let Drive::Position { actuator } = j.drive else {
            panic!("{name} is not position-driven")
        };
        // The limit is enforced by MuJoCo itself: actuator forcerange and joint actuatorfrcrange.
        assert!(model.actuator_forcelimited()[actuator]);
        assert_eq!(model.actuator_forcerange()[actuator], [-tau, tau]);
        assert!(model.jnt_actfrclimited()[j.id]);
        assert_eq!(model.jnt_actfrcrange()[j.id], [-tau, tau]);
    }
    assert!(
        (index.total_mass - TOTAL_MASS).abs() < 0.01,
        "mass {}",
        index.total_mass
    );
}

#[test]
fn stands_ten_seconds_at_the_default_pose() {
    let mut cfg = common::quiet_config(2);
    cfg.episode_length_s = 30.0;
    cfg.commands.standing_fraction = 1.0;
    let mut env = common::env(cfg, &common::flat_terrain(), 0);
    env.reset();
    let zeros = vec![0.0f32; 2 * 18];
    let steps = (10.0 / env.spec().step_dt) as usize;
    for _ in 0..steps {
        let out = env.step(&zeros);
        assert!(out.terminated.iter().all(|t| !t), "fell");
        assert!(out.invalid.iter().all(|t| !t), "unstable");
    }
    for e in env.envs() {
        let qpos = e.data().qpos();
        assert!(qpos[2] > 0.8, "base height {}", qpos[2]);
    }
}

/// Mean per-second reward terms and return of episodes that end within `seconds`, with actions
/// from `act` (commands all zero).
fn standing_episodes(seconds: f64, mut act: impl FnMut(usize) -> f32) -> (Vec<(String, f64)>, f64) {
    let mut cfg = common::quiet_config(8);
    cfg.episode_length_s = seconds;
    cfg.commands.standing_fraction = 1.0;
    cfg.termination.max_tilt = 10.0;
    let mut env = common::env(cfg, &common::flat_terrain(), 4);
    env.reset();
    let steps = (seconds / env.spec().step_dt) as usize + 1;
    let (mut sums, mut ret, mut n) = (Vec::<(String, f64)>::new(), 0.0, 0);
    for _ in 0..steps {
        let a: Vec<f32> = (0..8 * 18).map(&mut act).collect();
        let out = env.step(&a);
        for ep in out.episodes {
            n += 1;
            ret += ep.return_;
            for (k, v) in &ep.extras {
                match sums.iter_mut().find(|(m, _)| m == k) {
                    Some((_, s)) => *s += v,
                    None => sums.push((k.clone(), *v)),
                }
            }
        }
    }
    assert!(n > 0);
    (
        sums.into_iter().map(|(k, s)| (k, s / n as f64)).collect(),
        ret / n as f64,
    )
}

#[test]
fn standing_still_is_what_the_rewards_ask_for_at_a_zero_command() {
    let (terms, standing) = standing_episodes(3.0, |_| 0.0);
    let term = |k: &str| terms.iter().find(|(n, _)| n == k).unwrap().1;
    // Every tracking term near its maximum (weights 1, 0.5, 0.5 per second): the base only
    // sways as the robot settles from its reset 1.5 cm above the ground (vx ≈ 0.03 m/s).
    for (k, w) in [
        ("rew_tracking_x", 1.0),
        ("rew_tracking_y", 0.5),
        ("rew_tracking_yaw", 0.5),
    ] {
        assert!(term(k) > 0.85 * w, "{k}: {} of {w}", term(k));
    }
    // Moving about (open-loop noise on the joints) earns less.
    let mut lcg = 7u64;
    let (_, noisy) = standing_episodes(3.0, |_| {
        lcg = lcg
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((lcg >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 1.0
    });
    assert!(standing > noisy, "standing {standing} vs moving {noisy}");
}

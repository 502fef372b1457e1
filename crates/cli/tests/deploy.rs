//! The robot-side controller computes what the policy was trained on: a checkpoint exported as
//! a policy bundle (`dppo export --deploy`) drives the MuJoCo env, and at every step the
//! controller's `proprio` frame and history — built from the robot state alone (joints, IMU
//! orientation and rate, estimated base velocity) — equal the env's, except the gait phase,
//! which the env draws at random and the controller starts at 0.

mod common;

use common::dppo;
use dppo_deploy::{Controller, PolicyBundle, RobotState};
use dppo_locomotion::{EnvConfig, LocomotionEnv, RobotDescription};
use dppo_terrain::{CurriculumConfig, TerrainConfig, TerrainType};
use dppo_vecenv::VecEnv;

/// Settings under which env and controller see the same thing: no noise, no randomisation,
/// one gait.
const SETS: [&str; 10] = [
    "env.observations.noise_level=0.0",
    "env.domain_rand.enabled=false",
    "env.gait.cycle_time=[0.8, 0.8]",
    "env.gait.swing_ratio=[0.4, 0.4]",
    "env.commands.lin_vel_x=[0.5, 0.5]",
    "env.commands.lin_vel_y=[0.0, 0.0]",
    "env.commands.ang_vel_yaw=[0.0, 0.0]",
    "env.commands.standing_fraction=0.0",
    "terrain.types=[\"flat\"]",
    "train.num_steps_per_env=8",
];

#[test]
fn the_controller_observes_what_the_env_does() {
    controller_matches_env(None, false);
}

/// With the gait's phase-rate action, the controller runs its clock at the policy's rate as the
/// env does: the cycle time it observes follows the env's at every step.
#[test]
fn the_controller_runs_the_clock_at_the_policys_rate() {
    controller_matches_env(Some([0.5, 1.5]), false);
}

/// With `phase_rate_per_swing` the controller's rate changes only where a leg's swing begins.
#[test]
fn the_controller_holds_a_per_swing_rate_through_the_step() {
    controller_matches_env(Some([0.5, 1.5]), true);
}

fn controller_matches_env(phase_rate_action: Option<[f64; 2]>, per_swing: bool) {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut cmd = dppo();
    cmd.args([
        "train",
        "--envs",
        "4",
        "--iterations",
        "1",
        "--threads",
        "1",
    ]);
    for s in SETS {
        cmd.args(["--set", s]);
    }
    if let Some([lo, hi]) = phase_rate_action {
        cmd.args(["--set", &format!("env.gait.phase_rate_action=[{lo}, {hi}]")]);
    }
    if per_swing {
        cmd.args(["--set", "env.gait.phase_rate_per_swing=true"]);
    }
    let o = cmd.arg("--out").arg(&run).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bundle_dir = dir.path().join("bundle");
    let o = dppo()
        .args(["export", "--checkpoint"])
        .arg(&run)
        .arg("--deploy")
        .arg(&bundle_dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bundle = PolicyBundle::load(&bundle_dir).unwrap();
    let deploy = bundle.deploy().clone();
    let mut controller = Controller::new(bundle).unwrap();

    let mut cfg = EnvConfig {
        num_envs: 1,
        ..Default::default()
    };
    cfg.observations.noise_level = 0.0;
    cfg.domain_rand.enabled = false;
    cfg.gait.cycle_time = [0.8, 0.8];
    cfg.gait.swing_ratio = [0.4, 0.4];
    cfg.commands.lin_vel_x = [0.5, 0.5];
    cfg.commands.lin_vel_y = [0.0, 0.0];
    cfg.commands.ang_vel_yaw = [0.0, 0.0];
    cfg.commands.standing_fraction = 0.0;
    cfg.gait.phase_rate_action = phase_rate_action;
    cfg.gait.phase_rate_per_swing = per_swing;
    let terrain = TerrainConfig {
        types: vec![TerrainType::Flat],
        ..Default::default()
    };
    let robot = RobotDescription::default_humanoid();
    let mut env =
        LocomotionEnv::new(cfg, &terrain, &CurriculumConfig::default(), &robot, 3).unwrap();
    env.reset();
    let index = env.world().index.clone();
    let proprio = 16 + 3 * index.joints.len();
    // The env starts at a random phase, the controller at 0: under a per-swing rate their swings
    // begin at other steps, so the cycle time is compared only for a per-step rate.
    let phase: &[usize] = if per_swing {
        &[proprio - 4, proprio - 3, proprio - 1]
    } else {
        &[proprio - 4, proprio - 3]
    };
    let mut last: Option<(f64, f64)> = None;
    let mut rate_changes = 0;
    for step in 0..80 {
        let e = &env.envs()[0];
        let m = dppo_locomotion::env::measured_state(e.data(), &index);
        let state = RobotState {
            q: &m.q,
            qd: &m.qd,
            orientation: m.orientation,
            ang_vel: m.ang_vel,
            position: m.position,
            lin_vel: m.lin_vel,
        };
        let command = e.command();
        let out = controller.step(&state, command, None).unwrap();
        let rate = out.phase_rate;
        let mut action: Vec<f32> = out.action.iter().map(|&v| v as f32).collect();
        if phase_rate_action.is_some() {
            action.push((out.phase_rate - 1.0) as f32);
        } else {
            assert_eq!(out.phase_rate, 1.0);
        }
        for ((t, a), q0) in out.targets.iter().zip(out.action).zip(&deploy.q_default) {
            assert!((t - (q0 + deploy.action_scale * a)).abs() < 1e-12);
        }
        let (frame, history, _) = controller.observations();
        if per_swing {
            let n = frame.len();
            let observed = f64::atan2(frame[n - 4] as f64, frame[n - 3] as f64);
            let observed = (observed / std::f64::consts::TAU).rem_euclid(1.0);
            if let Some((phase_before, rate_before)) = last
                && rate != rate_before
            {
                // A swing began (leg offsets 0 and 0.5) between the two observations.
                let crossed =
                    |o: f64| (observed + o).rem_euclid(1.0) < (phase_before + o).rem_euclid(1.0);
                assert!(
                    crossed(0.0) || crossed(0.5),
                    "step {step}: the rate changed at phase {observed} (from {phase_before})"
                );
                rate_changes += 1;
            }
            last = Some((observed, rate));
        }
        let env_frame = env.observations().row("proprio", 0).unwrap();
        let env_history = env.observations().row("history", 0).unwrap();
        for (k, (c, s)) in frame.iter().zip(env_frame).enumerate() {
            if !phase.contains(&k) {
                assert!(
                    (c - s).abs() < 1e-5,
                    "step {step}, proprio[{k}]: {c} vs env {s}"
                );
            }
        }
        for (k, (c, s)) in history.iter().zip(env_history).enumerate() {
            if !phase.contains(&(k % proprio)) {
                assert!(
                    (c - s).abs() < 1e-5,
                    "step {step}, history[{k}]: {c} vs env {s}"
                );
            }
        }
        let s = env.step(&action);
        assert!(
            !s.terminated[0] && !s.truncated[0],
            "step {step}: the episode ended"
        );
    }
    if per_swing {
        assert!(rate_changes >= 2, "the rate changed {rate_changes} times");
    }
}

/// `dppo deploy --sim2sim` runs the controller against MuJoCo at 1 kHz and reports the suite;
/// a physics step that does not divide the policy period is refused in one line.
#[test]
fn sim2sim_runs_the_controller_and_refuses_a_bad_physics_step() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    common::tiny_run(&run);
    let o = dppo()
        .args(["deploy", "--sim2sim", "--checkpoint"])
        .arg(&run)
        .args(["--episodes", "1", "--threads", "1", "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["decimation"], 20);
    assert!(report["episodes"].as_u64().unwrap() >= 9, "{report}");
    let o = dppo()
        .args(["deploy", "--sim2sim", "--checkpoint"])
        .arg(&run)
        .args(["--physics-dt", "0.003"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("--physics-dt"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}

/// The shipped policies survive the robot-side controller: `dppo deploy --sim2sim` of the
/// built-in teachers and student (1 kHz physics, each robot's scan from its own depth camera
/// and elevation map) crosses every flat tile at every evaluation command. Before the
/// controller's whole action (the phase-rate action included) reached the env row by row,
/// every robot but the first fell.
#[test]
fn sim2sim_of_the_built_in_policies_crosses_flat_ground() {
    for checkpoint in ["teacher", "teacher-robust", "student"] {
        let o = dppo()
            .args(["deploy", "--sim2sim", "--checkpoint", checkpoint])
            .args(["--terrain", "flat:0", "--episodes", "6", "--seed", "13"])
            .args(["--threads", "2", "--json"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(report["episodes"], 6, "{report}");
        assert_eq!(report["success_rate"], 1.0, "{checkpoint}: {report}");
        assert_eq!(report["fall_rate"], 0.0, "{checkpoint}: {report}");
    }
}

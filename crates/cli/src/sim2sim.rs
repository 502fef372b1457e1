//! `dppo deploy --sim2sim`: the robot-side controller (`dppo-deploy`) against MuJoCo at another
//! physics rate than training (1 kHz PD by default, as humanoid-gym's sim2sim), on the
//! evaluation suite. The controller reads what a robot measures — joint positions and
//! velocities, the base orientation and angular rate, the base position and velocity an
//! estimator gives — and point clouds from each robot's simulated depth camera; it never sees
//! the env's observations. What works only at the training settings (the physics step, the
//! observation code of the env, the noise model instead of a map) fails here.

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Args;
use dppo_deploy::{Controller, DeployConfig, DepthFrame, PolicyBundle, RobotState};
use dppo_locomotion::LocomotionEnv;
use dppo_locomotion::depth::DepthCamera;
use dppo_locomotion::env::measured_state;
use dppo_locomotion::eval::{self, SuiteConfig};
use dppo_locomotion::robot::RobotIndex;
use dppo_perception::DepthCameraConfig as CameraConfig;
use dppo_terrain::Heightfield;
use dppo_vecenv::VecEnv;
use serde_json::json;

use crate::config::Config;
use crate::policy::{load_policy, resolve_checkpoint, run_config};
use crate::{CommonArgs, runtime};

/// Options of `dppo deploy`.
#[derive(Args)]
pub struct DeployArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Run the controller against MuJoCo (the only mode so far).
    #[arg(long, required = true)]
    pub sim2sim: bool,
    /// A checkpoint (`model_N`, or any of its files), a run folder (its newest checkpoint), or
    /// `teacher` / `teacher-robust` / `student`: the built-in ones.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Terrain rows, `TYPE` or `TYPE:LEVEL` (repeatable); default: the evaluation suite.
    #[arg(long = "terrain", value_name = "TYPE[:LEVEL]")]
    pub terrains: Vec<String>,
    /// Episodes per row.
    #[arg(long, default_value_t = 4)]
    pub episodes: usize,
    /// The suite: `default` (the terrain rows) or `robustness` (as `dppo eval --suite`).
    #[arg(long, value_enum, default_value_t = crate::eval::Suite::Default)]
    pub suite: crate::eval::Suite,
    /// Run every row under a perturbation, `NAME=VALUE` (as `dppo eval --perturb`).
    #[arg(long = "perturb", value_name = "NAME=VALUE")]
    pub perturb: Vec<String>,
    /// Physics step (s); the PD loop runs at this rate, the controller at the policy rate.
    #[arg(long, default_value_t = 0.001)]
    pub physics_dt: f64,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &DeployArgs) -> Result<()> {
    runtime::check_mujoco()?;
    dppo_nn::memory::keep_freed_memory();
    runtime::init_threads(args.common.threads)?;
    let stem = resolve_checkpoint(&args.checkpoint)?;
    let cfg = run_config(&args.common, &stem)?;
    let robot = runtime::robot(&cfg)?;
    let runner = load_policy(&cfg, &robot, &stem)?;
    let bundle = crate::deploy::bundle(&cfg, &robot, &runner, &stem)?;
    let sim = sim_config(&cfg, bundle.deploy(), args.physics_dt)?;
    let (cases, perturbations) =
        crate::eval::suite_rows(args.suite, &args.terrains, &args.perturb, &cfg)?;
    let suite = SuiteConfig {
        cases,
        episodes: args.episodes.max(1),
        commands: eval::DEFAULT_COMMANDS.to_vec(),
        noise_scale: 1.0,
        seed: cfg.seed,
        perturbations,
    };
    let mut robots = Sim2Sim::new(bundle, cfg.env.perception.camera.clone());
    let t0 = std::time::Instant::now();
    let rows = eval::evaluate_with_env(&sim.env, &sim.terrain, &robot, &suite, |env, actions| {
        robots.act(env, actions)
    })?;
    let seconds = t0.elapsed().as_secs_f64();
    let n: usize = rows.iter().map(|r| r.episodes).sum();
    let mean = |f: &dyn Fn(&eval::EvalRow) -> f64| {
        rows.iter().map(|r| f(r) * r.episodes as f64).sum::<f64>() / n.max(1) as f64
    };
    if args.json {
        println!(
            "{}",
            json!({
                "checkpoint": stem.display().to_string(),
                "physics_dt": args.physics_dt,
                "decimation": sim.env.decimation,
                "success_rate": mean(&|r| r.success_rate),
                "fall_rate": mean(&|r| r.fall_rate),
                "episodes": n,
                "seconds": seconds,
                "rows": rows,
            })
        );
    } else {
        println!(
            "sim2sim: {} through dppo-deploy's controller, physics at {} s ({} sub-steps per policy step), scan from each robot's elevation map\n",
            stem.display(),
            args.physics_dt,
            sim.env.decimation
        );
        println!(
            "| perturbation | terrain | level | episodes | success | falls | distance (m) | err vx |"
        );
        println!("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |");
        for r in &rows {
            println!(
                "| {} | {} | {} | {} | {:.2} | {:.2} | {:.2} | {:.3} |",
                match r.value {
                    Some(v) => format!("{}={v}", r.perturbation),
                    None => r.perturbation.clone(),
                },
                r.terrain,
                r.level,
                r.episodes,
                r.success_rate,
                r.fall_rate,
                r.mean_distance_m,
                r.tracking_error.vx
            );
        }
        println!(
            "\nall: success {:.2}, falls {:.2} over {n} episodes ({seconds:.1} s)",
            mean(&|r| r.success_rate),
            mean(&|r| r.fall_rate)
        );
    }
    Ok(())
}

/// The config of the simulated robot: `cfg`'s env with physics at `physics_dt` (the PD loop
/// runs at that rate, the controller at the policy rate) and the gait fixed at the
/// controller's, so that the env's clock can run in step with the controller's.
pub fn sim_config(cfg: &Config, deploy: &DeployConfig, physics_dt: f64) -> Result<Config> {
    let policy_dt = cfg.env.step_dt();
    let decimation = (policy_dt / physics_dt).round();
    if !(physics_dt > 0.0 && decimation >= 1.0)
        || (decimation * physics_dt - policy_dt).abs() > 1e-9
    {
        bail!("--physics-dt {physics_dt} must divide the policy period {policy_dt} s");
    }
    let mut sim = cfg.clone();
    sim.env.sim_dt = physics_dt;
    sim.env.decimation = decimation as usize;
    sim.env.gait.cycle_time = [deploy.cycle_time; 2];
    sim.env.gait.swing_ratio = [deploy.swing_ratio; 2];
    Ok(sim)
}

/// One simulated robot: its controller, its depth camera and the policy steps since its
/// episode began.
pub struct SimRobot {
    /// The robot-side controller.
    pub controller: Controller,
    camera: DepthCamera,
    steps: usize,
}

/// The robots of a sim2sim run, one per env, each driving its env through its own controller.
pub struct Sim2Sim {
    bundle: PolicyBundle,
    camera: CameraConfig,
    /// One per env, made at the first step.
    pub robots: Vec<SimRobot>,
    /// The robot's indices and the terrain, copied once (the envs are borrowed mutably).
    world: Option<(RobotIndex, Heightfield)>,
}

impl Sim2Sim {
    /// Robots that run `bundle`, each with a depth camera of `camera`'s settings.
    pub fn new(bundle: PolicyBundle, camera: CameraConfig) -> Self {
        Self {
            bundle,
            camera,
            robots: Vec::new(),
            world: None,
        }
    }

    /// One policy step of every robot: each controller reads its env's robot state (and a
    /// depth frame every `steps_per_frame` steps) and its whole policy action becomes the env's
    /// action row (`actions`, `[num_envs × action_dim]`), which the env decodes with training's
    /// own code. At an episode's first step (also after the env reset itself) the controller starts over and the env's gait clock
    /// is put at the controller's phase, so that both clocks run on the same decoded rates.
    pub fn act(&mut self, env: &mut LocomotionEnv, actions: &mut [f32]) -> Result<(), String> {
        let (index, field) = self.world.get_or_insert_with(|| {
            let w = env.world();
            (w.index.clone(), w.terrain.field().clone())
        });
        if self.robots.is_empty() {
            for (i, e) in env.envs().iter().enumerate() {
                let camera =
                    DepthCamera::new(self.camera.clone(), e.data().model(), index, i as u64)?;
                let controller = Controller::new(self.bundle.clone()).map_err(|e| e.to_string())?;
                self.robots.push(SimRobot {
                    controller,
                    camera,
                    steps: 0,
                });
            }
        }
        let width = env.spec().action_dim;
        let every = self.camera.steps_per_frame.max(1);
        for (i, e) in env.envs_mut().iter_mut().enumerate() {
            let robot = &mut self.robots[i];
            let first = e.episode_steps() == 0;
            if first {
                // A new episode: the robot was put down again.
                robot.controller.reset();
                robot.steps = 0;
            }
            let frame = robot
                .steps
                .is_multiple_of(every)
                .then(|| robot.camera.capture(e.data_mut(), field, true));
            robot.steps += 1;
            let m = measured_state(e.data(), index);
            let state = RobotState {
                q: &m.q,
                qd: &m.qd,
                orientation: m.orientation,
                ang_vel: m.ang_vel,
                position: m.position,
                lin_vel: m.lin_vel,
            };
            let depth = frame.as_ref().map(|f| DepthFrame {
                points: &f.points,
                sensor: [f.sensor[0] as f32, f.sensor[1] as f32, f.sensor[2] as f32],
            });
            let out = robot
                .controller
                .step(&state, e.command(), depth)
                .map_err(|e| e.to_string())?;
            let row = &mut actions[i * width..(i + 1) * width];
            if out.policy_action.len() != width {
                return Err(format!(
                    "the controller's policy has {} actions, the env takes {width}",
                    out.policy_action.len()
                ));
            }
            row.copy_from_slice(out.policy_action);
            if first {
                e.set_gait_phase(robot.controller.gait().phase);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use dppo_locomotion::RobotDescription;
    use dppo_locomotion::eval::EvalCase;
    use dppo_terrain::TerrainType;
    use dppo_vecenv::Observations;

    use super::*;

    fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    /// Regression: the controller's 18 joint actions were written at a stride of 18 into the
    /// env's rows of 19 (the phase-rate action), so every robot but the first was driven by a
    /// neighbour's shifted action and fell. Here every shipped policy drives several envs
    /// through the real sim2sim path at training's physics step, and at every step each
    /// controller must agree with its env and with training's inference: the env's PD targets
    /// decoded from the row the controller wrote equal the controller's own, both gait clocks
    /// (phase and rate) are equal, the controller's `proprio` frame equals the env's, and
    /// training's forward pass on the controller's observations gives the controller's action.
    /// A runtime that decodes a policy's action differently from training fails one of these.
    #[test]
    fn every_shipped_policy_is_decoded_by_the_controller_as_by_training() {
        let names: Vec<&str> = crate::builtin::BUILTINS.iter().map(|b| b.name).collect();
        assert!(
            ["teacher", "teacher-robust", "student"]
                .iter()
                .all(|n| names.contains(n)),
            "{names:?}"
        );
        for name in names {
            controller_agrees_with_training(name);
        }
    }

    fn controller_agrees_with_training(name: &str) {
        let stem = resolve_checkpoint(Path::new(name)).unwrap();
        let cfg = run_config(&CommonArgs::default(), &stem).unwrap();
        let robot = RobotDescription::default_humanoid();
        let runner = load_policy(&cfg, &robot, &stem).unwrap();
        let bundle = crate::deploy::bundle(&cfg, &robot, &runner, &stem).unwrap();
        let mut sim = sim_config(&cfg, bundle.deploy(), cfg.env.sim_dt).unwrap();
        sim.env.observations.noise_level = 0.0;
        let has_phase_action = cfg.env.gait.phase_rate_action.is_some();
        let suite = SuiteConfig {
            cases: vec![EvalCase {
                terrain: TerrainType::Flat,
                level: 0,
            }],
            episodes: 3,
            commands: eval::DEFAULT_COMMANDS.to_vec(),
            noise_scale: 1.0,
            seed: 5,
            perturbations: vec![dppo_locomotion::perturbation::Perturbation::nominal()],
        };
        let mut robots = Sim2Sim::new(bundle, cfg.env.perception.camera.clone());
        // The controllers' targets and clock rates of the last step, per env.
        let mut last: Vec<Option<(Vec<f64>, f64)>> = Vec::new();
        let (mut checked, mut rate_changes) = (0usize, 0usize);
        let rows = eval::evaluate_with_env(&sim.env, &sim.terrain, &robot, &suite, |env, actions| {
            let n = env.envs().len();
            last.resize(n, None);
            // What the env decoded from the rows written at the last step (its targets and the
            // rate its clock ran at), and the observations it wrote after it, read before the
            // controllers step.
            let before: Vec<(bool, Vec<f64>, f64)> = env
                .envs()
                .iter()
                .map(|e| (e.episode_steps() == 0, e.probe(env.world()).target, e.gait().rate))
                .collect();
            let env_obs = env.observations().clone();
            let group = |g: &str| env_obs.names.iter().position(|n| n == g).unwrap();
            let proprio_dim = env_obs.dims[group("proprio")];
            robots.act(env, actions)?;
            let width = env.spec().action_dim;
            for i in 0..n {
                let (reset, env_target, env_rate) = &before[i];
                let c = &robots.robots[i].controller;
                let e = &env.envs()[i];
                let (frame, history, scan) = c.observations();
                // The controller advanced its clock at this step's start, the env at the end of
                // the last one: the same phase.
                if c.gait().phase != e.gait().phase {
                    return Err(format!(
                        "{name}: env {i}: controller phase {}, env's {}",
                        c.gait().phase,
                        e.gait().phase
                    ));
                }
                if !*reset && let Some((targets, rate)) = &last[i] {
                    if targets != env_target {
                        return Err(format!(
                            "{name}: env {i}: the env decoded targets {env_target:?}, the controller {targets:?}"
                        ));
                    }
                    if rate != env_rate {
                        return Err(format!(
                            "{name}: env {i}: the env's clock ran at {env_rate}, the controller's at {rate}"
                        ));
                    }
                    let row = &env_obs.buffers[group("proprio")][i * proprio_dim..(i + 1) * proprio_dim];
                    let worst = max_abs_diff(row, frame);
                    if worst > 1e-4 {
                        return Err(format!("{name}: env {i}: proprio differs by {worst}"));
                    }
                    checked += 1;
                }
                // Training's forward pass on the controller's observations (the groups the
                // actor does not read from the env).
                let obs = Observations {
                    names: env_obs.names.clone(),
                    dims: env_obs.dims.clone(),
                    buffers: env_obs
                        .names
                        .iter()
                        .zip(&env_obs.dims)
                        .zip(&env_obs.buffers)
                        .map(|((g, &d), b)| match g.as_str() {
                            "proprio" => frame.to_vec(),
                            "history" => history.to_vec(),
                            "scan" | "scan_clean" => scan.to_vec(),
                            _ => b[i * d..(i + 1) * d].to_vec(),
                        })
                        .collect(),
                };
                let mut a = vec![0.0f32; width];
                runner.act_deterministic(&obs, &mut a).map_err(|e| e.to_string())?;
                let worst = max_abs_diff(&a, &actions[i * width..(i + 1) * width]);
                if worst > 1e-4 {
                    return Err(format!(
                        "{name}: env {i}: training's action differs from the controller's by {worst}"
                    ));
                }
                if has_phase_action && c.gait().rate != 1.0 {
                    rate_changes += 1;
                }
                last[i] = Some((c.targets().to_vec(), c.gait().rate));
            }
            Ok(())
        })
        .unwrap();
        assert!(checked > 300, "{name}: only {checked} steps compared");
        if has_phase_action {
            assert!(
                rate_changes > 0,
                "{name}: the policy never moved the clock's rate"
            );
        }
        assert!(
            rows.iter().all(|r| r.success_rate == 1.0),
            "{name}: {rows:?}"
        );
    }
}

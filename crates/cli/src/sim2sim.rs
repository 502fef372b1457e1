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
use dppo_deploy::{Controller, DepthFrame, RobotState};
use dppo_locomotion::depth::DepthCamera;
use dppo_locomotion::env::measured_state;
use dppo_locomotion::eval::{self, SuiteConfig};
use serde_json::json;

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
    /// `teacher` / `student`: the built-in ones.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Terrain rows, `TYPE` or `TYPE:LEVEL` (repeatable); default: the evaluation suite.
    #[arg(long = "terrain", value_name = "TYPE[:LEVEL]")]
    pub terrains: Vec<String>,
    /// Episodes per row.
    #[arg(long, default_value_t = 4)]
    pub episodes: usize,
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
    let robot = runtime::robot(&args.common)?;
    let runner = load_policy(&cfg, &robot, &stem)?;
    let bundle = crate::deploy::bundle(&cfg, &robot, &runner, &stem)?;
    let policy_dt = cfg.env.step_dt();
    let decimation = (policy_dt / args.physics_dt).round();
    if !(args.physics_dt > 0.0 && decimation >= 1.0)
        || (decimation * args.physics_dt - policy_dt).abs() > 1e-9
    {
        bail!(
            "--physics-dt {} must divide the policy period {policy_dt} s",
            args.physics_dt
        );
    }
    let mut sim = cfg.clone();
    sim.env.sim_dt = args.physics_dt;
    sim.env.decimation = decimation as usize;
    let cases = crate::eval::parse_cases(&args.terrains, &cfg)?;
    let suite = SuiteConfig {
        cases,
        episodes: args.episodes.max(1),
        commands: eval::DEFAULT_COMMANDS.to_vec(),
        noise_scale: 1.0,
        seed: cfg.seed,
    };
    let camera_cfg = cfg.env.perception.camera.clone();
    let every = camera_cfg.steps_per_frame.max(1);
    let mut robots: Vec<(Controller, DepthCamera, usize)> = Vec::new();
    // The robot's indices and the terrain, copied once (the envs are borrowed mutably below).
    let mut world = None;
    let t0 = std::time::Instant::now();
    let rows = eval::evaluate_with_env(&sim.env, &sim.terrain, &robot, &suite, |env, actions| {
        let (index, field) = world.get_or_insert_with(|| {
            let w = env.world();
            (w.index.clone(), w.terrain.field().clone())
        });
        if robots.is_empty() {
            for (i, e) in env.envs().iter().enumerate() {
                let cam = DepthCamera::new(camera_cfg.clone(), e.data().model(), index, i as u64)?;
                let c = Controller::new(bundle.clone()).map_err(|e| e.to_string())?;
                robots.push((c, cam, 0));
            }
        }
        let a_n = index.joints.len();
        for (i, e) in env.envs_mut().iter_mut().enumerate() {
            let (controller, cam, steps) = &mut robots[i];
            if e.finished.is_some() {
                controller.reset();
                *steps = 0;
            }
            let frame = (*steps % every == 0).then(|| cam.capture(e.data_mut(), field, true));
            *steps += 1;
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
            let out = controller
                .step(&state, e.command(), depth)
                .map_err(|e| e.to_string())?;
            for (dst, &v) in actions[i * a_n..(i + 1) * a_n].iter_mut().zip(out.action) {
                *dst = v as f32;
            }
        }
        Ok(())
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
        println!("| terrain | level | episodes | success | falls | distance (m) | err vx |");
        println!("| --- | ---: | ---: | ---: | ---: | ---: | ---: |");
        for r in &rows {
            println!(
                "| {} | {} | {} | {:.2} | {:.2} | {:.2} | {:.3} |",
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

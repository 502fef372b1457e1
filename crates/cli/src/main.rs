//! `dppo`: the command-line front of the framework. It parses arguments, loads configs, wires the
//! libraries together and maps errors to exit codes; it holds no algorithm.

mod bench;
mod builtin;
#[cfg(test)]
mod cli_doc;
mod compare;
mod config;
mod demo;
mod deploy;
mod eval;
mod export;
mod pipeline;
mod play;
mod plot;
mod policy;
mod ranks;
mod run_dir;
mod runtime;
mod schedule;
mod sim2sim;
mod student;
mod train;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};

use config::Config;

#[derive(Parser)]
#[command(
    name = "dppo",
    version,
    about = "Two-stage Distillation-PPO training of perceptive humanoid locomotion"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Inspect configs.
    Config {
        #[command(subcommand)]
        action: ConfigAction,
    },
    /// The main job on a small budget: the built-in teacher evaluated on the terrain suite, one
    /// `play` episode with its video, and a short continuation of its training, in one folder.
    ///
    /// The main job on a small budget: evaluation on the terrain suite, one `play` episode with its
    /// video, `K` more iterations of the checkpoint's training (default: the built-in teacher, 10
    /// iterations), all in `DIR` (default `runs/pipeline`) with a `README.md` and the commands it
    /// ran; finished steps are skipped on a rerun.
    Pipeline(pipeline::PipelineArgs),
    /// Train a policy (the PPO teacher or a stage-2 student; logs, checkpoints, exact resume).
    ///
    /// `dppo train --stage teacher [--envs N] [--iterations K] [--seed S] [--out DIR] [--resume]`:
    /// PPO on the teacher env (clean scan dots, 50-frame history); one log line per iteration and a
    /// progress bar; TensorBoard events and `progress.csv` in `DIR` (default `runs/teacher`), with
    /// every reward term, distance and tracking error of the finished episodes, and every
    /// `runner.eval_interval` iterations (50) the evaluation suite's success, falls, distance and
    /// tracking error; a checkpoint every `runner.save_interval` iterations and at the end
    /// (`model_N.safetensors` weights that PyTorch's `safetensors` loads,
    /// `model_N.optim.safetensors`, `model_N.json` sidecar, `model_N.curriculum.json`), each
    /// written to a temporary file and renamed. Each checkpoint restarts every env from a seed
    /// (which is what makes a resume exact), so `runner.save_interval × train.num_steps_per_env`
    /// must cover an episode (`env.episode_length_s`): a training where it does not is refused
    /// before it starts, unless it ends by its first checkpoint. `--resume` continues from the newest checkpoint;
    /// `--iterations` is the run's total, so the same command with `--resume` finishes the same
    /// run, bit-identical to a run that never stopped (the products sum in a fixed order
    /// whatever the CPU's caches and vector width; docs/ARCHITECTURE.md). A `[[schedule]]` in the
    /// config changes keys from given iterations on (`recipes/teacher.toml`; docs/TRAINING.md).
    /// `--resume-or-start` resumes when `DIR` holds a run (from its saved `config.toml`, whatever
    /// `--config` says) and starts one otherwise, so one command line starts and finishes a run.
    /// A training holds its folder (`dppo.lock`, its pid): a second one into it is
    /// refused naming the holder, and the lock of a killed run is taken over.
    ///
    /// `dppo train --stage student --teacher CHECKPOINT [--method dppo|distill|rl|rl-init] [--out
    /// DIR]`: stage 2 (docs/STUDENT.md): the teacher's networks with the actor on the noisy `scan`;
    /// `dppo` learns `α·‖π_teacher − π_student‖² + β·L_PPO` (α = β = 0.5, `[train.student]`) from
    /// the teacher's weights, normaliser and optimiser, the teacher labelling every state the
    /// student visits on its clean view; `distill` the MSE alone (DAgger), `rl` PPO from scratch,
    /// `rl-init` PPO from the teacher's weights. Logs, checkpoints and exact `--resume` as for the
    /// teacher (the run's `config.toml` names the teacher).
    ///
    /// `dppo train --task pit-jumper [--stage student --method M --teacher T]`: the same stages on
    /// the built-in perceptive toy task (a point mass jumping pits it sees in a noisy height scan;
    /// seconds per run), with the same run folders.
    Train(train::TrainArgs),
    /// Evaluate a checkpoint's deterministic policy on the terrain suite (success, falls,
    /// distance, tracking error per terrain type and level).
    ///
    /// Deterministic episodes on a fixed, seeded suite (with `--perception elevation-map` the
    /// student's scan comes from each robot's depth camera through an elevation map; the report
    /// gives the scan error against the true terrain either way) (every terrain type at four
    /// levels, commands 0.4 / 0.7 / 1.0 m/s): per row success rate (crossed the tile before any
    /// fall) with its Wilson 95 % interval, fall rate, distance, tracking error (vx, vy, yaw); a
    /// Markdown table or one JSON object (docs/EVALUATION.md); `--suite robustness` runs flat:0 and
    /// stairs_up:6 under each perturbation of the robustness suite (friction 0.3 / 1.5, a 5 kg
    /// payload, motor strength 0.8, PD gains ±20 %, latency 20 / 40 ms, proprioceptive noise 1× /
    /// 2× legged_gym's, pushes of 0.5–1.5 m/s forward and sideways), `--perturb NAME=VALUE` any
    /// suite's rows under one (docs/EVALUATION.md).
    Eval(eval::EvalArgs),
    /// Run one episode of a checkpoint's policy and write its trajectory (CSV), plots of velocity
    /// and foot contacts (PNG) and a video (GIF).
    ///
    /// One episode (under one perturbation of the robustness suite with `--perturb`, e.g.
    /// `push_sideways=1.0`, a push at 5 s): `trajectory.csv` (a row per policy step: the base,
    /// the command, the gait clock, each foot's force, contact, position and clearance over the
    /// terrain, a flag for a touch the strict rule would end on, every joint's position and
    /// target), `velocity.png` (base velocity against the command), `contacts.png` (foot contacts against the gait's expected stance), `video.gif`
    /// (640 × 360, MuJoCo's renderer, camera following the robot; an orange robot on a checker of
    /// 0.5 m squares, with its shadow; `--format mp4` writes `video.mp4` through `ffmpeg` where it
    /// is installed — no Rust crate encodes H.264 without building a C codec), `still.png` (its
    /// middle frame) and a one-line summary (duration, end, distance, tracking error).
    Play(play::PlayArgs),
    /// Write a checkpoint's actor as ONNX (normaliser, encoders, MLP; named inputs) with golden
    /// test vectors beside it.
    ///
    /// `dppo export --checkpoint PATH --deploy DIR`: the policy bundle the controller loads
    /// (`deploy.json`: networks, observation statistics, joints, gains, scales, gait, scan and map
    /// settings; `policy.safetensors`).
    ///
    /// `dppo export --checkpoint PATH --onnx OUT.onnx`: the actor as ONNX (IR 8, opset 17): the
    /// observation normaliser as explicit ops, the scan and history encoders and the MLP; inputs
    /// named after the observation groups (`proprio`, `scan_clean`, `history`, `[batch, width]`
    /// float32), output `actions` (the joints', then, for a policy trained with
    /// `env.gait.phase_rate_action`, the gait clock's rate action, which with
    /// `env.gait.phase_rate_per_swing` a runtime takes only at the first step after a leg's swing
    /// begins, as `dppo-deploy`'s controller does); beside it `OUT.vectors.json`, three named input
    /// sets with the actions our forward pass gives, to check another runtime against (tract in the
    /// tests to 1e-5; onnxruntime 1.32 loads it and matches the vectors to 6e-7).
    Export(export::ExportArgs),
    /// Draw a run's learning curves (return, episode length, terrain level, evaluation success,
    /// tracking error, action σ) as PNGs from its progress.csv.
    ///
    /// Learning curves from the run's `progress.csv` against env steps: return, episode length,
    /// curriculum level, evaluation success and falls, tracking error, action σ (PNGs in
    /// `RUN_DIR/plots`).
    Plot(plot::PlotArgs),
    /// The paper's comparison table from finished student runs: training difficulty, success
    /// and tracking at nominal noise, success against noise (Markdown, JSON, PNG plots).
    ///
    /// The paper's comparison table from finished student runs (training difficulty, success and
    /// tracking at nominal noise, success at 0–3 × nominal noise and its AUC, on the humanoid the
    /// mean success of each perturbation family of the robustness suite, mean ± std over seeds) as
    /// `comparison.md` / `.json`, with `learning_curves.png` and `noise_robustness.png`; refuses
    /// teacher runs, unfinished runs and unequal budgets; humanoid runs trained with `--robot` are
    /// evaluated with the same `--robot`. With `--world`, students of one world their teacher
    /// never saw against that teacher's two references, per row and rule, with training
    /// difficulty against the teacher's own success (`world.md` / `.json`, `world_curves.png`,
    /// `world_rows.png`; docs/STUDENT.md "The student's world").
    Compare(compare::CompareArgs),
    /// Run the teacher env for a while with a standing policy (optionally with open-loop action
    /// noise) and report what happens.
    ///
    /// Steps the teacher env (all observations and rewards on) with a standing policy and reports
    /// speed, falls, time-outs and the curriculum once per simulated second.
    Demo(DemoArgs),
    /// Run the robot-side controller (dppo-deploy) against MuJoCo at 1 kHz physics on the
    /// evaluation suite (`--sim2sim`): what works only at the training settings fails here.
    ///
    /// The robot-side controller (`dppo-deploy`: robot state, command and point clouds in, joint
    /// targets out) against MuJoCo at 1 kHz physics on the evaluation suite (or the robustness
    /// suite, or perturbed rows), each robot's scan from its own depth camera and elevation map;
    /// the policy's whole action (joints, then the gait clock's rate) is the env's action row, and
    /// the env's clock runs on the controller's phase.
    Deploy(sim2sim::DeployArgs),
    /// Measure speed.
    Bench {
        #[command(subcommand)]
        what: BenchWhat,
    },
}

#[derive(Subcommand)]
enum ConfigAction {
    /// Print the effective config (defaults, then --config, then --set).
    ///
    /// Prints the effective config as TOML, its `[[schedule]]` included; with `--at N`, the
    /// config of the schedule's stage that the iterations after the first N train in.
    Show(ShowArgs),
}

/// Options of `dppo config show`.
#[derive(Args)]
struct ShowArgs {
    #[command(flatten)]
    common: CommonArgs,
    /// Print the config of the schedule's stage in effect once N iterations are done.
    #[arg(long, value_name = "N")]
    at: Option<u64>,
}

#[derive(Subcommand)]
enum BenchWhat {
    /// Env stepping against bare `mj_step` on the same model, envs and threads.
    ///
    /// Env steps/s and physics steps/s against bare `mj_step` on the same model, envs and threads,
    /// measured in the same run; peak RSS.
    Env(bench::EnvBenchArgs),
    /// One full PPO iteration on the locomotion env (collect, then update).
    ///
    /// One full PPO iteration on the locomotion env: `collect_s` (of it `collect_env_step_s` in the
    /// env), `update_s`, `env_steps_per_s`.
    Iteration(bench::IterationBenchArgs),
    /// The PPO update and actor inference of the paper's networks.
    ///
    /// The PPO update (`update_samples_per_s`) and actor inference (`inference_samples_per_s`) of
    /// the paper's networks, their GFLOP/s, and what gemm alone reaches on this machine in the same
    /// run (`gemm_gflop_per_s`; `update_to_gemm` and `inference_to_gemm` pair each timed run with
    /// products timed beside it).
    Learn(bench::LearnBenchArgs),
    /// The perception pipeline: elevation-map fusion on one core.
    ///
    /// Elevation-map fusion on one core (`map_points_per_s`) and one depth-camera frame with the
    /// self-occlusion filter (`depth_frame_ms`).
    Perception(bench::PerceptionBenchArgs),
    /// One step of the robot-side controller (observations, map update, policy) on one core.
    ///
    /// One controller step on one core (observations, map update with a 3072-point frame, actor):
    /// `p50_ms`, `p99_ms`.
    Deploy(bench::DeployBenchArgs),
    /// What the ranks of a data-parallel run would spend per rollout, measured on one machine.
    ///
    /// The run's envs split into N shards seeded as N ranks' are, each stepped in turn with the
    /// policy and timed per step: `rollout_s` (the sum over steps of the slowest shard's step:
    /// the ranks meet at every step), `imbalance_s` (that less the mean shard's), `update_s`
    /// (one rank's PPO update over its share) per rank count (docs/DATA-PARALLEL.md).
    Ranks(bench::RanksBenchArgs),
}

/// Options every command that builds an env takes.
#[derive(Args, Clone, Debug, Default)]
pub struct CommonArgs {
    /// TOML file overriding the built-in defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override one value, e.g. `--set env.num_envs=256` (repeatable; applied after --config).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Robot TOML (its `mjcf` path is relative to the file); default: the one a run's
    /// `config.toml` records (a resume, a checkpoint's run), else the built-in humanoid.
    #[arg(long)]
    pub robot: Option<PathBuf>,
    /// Seed of the run (overrides the config's `seed`).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Worker threads (default: RAYON_NUM_THREADS, else all cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

impl CommonArgs {
    /// The effective config.
    pub fn config(&self) -> anyhow::Result<Config> {
        let mut sets = self.sets.clone();
        if let Some(seed) = self.seed {
            sets.push(format!("seed={seed}"));
        }
        let mut cfg = Config::load(self.config.as_deref(), &sets)?;
        if let Some(robot) = &self.robot {
            cfg.robot = Some(std::path::absolute(robot).unwrap_or_else(|_| robot.clone()));
        }
        Ok(cfg)
    }
}

#[derive(Args)]
struct DemoArgs {
    #[command(flatten)]
    common: CommonArgs,
    /// Number of envs.
    #[arg(long, default_value_t = 64)]
    envs: usize,
    /// Simulated seconds to run.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Open-loop Gaussian noise on the zero action, σ in action units (× action_scale rad):
    /// how long a robot survives the exploration noise of a fresh policy.
    #[arg(long, default_value_t = 0.0)]
    action_noise: f64,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // Under `mpirun` every rank is initialised here, and MPI finalised when this is dropped.
    #[cfg(feature = "mpi")]
    let universe = ranks::mpi_world::init();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            #[cfg(feature = "mpi")]
            if universe.is_some()
                && let Some(w) = ranks::mpi_world::get()
                && w.size() > 1
            {
                // The other ranks would wait in their next sum for ever: end them all.
                eprintln!("error: rank {}: {}", w.rank(), runtime::one_line_error(&e));
                ranks::mpi_world::abort();
            }
            eprintln!("error: {}", runtime::one_line_error(&e));
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Config {
            action: ConfigAction::Show(args),
        } => {
            let cfg = args.common.config()?;
            let shown = match args.at {
                Some(it) => cfg.stage_at(it)?,
                None => cfg,
            };
            print!("{}", shown.to_toml());
            Ok(())
        }
        Command::Pipeline(args) => pipeline::run(&args),
        Command::Train(args) => train::run(&args),
        Command::Eval(args) => eval::run(&args),
        Command::Play(args) => play::run(&args),
        Command::Export(args) => export::run(&args),
        Command::Plot(args) => plot::run(&args),
        Command::Compare(args) => compare::run(&args),
        Command::Deploy(args) => sim2sim::run(&args),
        Command::Demo(args) => demo::run(&args.common, args.envs, args.seconds, args.action_noise),
        Command::Bench {
            what: BenchWhat::Env(args),
        } => bench::env(&args),
        Command::Bench {
            what: BenchWhat::Iteration(args),
        } => bench::iteration(&args),
        Command::Bench {
            what: BenchWhat::Learn(args),
        } => bench::learn(&args),
        Command::Bench {
            what: BenchWhat::Perception(args),
        } => bench::perception(&args),
        Command::Bench {
            what: BenchWhat::Deploy(args),
        } => bench::deploy(&args),
        Command::Bench {
            what: BenchWhat::Ranks(args),
        } => bench::ranks(&args),
    }
}

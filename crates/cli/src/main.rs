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
mod episode_log;
mod eval;
mod export;
mod pipeline;
mod pit_jumper;
mod play;
mod plot;
mod policy;
mod run_dir;
mod runtime;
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
    Pipeline(pipeline::PipelineArgs),
    /// Train a policy (the PPO teacher or a stage-2 student; logs, checkpoints, exact resume).
    Train(train::TrainArgs),
    /// Evaluate a checkpoint's deterministic policy on the terrain suite (success, falls,
    /// distance, tracking error per terrain type and level).
    Eval(eval::EvalArgs),
    /// Run one episode of a checkpoint's policy and write its trajectory (CSV), plots of velocity
    /// and foot contacts (PNG) and a video (GIF).
    Play(play::PlayArgs),
    /// Write a checkpoint's actor as ONNX (normaliser, encoders, MLP; named inputs) with golden
    /// test vectors beside it.
    Export(export::ExportArgs),
    /// Draw a run's learning curves (return, episode length, terrain level, evaluation success,
    /// tracking error, action σ) as PNGs from its progress.csv.
    Plot(plot::PlotArgs),
    /// The paper's comparison table from finished student runs: training difficulty, success
    /// and tracking at nominal noise, success against noise (Markdown, JSON, PNG plots).
    Compare(compare::CompareArgs),
    /// Run the teacher env for a while with a standing policy (optionally with open-loop action
    /// noise) and report what happens.
    Demo(DemoArgs),
    /// Run the robot-side controller (dppo-deploy) against MuJoCo at 1 kHz physics on the
    /// evaluation suite (`--sim2sim`): what works only at the training settings fails here.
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
    Show(CommonArgs),
}

#[derive(Subcommand)]
enum BenchWhat {
    /// Env stepping against bare `mj_step` on the same model, envs and threads.
    Env(bench::EnvBenchArgs),
    /// One full PPO iteration on the locomotion env (collect, then update).
    Iteration(bench::IterationBenchArgs),
    /// The PPO update and actor inference of the paper's networks.
    Learn(bench::LearnBenchArgs),
    /// The perception pipeline: elevation-map fusion on one core.
    Perception(bench::PerceptionBenchArgs),
    /// One step of the robot-side controller (observations, map update, policy) on one core.
    Deploy(bench::DeployBenchArgs),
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
    /// Robot TOML (its `mjcf` path is relative to the file); default: the built-in humanoid.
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
        Config::load(self.config.as_deref(), &sets)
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
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", runtime::one_line_error(&e));
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Config {
            action: ConfigAction::Show(common),
        } => {
            print!("{}", common.config()?.to_toml());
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
    }
}

//! `dppo eval`: the evaluation suite of `dppo_locomotion::eval` on a checkpoint's
//! deterministic policy, as a Markdown table or JSON.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use dppo_locomotion::eval::{self, EvalCase, EvalRow, SuiteConfig};
use serde::Serialize;

use crate::config::Config;
use crate::policy::{load_policy, resolve_checkpoint, run_config};
use crate::{CommonArgs, runtime};

/// Options of `dppo eval`.
#[derive(Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// A checkpoint (`model_N`, or any of its files) or a run folder (its newest checkpoint).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Terrain rows to run, `TYPE` (the default levels) or `TYPE:LEVEL`; repeatable. Default:
    /// every type of the run's terrain at the default levels.
    #[arg(long = "terrain", value_name = "TYPE[:LEVEL]")]
    pub terrains: Vec<String>,
    /// Episodes per row.
    #[arg(long, default_value_t = 20)]
    pub episodes: usize,
    /// A command `VX,VY,YAW` (m/s, m/s, rad/s); repeatable: a row's episodes take them in turn.
    /// Default: 0.4, 0.7 and 1.0 m/s straight ahead.
    #[arg(long = "command", value_name = "VX,VY,YAW")]
    pub commands: Vec<String>,
    /// Multiplies the observation and scan noise of the run's config (0: clean).
    #[arg(long, default_value_t = 1.0)]
    pub noise_scale: f64,
    /// Print one JSON object instead of a Markdown table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Serialize)]
struct Report<'a> {
    checkpoint: String,
    iteration: u64,
    noise_scale: f64,
    seed: u64,
    rows: &'a [EvalRow],
}

pub fn run(args: &EvalArgs) -> Result<()> {
    runtime::check_mujoco()?;
    dppo_nn::memory::keep_freed_memory();
    runtime::init_threads(args.common.threads)?;
    let stem = resolve_checkpoint(&args.checkpoint)?;
    let cfg = run_config(&args.common, &stem)?;
    let robot = runtime::robot(&args.common)?;
    let cases = parse_cases(&args.terrains, &cfg)?;
    let runner = load_policy(&cfg, &robot, &stem)?;
    let suite = SuiteConfig {
        cases,
        episodes: args.episodes,
        commands: if args.commands.is_empty() {
            eval::DEFAULT_COMMANDS.to_vec()
        } else {
            args.commands
                .iter()
                .map(|c| crate::play::parse_command(c))
                .collect::<Result<Vec<_>>>()?
        },
        noise_scale: args.noise_scale,
        seed: cfg.seed,
    };
    let rows = eval::evaluate(&cfg.env, &cfg.terrain, &robot, &suite, |obs, actions| {
        runner
            .act_deterministic(obs, actions)
            .map_err(|e| e.to_string())
    })?;
    let report = Report {
        checkpoint: stem.display().to_string(),
        iteration: runner.iteration(),
        noise_scale: args.noise_scale,
        seed: cfg.seed,
        rows: &rows,
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", markdown(&report));
    }
    Ok(())
}

/// `TYPE` or `TYPE:LEVEL` rows; none means the default suite of the run's terrain.
fn parse_cases(specs: &[String], cfg: &Config) -> Result<Vec<EvalCase>> {
    if specs.is_empty() {
        return Ok(eval::default_cases(&cfg.terrain));
    }
    let mut cases = Vec::new();
    for s in specs {
        let (name, level) = match s.split_once(':') {
            Some((n, l)) => {
                let level: usize = l
                    .parse()
                    .with_context(|| format!("--terrain {s}: level `{l}` is not a number"))?;
                (n, Some(level))
            }
            None => (s.as_str(), None),
        };
        let Some(terrain) = eval::parse_type(name) else {
            bail!(
                "--terrain {s}: unknown terrain type `{name}` (one of: {})",
                dppo_terrain::TerrainType::ALL
                    .map(eval::type_name)
                    .join(", ")
            );
        };
        match level {
            Some(level) => cases.push(EvalCase { terrain, level }),
            None => cases.extend(
                eval::default_levels(&cfg.terrain)
                    .into_iter()
                    .map(|level| EvalCase { terrain, level }),
            ),
        }
    }
    Ok(cases)
}

fn markdown(r: &Report<'_>) -> String {
    let mut s = format!(
        "checkpoint {} (iteration {}), noise scale {}, seed {}\n\n",
        r.checkpoint, r.iteration, r.noise_scale, r.seed
    );
    s.push_str("| terrain | level | parameter | episodes | success | 95 % CI | falls | distance (m) | err vx | err vy | err yaw |\n");
    s.push_str("| --- | ---: | ---: | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: |\n");
    for row in r.rows {
        s.push_str(&format!(
            "| {} | {} | {:.3} | {} | {:.2} | [{:.2}, {:.2}] | {:.2} | {:.2} | {:.3} | {:.3} | {:.3} |\n",
            row.terrain,
            row.level,
            row.parameter,
            row.episodes,
            row.success_rate,
            row.success_ci95[0],
            row.success_ci95[1],
            row.fall_rate,
            row.mean_distance_m,
            row.tracking_error.vx,
            row.tracking_error.vy,
            row.tracking_error.yaw,
        ));
    }
    s
}

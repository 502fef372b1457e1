//! `dppo eval`: the evaluation suite of `dppo_locomotion::eval` on a checkpoint's
//! deterministic policy, as a Markdown table or JSON.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use dppo_locomotion::eval::{self, EvalCase, EvalRow, SuiteConfig};
use dppo_locomotion::perturbation::Perturbation;
use dppo_perception::ScanGridConfig;
use serde::Serialize;

use crate::config::Config;
use crate::policy::{load_policy, resolve_checkpoint, run_config};
use crate::{CommonArgs, runtime};

/// Options of `dppo eval`.
#[derive(Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// A checkpoint (`model_N`, or any of its files), a run folder (its newest checkpoint), or
    /// `teacher` / `teacher-robust` / `student`: the built-in ones.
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
    /// Where the student's `scan` comes from: the noise model, or an elevation map fused from
    /// each robot's simulated depth camera (as on the robot; ~1.6 ms per frame per env).
    #[arg(long, value_enum)]
    pub perception: Option<Perception>,
    /// The suite: `default` (the terrain rows), or `robustness` (flat:0 and stairs_up:6, and
    /// any `--terrain` given, each under every perturbation of docs/EVALUATION.md).
    #[arg(long, value_enum, default_value_t = Suite::Default)]
    pub suite: Suite,
    /// Run every row under a perturbation, `NAME=VALUE` (e.g. `friction=0.3`, `payload=5`,
    /// `latency_ms=40`, `push_forward=1.0`); repeatable, each one a set of rows (added to the
    /// robustness suite's).
    #[arg(long = "perturb", value_name = "NAME=VALUE")]
    pub perturb: Vec<String>,
    /// Print one JSON object instead of a Markdown table.
    #[arg(long)]
    pub json: bool,
    /// Also write the JSON object to this file (written whole or not at all).
    #[arg(long, value_name = "FILE")]
    pub save_json: Option<PathBuf>,
}

/// `--suite`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Suite {
    /// Every terrain type at four levels (or the `--terrain` rows).
    Default,
    /// The robustness rows: every perturbation on flat:0 and stairs_up:6.
    Robustness,
}

/// `--perception`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Perception {
    /// `scan_clean` through `env.scan_noise`.
    NoiseModel,
    /// A per-robot elevation map from its depth camera (`env.perception`).
    ElevationMap,
}

#[derive(Serialize)]
struct Report<'a> {
    checkpoint: String,
    iteration: u64,
    noise_scale: f64,
    perception: &'static str,
    seed: u64,
    scan_error: ScanError,
    /// Whether the policy's actor reads the perceived `scan` (a student) or only the clean
    /// view (a teacher, for which `scan_error` describes a scan it never sees).
    policy_reads_scan: bool,
    /// Bodies of the robot's termination list whose touch this config does not end the
    /// episode on (`env.termination.penalise_only`); the strict columns judge without them.
    excused_contacts: &'a [String],
    /// Ditches per gap tile (`terrain.gap_count`): a gap row's success crosses all of them.
    gap_count: usize,
    rows: &'a [EvalRow],
}

/// How the student's `scan` differed from `scan_clean` over every step of the evaluation
/// (perceived minus true terrain height at the dots, m).
#[derive(Clone, Debug, Default, Serialize)]
pub struct ScanError {
    /// Dots compared.
    pub dots: u64,
    /// Mean error.
    pub mean_m: f64,
    /// Root mean square error.
    pub rms_m: f64,
    /// 95th percentile of the absolute error (1 mm bins).
    pub p95_abs_m: f64,
    /// Fraction of dots more than 5 cm off.
    pub over_5cm: f64,
    /// Fraction of dots more than 10 cm off.
    pub over_10cm: f64,
    /// Root mean square error of each column of dots across the heading, from the back of the
    /// scan grid to its front (`x_m`): where around the robot the scan errs.
    pub rms_by_x_m: Vec<f64>,
    /// Where each column of `rms_by_x_m` lies along the heading (m, base's yaw frame).
    pub x_m: Vec<f64>,
}

/// Bins of 1 mm of the absolute-error histogram; the last holds everything from 2 m up.
const ERROR_BINS: usize = 2001;

struct ErrorSums {
    /// Dots per row of a scan (x fastest, so dot `i` of a batch of scans is in column
    /// `i % num_x`) and where each column lies along the heading.
    num_x: usize,
    x_m: Vec<f64>,
    /// `(dots, Σ e²)` per column along the heading.
    columns: Vec<(u64, f64)>,
    n: u64,
    sum: f64,
    sum2: f64,
    over5: u64,
    over10: u64,
    histogram: Vec<u64>,
}

impl ErrorSums {
    /// Empty sums for scans laid out on `grid`.
    fn new(grid: &ScanGridConfig) -> Self {
        let nx = grid.num_x.max(1);
        Self {
            num_x: nx,
            x_m: (0..nx)
                .map(|ix| (ix as f64 - (nx - 1) as f64 / 2.0) * grid.spacing + grid.forward_offset)
                .collect(),
            columns: vec![(0, 0.0); nx],
            n: 0,
            sum: 0.0,
            sum2: 0.0,
            over5: 0,
            over10: 0,
            histogram: vec![0; ERROR_BINS],
        }
    }

    /// Adds one step: readings are `(base z − h) · scale`, so `perceived − true` is
    /// `(clean − seen) / scale`.
    fn add(&mut self, clean: &[f32], seen: &[f32], scale: f64) {
        for (i, (c, s)) in clean.iter().zip(seen).enumerate() {
            let e = (*c as f64 - *s as f64) / scale;
            let column = &mut self.columns[i % self.num_x];
            column.0 += 1;
            column.1 += e * e;
            self.n += 1;
            self.sum += e;
            self.sum2 += e * e;
            self.over5 += (e.abs() > 0.05) as u64;
            self.over10 += (e.abs() > 0.10) as u64;
            self.histogram[((e.abs() * 1e3) as usize).min(ERROR_BINS - 1)] += 1;
        }
    }

    fn summary(&self) -> ScanError {
        let n = self.n.max(1) as f64;
        let rank = (0.95 * self.n as f64).ceil() as u64;
        let mut seen = 0;
        let p95 = self
            .histogram
            .iter()
            .position(|&c| {
                seen += c;
                seen >= rank.max(1)
            })
            .map_or(f64::NAN, |b| (b as f64 + 1.0) * 1e-3);
        ScanError {
            dots: self.n,
            mean_m: self.sum / n,
            rms_m: (self.sum2 / n).sqrt(),
            p95_abs_m: p95,
            over_5cm: self.over5 as f64 / n,
            over_10cm: self.over10 as f64 / n,
            rms_by_x_m: self
                .columns
                .iter()
                .map(|&(k, s2)| (s2 / k.max(1) as f64).sqrt())
                .collect(),
            x_m: self.x_m.clone(),
        }
    }
}

pub fn run(args: &EvalArgs) -> Result<()> {
    runtime::check_mujoco()?;
    dppo_nn::memory::keep_freed_memory();
    runtime::init_threads(args.common.threads)?;
    let stem = resolve_checkpoint(&args.checkpoint)?;
    let mut cfg = run_config(&args.common, &stem)?;
    match args.perception {
        Some(Perception::ElevationMap) => {
            cfg.env.perception.source = dppo_locomotion::config::ScanSource::ElevationMap
        }
        Some(Perception::NoiseModel) => {
            cfg.env.perception.source = dppo_locomotion::config::ScanSource::NoiseModel
        }
        None => {}
    }
    let robot = runtime::robot(&cfg)?;
    let (cases, perturbations) = suite_rows(args.suite, &args.terrains, &args.perturb, &cfg)?;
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
        perturbations,
    };
    let mut errors = ErrorSums::new(&cfg.env.scan);
    let height_scale = cfg.env.observations.height_scale;
    let rows = eval::evaluate(&cfg.env, &cfg.terrain, &robot, &suite, |obs, actions| {
        if let (Some(c), Some(s)) = (obs.group("scan_clean"), obs.group("scan")) {
            errors.add(c, s, height_scale);
        }
        runner
            .act_deterministic(obs, actions)
            .map_err(|e| e.to_string())
    })?;
    let report = Report {
        checkpoint: stem.display().to_string(),
        iteration: runner.iteration(),
        noise_scale: args.noise_scale,
        perception: match cfg.env.perception.source {
            dppo_locomotion::config::ScanSource::NoiseModel => "noise-model",
            dppo_locomotion::config::ScanSource::ElevationMap => "elevation-map",
        },
        seed: cfg.seed,
        scan_error: errors.summary(),
        policy_reads_scan: cfg
            .train
            .policy
            .actor
            .all_groups()
            .iter()
            .any(|g| g == "scan"),
        excused_contacts: &cfg.env.termination.penalise_only,
        gap_count: cfg.terrain.gap_count,
        rows: &rows,
    };
    if let Some(path) = &args.save_json {
        crate::run_dir::write_atomic(path, serde_json::to_string_pretty(&report)?.as_bytes())?;
    }
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", markdown(&report));
    }
    Ok(())
}

/// The cases and perturbations of `suite` with the `--terrain` and `--perturb` options.
pub(crate) fn suite_rows(
    suite: Suite,
    terrains: &[String],
    perturb: &[String],
    cfg: &Config,
) -> Result<(Vec<EvalCase>, Vec<Perturbation>)> {
    let mut extra = Vec::new();
    for p in perturb {
        extra.push(Perturbation::parse(p).map_err(|e| anyhow::anyhow!("--perturb {p}: {e}"))?);
    }
    Ok(match suite {
        Suite::Default => (
            parse_cases(terrains, cfg)?,
            if extra.is_empty() {
                vec![Perturbation::nominal()]
            } else {
                extra
            },
        ),
        Suite::Robustness => {
            let mut specs = vec!["flat:0".to_string(), "stairs_up:6".to_string()];
            specs.extend(
                terrains
                    .iter()
                    .filter(|t| !specs.contains(t))
                    .cloned()
                    .collect::<Vec<_>>(),
            );
            let mut perturbations = Perturbation::robustness_suite();
            perturbations.extend(extra);
            (parse_cases(&specs, cfg)?, perturbations)
        }
    })
}

/// `TYPE` or `TYPE:LEVEL` rows; none means the default suite of the run's terrain.
pub(crate) fn parse_cases(specs: &[String], cfg: &Config) -> Result<Vec<EvalCase>> {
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
    let e = &r.scan_error;
    let mut s = format!(
        "checkpoint {} (iteration {}), perception {}, noise scale {}, seed {}\n\n\
         scan error{} (perceived − true height over {} dots): mean {:+.3} m, rms {:.3} m, \
         p95 |error| {:.3} m, {:.1} % over 5 cm, {:.1} % over 10 cm\n\n",
        r.checkpoint,
        r.iteration,
        r.perception,
        r.noise_scale,
        r.seed,
        if r.policy_reads_scan {
            ""
        } else {
            " of the `scan` group, which this policy does not read (it acts on `scan_clean`)"
        },
        e.dots,
        e.mean_m,
        e.rms_m,
        e.p95_abs_m,
        100.0 * e.over_5cm,
        100.0 * e.over_10cm
    );
    if let (Some(back), Some(front)) = (e.x_m.first(), e.x_m.last())
        && e.dots > 0
    {
        let by_x: Vec<String> = e.rms_by_x_m.iter().map(|v| format!("{v:.3}")).collect();
        s += &format!(
            "scan error (rms, m) by column along the heading, back ({back:+.2} m) to front \
             ({front:+.2} m): {}\n\n",
            by_x.join(" ")
        );
    }
    if r.gap_count > 1 && r.rows.iter().any(|row| row.terrain == "gap") {
        s += &format!(
            "gap tiles have {} ditches (terrain.gap_count); `--set terrain.gap_count=1` reads \
             the one-ditch tile\n\n",
            r.gap_count
        );
    }
    // The strict columns only mean something when the config excuses a body.
    let excused = !r.excused_contacts.is_empty();
    if excused {
        s.push_str(&format!(
            "touches of {} do not end an episode here; the strict columns judge as if they did\n\n",
            r.excused_contacts.join(", ")
        ));
    }
    let perturbed = r.rows.iter().any(|row| row.perturbation != "nominal");
    if perturbed {
        s.push_str("| perturbation ");
    }
    s.push_str("| terrain | level | parameter | episodes | success | 95 % CI | falls | fell later | distance (m) | err vx | err vy | err yaw |");
    if excused {
        s.push_str(" touched on tile | strict success | strict 95 % CI |");
    }
    s.push('\n');
    if perturbed {
        s.push_str("| --- ");
    }
    s.push_str(
        "| --- | ---: | ---: | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    );
    if excused {
        s.push_str(" ---: | ---: | --- |");
    }
    s.push('\n');
    for row in r.rows {
        if perturbed {
            s.push_str(&match row.value {
                Some(v) => format!("| {}={v} ", row.perturbation),
                None => format!("| {} ", row.perturbation),
            });
        }
        s.push_str(&format!(
            "| {} | {} | {:.3} | {} | {:.2} | [{:.2}, {:.2}] | {:.2} | {} | {:.2} | {:.3} | {:.3} | {:.3} |",
            row.terrain,
            row.level,
            row.parameter,
            row.episodes,
            row.success_rate,
            row.success_ci95[0],
            row.success_ci95[1],
            row.fall_rate,
            row.falls_after_leaving,
            row.mean_distance_m,
            row.tracking_error.vx,
            row.tracking_error.vy,
            row.tracking_error.yaw,
        ));
        if excused {
            s.push_str(&format!(
                " {} | {:.2} | [{:.2}, {:.2}] |",
                row.excused_touches_on_tile,
                row.strict_success_rate,
                row.strict_success_ci95[0],
                row.strict_success_ci95[1]
            ));
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scan_errors_are_perceived_minus_true_heights() {
        // Two scans of 5 × 10 dots (x fastest), 0.5 m apart, centred 0.25 m ahead.
        let grid = ScanGridConfig {
            num_x: 5,
            num_y: 10,
            spacing: 0.5,
            forward_offset: 0.25,
        };
        let mut e = ErrorSums::new(&grid);
        // Readings are base z − h: a reading 0.1 lower means ground seen 0.1 higher.
        let clean: Vec<f32> = vec![0.9; 100];
        let mut seen = clean.clone();
        for (k, s) in seen.iter_mut().enumerate().take(10) {
            *s -= 0.03 * (k + 1) as f32;
        }
        e.add(&clean, &seen, 1.0);
        let s = e.summary();
        assert_eq!(s.dots, 100);
        // Errors 0.03, 0.06, …, 0.30 m on ten dots, none on the rest.
        assert!((s.mean_m - 0.0165).abs() < 1e-6, "{}", s.mean_m);
        assert!((s.over_5cm - 0.09).abs() < 1e-12 && (s.over_10cm - 0.07).abs() < 1e-12);
        // The 95th of 100 errors is the 5th of the ten, 0.15 m.
        assert!((s.p95_abs_m - 0.15).abs() < 1.5e-3, "{}", s.p95_abs_m);
        // The ten errors are dots 0–9 of the first scan, two rows of five: column ix holds
        // dots ix and 5 + ix of it, errors 0.03 (ix + 1) and 0.03 (ix + 6), among 20 dots.
        assert_eq!(s.x_m, vec![-0.75, -0.25, 0.25, 0.75, 1.25]);
        for (ix, rms) in s.rms_by_x_m.iter().enumerate() {
            let (a, b) = (0.03 * (ix + 1) as f64, 0.03 * (ix + 6) as f64);
            let want = ((a * a + b * b) / 20.0).sqrt();
            assert!((rms - want).abs() < 1e-6, "column {ix}: {rms} vs {want}");
        }
    }
}

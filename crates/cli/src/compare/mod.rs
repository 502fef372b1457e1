//! `dppo compare RUN_DIR…`: the paper's comparison table measured from finished student runs.
//!
//! For every run folder: its method and seed (`[train.student]`), its budget (`runner.iterations`
//! × envs × steps per env) and how much of it ran (the newest checkpoint), its learning curve
//! (`Eval/mean_return` against `Train/total_env_steps` in `progress.csv`), and its final policy
//! evaluated at 0, 0.5, 1, 2 and 3 × the nominal noise and, on the humanoid, through the
//! elevation-map pipeline and on the robustness suite (one column per perturbation family;
//! all cached in the run's `robustness.json`,
//! keyed by checkpoint and episodes). The teacher all runs name is evaluated once at nominal
//! noise for the reference return. Out come `comparison.md` (the table), `comparison.json`,
//! `learning_curves.png` and `noise_robustness.png`.
//!
//! With `--world`, the comparison of students trained in a world their teacher never saw
//! instead ([`world`]).

mod table;
mod world;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use dppo_locomotion::RobotDescription;
use dppo_metrics::plot::{Series, line_chart};
use dppo_rl::{OnPolicyRunner, checkpoint};
use serde::{Deserialize, Serialize};
use table::{Comparison, NOISE_SCALES, REACH_FRACTION, RunResult};

use crate::config::{Config, Task};
use crate::run_dir::{self, CONFIG_FILE};
use crate::train;

/// Options of `dppo compare`.
#[derive(Args)]
pub struct CompareArgs {
    /// Finished student runs (`dppo train --stage student` folders), any methods and seeds.
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// Folder for the table and plots.
    #[arg(long, default_value = "runs/comparison")]
    pub out: PathBuf,
    /// Worker threads (default: RAYON_NUM_THREADS, else all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Robot TOML the humanoid runs were trained with (as `dppo train --robot`); default: the
    /// built-in humanoid. (`--world` reads each run's robot from its `config.toml`.)
    #[arg(long)]
    pub robot: Option<PathBuf>,
    /// Compare students of one world their teacher never saw: every run, the teacher on its
    /// clean scan and the teacher's weights on the hard rows (`--terrain`) and the
    /// robustness suite, through the runs' perception, own and strict rule (`world.md`).
    #[arg(long, conflicts_with = "robot")]
    pub world: bool,
    /// `--world`: episodes a row.
    #[arg(long, default_value_t = 30, requires = "world")]
    pub episodes: usize,
    /// `--world`: the evaluation seed, one for every policy.
    #[arg(long, default_value_t = 7, requires = "world")]
    pub seed: u64,
    /// `--world`: a hard row, `TYPE:LEVEL` (repeatable; default stairs_up:9, platform:9,
    /// gap:9, slope_up:9).
    #[arg(long = "terrain", value_name = "TYPE:LEVEL", requires = "world")]
    pub terrains: Vec<String>,
    /// `--world`: a `KEY=VALUE` override of every run's config for the evaluation (e.g. the
    /// robot's camera, `env.perception.camera.width=64`); repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE", requires = "world")]
    pub sets: Vec<String>,
}

/// What `robustness.json` caches.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Cached {
    checkpoint: String,
    episodes: usize,
    /// `(noise scale, success, mean return, tracking error vx)`.
    rows: Vec<(f64, f64, f64, f64)>,
    /// Success through the elevation-map pipeline at nominal settings (humanoid runs).
    map_success: Option<f64>,
    /// The `--robot` file evaluated with (none: the built-in humanoid).
    #[serde(default)]
    robot: Option<String>,
    /// `(family, mean success)` over the robustness suite's rows (humanoid runs).
    #[serde(default)]
    families: Option<Families>,
}

const CACHE_FILE: &str = "robustness.json";

pub fn run(args: &CompareArgs) -> Result<()> {
    dppo_nn::memory::keep_freed_memory();
    crate::runtime::init_threads(args.threads)?;
    let mut runs = Vec::new();
    // Read once: every evaluation of every run uses it.
    let robot = crate::runtime::robot_at(args.robot.as_deref())?;
    let robot_name = args.robot.as_ref().map(|p| p.display().to_string());
    let mut teacher: Option<(PathBuf, Config)> = None;
    let mut found = Vec::new();
    for dir in &args.runs {
        let cfg = read_config(dir)?;
        let student = cfg.train.student.clone().with_context(|| {
            format!(
                "{}: a teacher's run; compare takes student runs",
                dir.display()
            )
        })?;
        let t = crate::builtin::restore(Path::new(&student.teacher))?;
        match &teacher {
            None => teacher = Some((t, cfg.clone())),
            Some((first, _)) if *first != t => bail!(
                "{} learned from teacher {}, the runs before it from {}: compare runs of one teacher",
                dir.display(),
                t.display(),
                first.display()
            ),
            Some(_) => {}
        }
        let Some((_, stem)) = run_dir::newest_checkpoint(dir)? else {
            bail!("{}: no checkpoint (model_N.json)", dir.display());
        };
        let meta = checkpoint::read_meta(&stem)?;
        let budget =
            cfg.runner.iterations * (cfg.env.num_envs * cfg.train.num_steps_per_env) as u64;
        if args.world {
            if meta.total_env_steps < budget {
                bail!(
                    "compare: run {} is incomplete ({} of {budget} env steps)",
                    dir.display(),
                    meta.total_env_steps
                );
            }
            found.push(world::Found {
                dir: dir.clone(),
                cfg,
                stem,
                method: student.method,
                label: world::label(student.method, student.distill_weight, student.ppo_weight),
            });
            continue;
        }
        let (rows, map_success, families) =
            robustness(dir, &cfg, &stem, &robot, robot_name.as_deref())?;
        runs.push((
            dir.display().to_string(),
            RunResult {
                method: student.method,
                seed: cfg.seed,
                budget_env_steps: budget,
                env_steps: meta.total_env_steps,
                curve: curve(dir)?,
                robustness: rows.iter().map(|r| (r.0, r.1, r.2)).collect(),
                tracking_error: (cfg.task == Task::Humanoid)
                    .then(|| rows.iter().find(|r| r.0 == 1.0).map(|r| r.3))
                    .flatten(),
                map_success,
                family_success: families.unwrap_or_default(),
            },
        ));
        eprintln!(
            "{}: {} seed {}, success at nominal noise {:.2}",
            dir.display(),
            student.method.name(),
            cfg.seed,
            rows.iter().find(|r| r.0 == 1.0).map_or(f64::NAN, |r| r.1)
        );
    }
    let (teacher_stem, cfg) = teacher.expect("at least one run");
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    if args.world {
        return compare_world(args, &found, &teacher_stem);
    }
    let teacher_runner = load(&cfg, &teacher_stem, &robot)?;
    let teacher_return = evaluate(&cfg, &teacher_runner, 1.0, &robot)?.1;
    let table = Comparison::new(&runs, teacher_return)?;
    let md = format!(
        "# Comparison of the stage-2 methods\n\nTeacher {}; runs: {}.\n\n{}",
        teacher_stem.display(),
        runs.iter()
            .map(|r| r.0.as_str())
            .collect::<Vec<_>>()
            .join(", "),
        table.to_markdown()
    );
    run_dir::write_atomic(&args.out.join("comparison.md"), md.as_bytes())?;
    run_dir::write_atomic(
        &args.out.join("comparison.json"),
        &serde_json::to_vec_pretty(&table)?,
    )?;
    plots(&args.out, &runs, &table)?;
    print!("{md}");
    println!("written to {}", args.out.display());
    Ok(())
}

/// `dppo compare --world`: the runs' robot (recorded in their configs), the table, its files.
fn compare_world(args: &CompareArgs, runs: &[world::Found], teacher: &Path) -> Result<()> {
    crate::runtime::check_mujoco()?;
    let first = &runs[0];
    if let Some(r) = runs.iter().find(|r| r.cfg.robot != first.cfg.robot) {
        bail!(
            "{} trained another robot than {}: compare runs of one robot",
            r.dir.display(),
            first.dir.display()
        );
    }
    let robot = crate::runtime::robot(&first.cfg)?;
    let terrains: Vec<String> = if args.terrains.is_empty() {
        world::HARD_ROWS.iter().map(|t| t.to_string()).collect()
    } else {
        args.terrains.clone()
    };
    let opts = world::WorldOptions {
        episodes: args.episodes.max(1),
        seed: args.seed,
        sets: &args.sets,
        terrains: &terrains,
    };
    let table = world::run(runs, teacher, &robot, &opts, &args.out)?;
    let md = format!(
        "# The students' world\n\nTeacher {}; evaluation seed {}, {} episodes a row{}; runs: {}.\n\n{}",
        teacher.display(),
        opts.seed,
        opts.episodes,
        if args.sets.is_empty() {
            String::new()
        } else {
            format!(", with {}", args.sets.join(" "))
        },
        runs.iter()
            .map(|r| r.dir.display().to_string())
            .collect::<Vec<_>>()
            .join(", "),
        table.to_markdown()
    );
    run_dir::write_atomic(&args.out.join("world.md"), md.as_bytes())?;
    run_dir::write_atomic(
        &args.out.join("world.json"),
        &serde_json::to_vec_pretty(&table)?,
    )?;
    print!("{md}");
    println!("written to {}", args.out.display());
    Ok(())
}

fn read_config(dir: &Path) -> Result<Config> {
    let p = dir.join(CONFIG_FILE);
    let text = std::fs::read_to_string(&p)
        .with_context(|| format!("{}: not a run folder (no {CONFIG_FILE})", dir.display()))?;
    Config::from_toml_str(&text).with_context(|| format!("{}", p.display()))
}

/// `(env steps, evaluation return)` of the run's training-time evaluations.
fn curve(dir: &Path) -> Result<Vec<(u64, f64)>> {
    let table = crate::plot::read_progress(dir)?;
    Ok(table
        .values()
        .filter_map(|row| {
            let steps = *row.get("Train/total_env_steps")?;
            let ret = *row.get("Eval/mean_return")?;
            (steps.is_finite() && ret.is_finite()).then_some((steps as u64, ret))
        })
        .collect())
}

/// The checkpoint's learner for the env of `cfg`.
fn load(cfg: &Config, stem: &Path, robot: &RobotDescription) -> Result<OnPolicyRunner> {
    match cfg.task {
        Task::PitJumper => {
            use dppo_vecenv::VecEnv;
            let spec = dppo_rl::tasks::PitJumper::new(1, 0, 1.0).spec().clone();
            OnPolicyRunner::load_checkpoint(stem, &spec)
                .with_context(|| format!("cannot load {}", stem.display()))
        }
        Task::Humanoid => {
            crate::runtime::check_mujoco()?;
            crate::policy::load_policy(cfg, robot, stem)
        }
    }
}

/// `(success, mean return, tracking error vx)` of `runner` at `scale` × the run's nominal noise
/// (the task's evaluation suite).
fn evaluate(
    cfg: &Config,
    runner: &OnPolicyRunner,
    scale: f64,
    robot: &RobotDescription,
) -> Result<(f64, f64, f64)> {
    match cfg.task {
        Task::PitJumper => {
            let (s, r) = crate::train::pit_jumper::evaluate(
                runner,
                cfg.runner.eval_episodes,
                scale * cfg.env.scan_noise.scale,
            )?;
            Ok((s, r, f64::NAN))
        }
        Task::Humanoid => {
            let r = train::evaluate(cfg, robot, runner, scale)?;
            Ok((r.success_rate, r.mean_return, r.tracking_error_vx))
        }
    }
}

/// Rows of [`Cached`]: `(noise scale, success, mean return, tracking error vx)`.
type Rows = Vec<(f64, f64, f64, f64)>;

/// `(perturbation family, mean success)` over the robustness suite's rows.
type Families = Vec<(String, f64)>;

/// The final policy at every noise scale and (humanoid runs) through the elevation map and on
/// the robustness suite, from the run's cache when it holds this checkpoint.
fn robustness(
    dir: &Path,
    cfg: &Config,
    stem: &Path,
    robot: &RobotDescription,
    robot_name: Option<&str>,
) -> Result<(Rows, Option<f64>, Option<Families>)> {
    let name = stem
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let cache = dir.join(CACHE_FILE);
    if let Ok(bytes) = std::fs::read(&cache)
        && let Ok(c) = serde_json::from_slice::<Cached>(&bytes)
        && c.checkpoint == name
        && c.episodes == cfg.runner.eval_episodes
        && c.rows.iter().map(|r| r.0).eq(NOISE_SCALES)
        && c.map_success.is_some() == (cfg.task == Task::Humanoid)
        && c.robot.as_deref() == robot_name
        && c.families.is_some() == (cfg.task == Task::Humanoid)
    {
        return Ok((c.rows, c.map_success, c.families));
    }
    let runner = load(cfg, stem, robot)?;
    let rows = NOISE_SCALES
        .iter()
        .map(|&k| evaluate(cfg, &runner, k, robot).map(|(s, r, t)| (k, s, r, t)))
        .collect::<Result<Vec<_>>>()?;
    let (map_success, families) = match cfg.task {
        Task::PitJumper => (None, None),
        Task::Humanoid => {
            let mut map = cfg.clone();
            map.env.perception.source = dppo_locomotion::config::ScanSource::ElevationMap;
            (
                Some(evaluate(&map, &runner, 1.0, robot)?.0),
                Some(family_success(cfg, &runner, robot)?),
            )
        }
    };
    let c = Cached {
        checkpoint: name,
        episodes: cfg.runner.eval_episodes,
        rows: rows.clone(),
        map_success,
        robot: robot_name.map(str::to_owned),
        families: families.clone(),
    };
    run_dir::write_atomic(&cache, &serde_json::to_vec_pretty(&c)?)?;
    Ok((rows, map_success, families))
}

/// The robustness suite (`dppo eval --suite robustness`, `runner.eval_episodes` episodes a
/// row) as the mean success of each perturbation family, in the suite's order.
fn family_success(
    cfg: &Config,
    runner: &OnPolicyRunner,
    robot: &RobotDescription,
) -> Result<Families> {
    use dppo_locomotion::eval;
    let (cases, perturbations) =
        crate::eval::suite_rows(crate::eval::Suite::Robustness, &[], &[], cfg)?;
    let suite = eval::SuiteConfig {
        cases,
        episodes: cfg.runner.eval_episodes.max(1),
        commands: eval::DEFAULT_COMMANDS.to_vec(),
        noise_scale: 1.0,
        seed: cfg.seed,
        perturbations: perturbations.clone(),
    };
    let rows = eval::evaluate(&cfg.env, &cfg.terrain, robot, &suite, |obs, actions| {
        runner
            .act_deterministic(obs, actions)
            .map_err(|e| e.to_string())
    })?;
    let mut families: Vec<(String, f64, usize)> = Vec::new();
    for (row, p) in rows.iter().zip(
        perturbations
            .iter()
            .flat_map(|p| std::iter::repeat_n(p, suite.cases.len())),
    ) {
        match families.iter_mut().find(|f| f.0 == p.kind.family) {
            Some(f) => {
                f.1 += row.success_rate;
                f.2 += 1;
            }
            None => families.push((p.kind.family.to_string(), row.success_rate, 1)),
        }
    }
    Ok(families
        .into_iter()
        .map(|(f, sum, n)| (f, sum / n as f64))
        .collect())
}

fn plots(out: &Path, runs: &[(String, RunResult)], table: &Comparison) -> Result<()> {
    let names: Vec<String> = runs
        .iter()
        .map(|(_, r)| format!("{} seed {}", r.method.name(), r.seed))
        .collect();
    let curves: Vec<Vec<(f64, f64)>> = runs
        .iter()
        .map(|(_, r)| r.curve.iter().map(|&(s, v)| (s as f64, v)).collect())
        .collect();
    let last = runs.iter().map(|r| r.1.budget_env_steps).max().unwrap_or(1) as f64;
    let target = [
        (0.0, REACH_FRACTION * table.teacher_return),
        (last, REACH_FRACTION * table.teacher_return),
    ];
    let mut series: Vec<Series<'_>> = names
        .iter()
        .zip(&curves)
        .map(|(n, c)| Series { name: n, points: c })
        .collect();
    series.push(Series {
        name: "90 % of the teacher",
        points: &target,
    });
    line_chart(
        &out.join("learning_curves.png"),
        "Evaluation return at nominal noise",
        "env steps",
        "mean return",
        &series,
    )?;
    let by_method: Vec<(String, Vec<(f64, f64)>)> = table
        .rows
        .iter()
        .map(|r| {
            (
                r.method.name().to_string(),
                table
                    .noise_scales
                    .iter()
                    .zip(&r.success_by_scale)
                    .map(|(&k, s)| (k, s.mean))
                    .collect(),
            )
        })
        .collect();
    let series: Vec<Series<'_>> = by_method
        .iter()
        .map(|(n, p)| Series { name: n, points: p })
        .collect();
    line_chart(
        &out.join("noise_robustness.png"),
        "Success against perception noise (mean over seeds)",
        "noise scale (× nominal)",
        "success rate",
        &series,
    )?;
    Ok(())
}

//! `dppo train`: wires the locomotion env, the PPO runner, logs and checkpoints together.
//!
//! Resuming is exact: envs restart from a seed derived from the run seed and the iteration at
//! every checkpoint boundary (every `runner.save_interval` iterations), and a checkpoint stores
//! the learner (weights, optimiser, normaliser, RNGs) plus the curriculum. A run killed at any
//! moment and resumed with `--resume` ends with the same weights, bit for bit, as one that ran
//! straight through.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use dppo_locomotion::LocomotionEnv;
use dppo_metrics::{CsvWriter, TensorBoardWriter};
use dppo_rl::{IterationHooks, IterationStats, OnPolicyRunner};
use dppo_vecenv::VecEnv;
use indicatif::{ProgressBar, ProgressStyle};

use crate::episode_log::EpisodeLog;
use crate::run_dir::{
    CONFIG_FILE, RunLock, adds_phase_action, check_same_run, checkpoints, drop_rows_after,
    load_learner, load_newest_intact, newest_checkpoint, read_curriculum, read_rank_curriculum,
    save, write_atomic,
};
use crate::{CommonArgs, runtime};

/// Which stage to train.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Stage {
    /// Stage 1: PPO with clean, privileged terrain heights.
    Teacher,
    /// Stage 2: a student on noisy perception, from a teacher (`--method`, `--teacher`).
    Student,
}

/// Options of `dppo train`.
#[derive(Args)]
pub struct TrainArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Training stage.
    #[arg(long, value_enum, default_value = "teacher")]
    pub stage: Stage,
    /// What to train on (sets the config's `task`, whose defaults then apply; a resumed run
    /// keeps its own).
    #[arg(long, value_enum)]
    pub task: Option<crate::config::Task>,
    /// Number of envs (overrides `env.num_envs`).
    #[arg(long)]
    pub envs: Option<usize>,
    /// Total iterations of the run (overrides `runner.iterations`).
    #[arg(long)]
    pub iterations: Option<u64>,
    /// Run folder: config, checkpoints, TensorBoard events, CSV.
    #[arg(long, default_value = "runs/teacher")]
    pub out: PathBuf,
    /// Continue the run in `--out` from its newest checkpoint.
    #[arg(long, conflicts_with = "resume_or_start")]
    pub resume: bool,
    /// Resume when `--out` holds a checkpoint, start a new run otherwise.
    #[arg(long)]
    pub resume_or_start: bool,
    /// Stage-2 method (with `--stage student`).
    #[arg(long, value_enum, default_value = "dppo")]
    pub method: crate::student::MethodArg,
    /// The teacher's checkpoint (`model_N`, any of its files, or its run folder) a student
    /// learns from (with `--stage student`; default: the built-in `teacher`).
    #[arg(long, value_name = "CHECKPOINT")]
    pub teacher: Option<PathBuf>,
    /// Start the new run from this checkpoint's networks, normaliser, optimiser and counters
    /// (`model_N`, any of its files, a run folder for its newest, or the built-in `teacher`),
    /// trained with this run's config: the next stage of a staged recipe.
    #[arg(long, value_name = "CHECKPOINT", conflicts_with_all = ["resume", "resume_or_start"])]
    pub init_from: Option<PathBuf>,
}

pub fn run(args: &TrainArgs) -> Result<()> {
    dppo_nn::memory::keep_freed_memory();
    let threads = runtime::init_threads(args.common.threads)?;
    let world = crate::ranks::world()?;
    let meter = Arc::new(crate::ranks::Metered::new(world));
    let comm: Arc<dyn dppo_rl::collective::Collective> = meter.clone();
    let root = comm.rank() == 0;
    let out = &args.out;
    let has_run = !checkpoints(out)?.is_empty();
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    // Held by rank 0 until the training returns: no second run interleaves its files with
    // this one's.
    let _lock = if root {
        Some(RunLock::acquire(out)?)
    } else {
        None
    };
    let resume = args.resume || (args.resume_or_start && has_run);
    if resume && !has_run {
        bail!("--resume: no checkpoint in {}", out.display());
    }
    let mut cfg = run_config(args, resume)?;
    match (args.stage, resume) {
        (Stage::Student, false) => {
            if args.init_from.is_some() {
                bail!("--init-from: a student starts from its --teacher");
            }
            crate::student::configure(&mut cfg, args.method.into(), args.teacher.as_deref())?
        }
        (Stage::Student, true) if cfg.train.student.is_none() => {
            bail!(
                "--stage student --resume: {} holds a teacher's run",
                out.display()
            )
        }
        (Stage::Teacher, true) if cfg.train.student.is_some() => bail!(
            "--resume: {} holds a student's run: pass --stage student",
            out.display()
        ),
        _ => {}
    }
    if comm.size() > 1 {
        check_ranks(&*comm, &cfg)?;
    }
    if cfg.task == crate::config::Task::PitJumper {
        if !cfg.schedule.is_empty() {
            bail!(
                "invalid config: schedule: stages are for the humanoid task (pit-jumper trains with one config)"
            );
        }
        return crate::pit_jumper::train(args, &cfg, resume, has_run, threads, comm);
    }
    runtime::check_mujoco()?;
    let robot = runtime::robot(&args.common)?;

    // The stage the run goes on in: the env and the learner are that stage's.
    let expected_start = match (resume, &args.init_from) {
        (true, _) => newest_checkpoint(out)?.map_or(0, |(it, _)| it),
        (false, Some(path)) => {
            dppo_rl::checkpoint::read_meta(crate::policy::resolve_checkpoint(path)?)?.iteration
        }
        (false, None) => 0,
    };
    let stage = cfg.stage_at(expected_start)?;
    let mut env = rank_env(&stage, &robot, &*comm)?;
    env.set_stagger_first_episodes(true);
    if cfg.train.ppo.mirror_augmentation
        && let Some(why) = env.mirror_unavailable()
    {
        bail!("train.ppo.mirror_augmentation: the env has no mirror maps: {why}");
    }
    let spec = env.spec().clone();
    let mut runner = match (has_run, resume) {
        (true, true) => {
            check_same_run(out, &cfg)?;
            let rank = comm.rank();
            let (runner, curriculum) = if comm.size() == 1 {
                let (r, c) = load_newest_intact(
                    out,
                    &spec,
                    &stage.train,
                    adds_phase_action(&stage),
                    read_curriculum,
                )?;
                // A run of several ranks saved each rank's envs apart.
                (r, Some(c).filter(|c| c.num_envs() == spec.num_envs))
            } else {
                // A rank whose curriculum is missing, or saved by a run of another rank count,
                // starts a fresh one.
                load_newest_intact(out, &spec, &stage.train, adds_phase_action(&stage), |s| {
                    Ok(read_rank_curriculum(s, rank).filter(|c| c.num_envs() == spec.num_envs))
                })?
            };
            if curriculum.is_none() && root {
                println!(
                    "note: the checkpoint holds no curriculum for {} rank(s) of {} envs (it was saved by another rank count): the curriculum starts afresh",
                    comm.size(),
                    spec.num_envs
                );
            }
            if cfg.stage_index(runner.iteration()) != cfg.stage_index(expected_start) {
                bail!(
                    "--resume: the newest intact checkpoint of {} (iteration {}) is in another stage of the schedule than the newest one ({expected_start}); remove the unreadable checkpoints after it and resume",
                    out.display(),
                    runner.iteration()
                );
            }
            // A stage that changes the terrain starts a fresh curriculum (the env's own).
            if let Some(mut curriculum) = curriculum
                && cfg.keeps_curriculum_at(runner.iteration())?
            {
                // The rule is the config's: a fork that edits it in the run's config.toml gets it.
                curriculum
                    .set_rule(&stage.curriculum, &stage.terrain)
                    .context("the run's curriculum")?;
                env.set_curriculum(curriculum)?;
            }
            runner
        }
        (false, true) => unreachable!("a resume without a checkpoint is refused above"),
        (true, false) => bail!(
            "{} already holds a run: pass --resume to continue it, or choose another --out",
            out.display()
        ),
        (false, false) => match &args.init_from {
            Some(path) => {
                let stem = crate::policy::resolve_checkpoint(path)?;
                let runner = load_learner(&stem, &spec, &stage.train, adds_phase_action(&stage))
                    .with_context(|| format!("--init-from {}", path.display()))?;
                println!(
                    "starting from {} (iteration {}, {} env steps)",
                    stem.display(),
                    runner.iteration(),
                    runner.total_env_steps()
                );
                runner
            }
            None => OnPolicyRunner::new(&spec, stage.train.clone())?,
        },
    };
    crate::student::attach_teacher(&mut runner, &spec, !resume)?;
    runner.set_collective(comm.clone());
    if root {
        write_atomic(&out.join(CONFIG_FILE), cfg.to_toml().as_bytes())?;
    }

    let total = cfg.runner.iterations;
    let start = runner.iteration();
    if let Some(from) = &args.init_from
        && !resume
        && start >= total
    {
        bail!(
            "--iterations {total}: {} is at iteration {start} and a run started from it counts on from there; pass --iterations above {start}",
            from.display()
        );
    }
    // Rank 0 alone prints, logs and shows the bar.
    let (logs, bar) = if root {
        print_start(&cfg, &spec, &*comm, threads, start, total, out);
        let bar = ProgressBar::new(total).with_position(start);
        bar.set_style(
            ProgressStyle::with_template(
                "{bar:40} {pos}/{len} iterations, {elapsed} elapsed, ETA {eta}",
            )
            .expect("valid template"),
        );
        (Some(RunLogs::open(out, start)?), bar)
    } else {
        (None, ProgressBar::hidden())
    };
    let mut log = EpisodeLog::new(&mut env);
    let t0 = Instant::now();
    let mut hooks = TrainHooks {
        base: &cfg,
        stage,
        robot: &robot,
        out,
        start,
        total,
        comm: comm.clone(),
        meter: meter.clone(),
        logs,
        bar: bar.clone(),
        all_skipped: 0,
        unstable_before: log.inner().counters().unstable_resets,
    };
    runner.train(&mut log, total, &mut hooks)?;
    if root {
        bar.finish_and_clear();
        println!(
            "done: iterations {start}→{total} in {:.1} s; newest checkpoint in {}",
            t0.elapsed().as_secs_f64(),
            out.display()
        );
    }
    Ok(())
}

/// The run's first lines: what trains, on what, for how long, and the schedule's stage.
fn print_start(
    cfg: &crate::config::Config,
    spec: &dppo_vecenv::EnvSpec,
    comm: &dyn dppo_rl::collective::Collective,
    threads: usize,
    start: u64,
    total: u64,
    out: &Path,
) {
    let ranks = match comm.size() {
        1 => String::new(),
        n => format!(" on each of {n} ranks"),
    };
    println!(
        "train --stage {}: {} envs × {} steps{ranks}, threads {}, iterations {start}→{total}, out {}",
        match &cfg.train.student {
            Some(s) => format!("student, {}", crate::student::describe(s)),
            None => "teacher".into(),
        },
        spec.num_envs,
        cfg.train.num_steps_per_env,
        threads,
        out.display()
    );
    if !cfg.schedule.is_empty() {
        let k = cfg.stage_index(start);
        let from = match k {
            0 => "the config's own".to_string(),
            k => format!("from iteration {}", cfg.schedule[k - 1].at),
        };
        println!(
            "schedule: stage {k} of {} ({from}), stages begin after iterations {:?}",
            cfg.schedule.len(),
            cfg.schedule.iter().map(|e| e.at).collect::<Vec<_>>()
        );
    }
}

/// Rank 0's TensorBoard events and `progress.csv`.
struct RunLogs {
    tb: TensorBoardWriter,
    csv: CsvWriter,
    columns: Vec<String>,
}

impl RunLogs {
    /// Opens both in `out`, dropping the CSV rows after `start` (a resumed run repeats them).
    fn open(out: &Path, start: u64) -> Result<Self> {
        let tb = TensorBoardWriter::create(out)?;
        let csv_path = out.join("progress.csv");
        drop_rows_after(&csv_path, start)?;
        let columns = columns();
        let refs: Vec<&str> = columns.iter().map(String::as_str).collect();
        let csv = CsvWriter::open(&csv_path, &refs)?;
        Ok(Self { tb, csv, columns })
    }

    /// One iteration's scalars: all of them to TensorBoard, the CSV's columns (NaN where absent).
    fn write(&mut self, iteration: u64, row: &[(String, f64)]) -> Result<()> {
        let tagged: Vec<(&str, f64)> = row.iter().map(|(k, v)| (k.as_str(), *v)).collect();
        self.tb.scalars(iteration as i64, &tagged)?;
        let values: Vec<f64> = self
            .columns
            .iter()
            .map(|c| {
                row.iter()
                    .find(|(k, _)| k == c)
                    .map_or(f64::NAN, |(_, v)| *v)
            })
            .collect();
        self.csv.row(&values)?;
        Ok(())
    }
}

/// What `dppo train` does around each iteration: restart the envs at checkpoint boundaries
/// (exact resume), begin the schedule's stages, stop a run whose minibatches all fail, log,
/// evaluate and checkpoint.
struct TrainHooks<'a> {
    /// The run's config, schedule included.
    base: &'a crate::config::Config,
    /// The config of the stage the run is in.
    stage: crate::config::Config,
    robot: &'a dppo_locomotion::RobotDescription,
    out: &'a Path,
    start: u64,
    total: u64,
    /// The ranks of the run; rank 0 alone logs, evaluates and writes checkpoints.
    comm: Arc<dyn dppo_rl::collective::Collective>,
    /// What `comm` spent, taken every iteration.
    meter: Arc<crate::ranks::Metered>,
    /// TensorBoard and the CSV (rank 0's; `None` on the other ranks).
    logs: Option<RunLogs>,
    bar: ProgressBar,
    /// Consecutive iterations whose every minibatch was skipped.
    all_skipped: u64,
    unstable_before: u64,
}

impl TrainHooks<'_> {
    /// Without a terminal the bar is hidden and would swallow the line. Rank 0 alone prints.
    fn print(&self, msg: String) {
        if self.comm.rank() != 0 {
            return;
        }
        if self.bar.is_hidden() {
            println!("{msg}");
        } else {
            self.bar.println(msg);
        }
    }

    /// Begins stage `k` once `it` iterations are done, as `--resume` from the checkpoint there
    /// would: the env built anew from the stage's config (the curriculum's levels carried over
    /// unless the terrain changes), the learner's state going on with the stage's `train`, an
    /// action the stage adds added.
    fn enter_stage(
        &mut self,
        k: usize,
        it: u64,
        runner: &mut OnPolicyRunner,
        log: &mut EpisodeLog<'_, LocomotionEnv>,
    ) -> Result<()> {
        let base = self.base;
        let stage = base.stage_at(it)?;
        let mut env = rank_env(&stage, self.robot, &*self.comm)
            .with_context(|| format!("schedule stage {k} (at = {it})"))?;
        env.set_stagger_first_episodes(true);
        if base.keeps_curriculum_at(it)? {
            let mut curriculum = log.inner().curriculum().clone();
            curriculum
                .set_rule(&stage.curriculum, &stage.terrain)
                .with_context(|| format!("schedule stage {k} (at = {it}): the curriculum"))?;
            env.set_curriculum(curriculum)?;
        }
        *log.inner_mut() = env;
        self.unstable_before = 0;
        let spec = log.inner().spec().clone();
        let mut state = runner.learner_state();
        state.config = stage.train.clone();
        if spec.action_dim > state.policy.action_dim() {
            state = state.with_added_actions(&spec)?;
        }
        *runner = OnPolicyRunner::from_state(&spec, state)
            .with_context(|| format!("schedule stage {k} (at = {it})"))?;
        crate::student::attach_teacher(runner, &spec, false)?;
        runner.set_collective(self.comm.clone());
        let entry = &base.schedule[k - 1];
        self.print(format!(
            "schedule: stage {k} of {} begins after iteration {it}: {}",
            base.schedule.len(),
            entry.describe()
        ));
        self.stage = stage;
        Ok(())
    }
}

impl IterationHooks<EpisodeLog<'_, LocomotionEnv>> for TrainHooks<'_> {
    type Error = anyhow::Error;

    fn before(
        &mut self,
        runner: &mut OnPolicyRunner,
        log: &mut EpisodeLog<'_, LocomotionEnv>,
    ) -> Result<()> {
        let it = runner.iteration();
        if it != self.start
            && let Some((k, _)) = self.base.stage_starting_at(it)
        {
            self.enter_stage(k, it, runner, log)?;
        }
        if it.is_multiple_of(self.base.runner.save_interval) || it == self.start {
            let (rank, seed) = (self.comm.rank(), self.base.seed);
            if self.comm.size() > 1 {
                runner.reseed_streams(crate::ranks::stream_seed(seed, rank, it));
            }
            let env_seed = crate::ranks::env_seed(seed, rank);
            let obs = log.inner_mut().restart(boundary_seed(env_seed, it));
            runner.set_observations(obs)?;
        }
        Ok(())
    }

    fn after(
        &mut self,
        runner: &OnPolicyRunner,
        log: &mut EpisodeLog<'_, LocomotionEnv>,
        stats: &IterationStats,
    ) -> Result<bool> {
        let cfg = &self.stage;
        if stats.update.minibatches == 0 && stats.update.skipped_minibatches > 0 {
            self.all_skipped += 1;
        } else {
            self.all_skipped = 0;
        }
        if self.all_skipped >= cfg.runner.max_skipped_iterations {
            self.bar.finish_and_clear();
            let kept = newest_checkpoint(self.out)?
                .map_or("none was written".to_string(), |(_, s)| {
                    s.display().to_string()
                });
            bail!(
                "iteration {}: every minibatch of the last {} iterations had a non-finite loss or gradient (check the reward weights and observation scales); stopped without saving, the newest checkpoint is {kept}",
                stats.iteration,
                self.all_skipped
            );
        }
        let unstable = log.inner().counters().unstable_resets - self.unstable_before;
        self.unstable_before += unstable;
        let episodes = log.take();
        let level = log.inner().curriculum().mean_level();
        let mut row = scalars(stats, level, &episodes);
        let (comm_s, comm_mb) = self.meter.take();
        if self.comm.size() > 1 {
            row.push(("Perf/comm_s".into(), comm_s));
            row.push(("Perf/comm_mb".into(), comm_mb));
        }
        if !self.base.schedule.is_empty() {
            // The stage the iteration trained in: a step in TensorBoard marks each boundary.
            let stage = self.base.stage_index(stats.iteration.saturating_sub(1));
            row.push(("Train/stage".into(), stage as f64));
        }
        let checkpoint = stats.iteration.is_multiple_of(cfg.runner.save_interval)
            || stats.iteration == self.total;
        if self.logs.is_none() {
            // Another rank than 0: it takes part in the checkpoint, and writes nothing itself.
            if checkpoint {
                share_checkpoint(&*self.comm, runner, log.inner().curriculum(), None)?;
            }
            return Ok(true);
        }
        let every = cfg.runner.eval_interval;
        if every > 0 && stats.iteration.is_multiple_of(every) {
            let report = evaluate(cfg, self.robot, runner, 1.0)?;
            self.print(format!(
                "eval at iteration {}: success {:.2}, falls {:.2}, distance {:.2} m, vx error {:.3} m/s ({} episodes, {:.1} s)",
                stats.iteration,
                report.success_rate,
                report.fall_rate,
                report.distance_m,
                report.tracking_error_vx,
                report.episodes,
                report.seconds
            ));
            row.extend(report.scalars());
        }
        self.logs
            .as_mut()
            .expect("rank 0 logs")
            .write(stats.iteration, &row)?;
        let mut text = line(stats, self.total, level, unstable);
        if self.comm.size() > 1 {
            text.push_str(&format!(" | comm {comm_s:.2}s {comm_mb:.0}MB"));
        }
        self.print(text);
        self.bar.inc(1);
        if checkpoint {
            if self.comm.size() > 1 {
                share_checkpoint(
                    &*self.comm,
                    runner,
                    log.inner().curriculum(),
                    Some(self.out),
                )?;
            }
            save(self.out, runner, log.inner().curriculum())?;
        }
        Ok(true)
    }
}

/// A checkpoint of a run of several ranks, on every rank: the weights compared (a hash; a
/// rank that differs from rank 0 ends the run, before anything is written), then every
/// rank's curriculum written by rank 0 (`out`) beside the checkpoint it is about to save.
fn share_checkpoint(
    comm: &dyn dppo_rl::collective::Collective,
    runner: &OnPolicyRunner,
    curriculum: &dppo_terrain::Curriculum,
    out: Option<&Path>,
) -> Result<()> {
    dppo_rl::collective::check_same(comm, weights_hash(runner)?, "weights")
        .with_context(|| format!("iteration {}", runner.iteration()))?;
    let mine = serde_json::to_vec(curriculum).context("serialising the curriculum")?;
    let all = comm.gather_bytes(&mine);
    if let Some(out) = out {
        let stem = out.join(format!("model_{}", runner.iteration()));
        for (rank, bytes) in all.iter().enumerate().skip(1) {
            write_atomic(&crate::run_dir::rank_curriculum_path(&stem, rank), bytes)?;
        }
    }
    Ok(())
}

/// A hash of the learner's weights, the same bits on every host.
pub(crate) fn weights_hash(runner: &OnPolicyRunner) -> Result<u64> {
    use dppo_rl::collective::{FNV_OFFSET, fnv1a};
    let mut h = FNV_OFFSET;
    for (_, v) in runner.learner_state().policy.params().iter() {
        let t = v.as_tensor().flatten_all()?;
        h = dppo_nn::util::with_f32_slice(&t, |s| {
            s.iter()
                .fold(h, |h, x| fnv1a(h, &x.to_bits().to_le_bytes()))
        })?;
    }
    Ok(h)
}

/// The env of this rank: `env.num_envs / ranks` envs, seeded by rank ([`crate::ranks`]).
fn rank_env(
    stage: &crate::config::Config,
    robot: &dppo_locomotion::RobotDescription,
    comm: &dyn dppo_rl::collective::Collective,
) -> Result<LocomotionEnv> {
    if comm.size() == 1 {
        return runtime::env(stage, robot);
    }
    let mut local = stage.clone();
    local.env.num_envs /= comm.size();
    local.seed = crate::ranks::env_seed(stage.seed, comm.rank());
    runtime::env(&local, robot)
}

/// Before a run of several ranks: the env count splits evenly, and every rank was started
/// with the same config and the same binary (compared by hash; the error names the first rank
/// that differs).
fn check_ranks(
    comm: &dyn dppo_rl::collective::Collective,
    cfg: &crate::config::Config,
) -> Result<()> {
    use dppo_rl::collective::{FNV_OFFSET, check_same, fnv1a};
    let n = comm.size();
    if !cfg.env.num_envs.is_multiple_of(n) {
        bail!(
            "env.num_envs = {} does not split over {n} ranks: choose a multiple of {n}",
            cfg.env.num_envs
        );
    }
    check_same(comm, crate::ranks::binary_hash()?, "binary")
        .context("the ranks must run one dppo build")?;
    check_same(comm, fnv1a(FNV_OFFSET, cfg.to_toml().as_bytes()), "config")
        .context("the ranks must be started with the same options")?;
    Ok(())
}

/// Columns of `progress.csv` (the same names as the TensorBoard tags): the learner's, the
/// episode means of every reward term, distance and tracking error, and the evaluation's
/// (empty between evaluations).
fn columns() -> Vec<String> {
    let mut c: Vec<String> = COLUMNS.iter().map(|s| s.to_string()).collect();
    c.extend(
        dppo_locomotion::rewards::TERM_NAMES
            .iter()
            .map(|n| format!("Episode/rew_{n}")),
    );
    c.push("Episode/distance_m".into());
    c.extend(
        [
            "fall_tilt",
            "fall_height",
            "fall_contact",
            "fall_stall",
            "out_of_bounds",
        ]
        .iter()
        .map(|n| format!("Episode/{n}")),
    );
    c.extend(
        dppo_locomotion::TRACKING_ERROR_NAMES
            .iter()
            .map(|n| format!("Episode/{n}")),
    );
    c.extend(EVAL_COLUMNS.iter().map(|s| s.to_string()));
    c
}

/// The evaluation's means over its rows.
const EVAL_COLUMNS: [&str; 6] = [
    "Eval/success_rate",
    "Eval/fall_rate",
    "Eval/distance_m",
    "Eval/tracking_error_vx",
    "Eval/episodes",
    "Eval/mean_return",
];

/// What a training-time evaluation logs.
pub(crate) struct EvalReport {
    rows: Vec<dppo_locomotion::eval::EvalRow>,
    pub success_rate: f64,
    fall_rate: f64,
    distance_m: f64,
    pub tracking_error_vx: f64,
    episodes: usize,
    pub mean_return: f64,
    seconds: f64,
}

impl EvalReport {
    fn scalars(&self) -> Vec<(String, f64)> {
        let mut v: Vec<(String, f64)> = EVAL_COLUMNS
            .iter()
            .zip([
                self.success_rate,
                self.fall_rate,
                self.distance_m,
                self.tracking_error_vx,
                self.episodes as f64,
                self.mean_return,
            ])
            .map(|(k, x)| (k.to_string(), x))
            .collect();
        v.extend(self.rows.iter().map(|r| {
            (
                format!("Eval/success/{}_{}", r.terrain, r.level),
                r.success_rate,
            )
        }));
        v
    }
}

/// The suite of `dppo eval`, small: every terrain type at level 0 and at two thirds of the
/// way up, `runner.eval_episodes` episodes each, on the learner's deterministic policy, with
/// `noise_scale` × the config's observation and scan noise. It builds its own env and draws
/// nothing from the run's random streams, so resuming stays exact.
pub(crate) fn evaluate(
    cfg: &crate::config::Config,
    robot: &dppo_locomotion::RobotDescription,
    runner: &OnPolicyRunner,
    noise_scale: f64,
) -> Result<EvalReport> {
    use dppo_locomotion::eval::{self, EvalCase, SuiteConfig};
    let t0 = Instant::now();
    let levels = eval::default_levels(&cfg.terrain);
    let hard = levels[levels.len().saturating_sub(2)];
    let mut types = cfg.terrain.types.clone();
    types.dedup();
    let mut cases = Vec::new();
    for t in types {
        for level in [0, hard] {
            let case = EvalCase { terrain: t, level };
            if !cases.contains(&case) {
                cases.push(case);
            }
        }
    }
    let suite = SuiteConfig {
        cases,
        episodes: cfg.runner.eval_episodes.max(1),
        commands: eval::DEFAULT_COMMANDS.to_vec(),
        noise_scale,
        seed: cfg.seed,
        perturbations: vec![dppo_locomotion::perturbation::Perturbation::nominal()],
    };
    let rows = eval::evaluate(&cfg.env, &cfg.terrain, robot, &suite, |obs, actions| {
        runner
            .act_deterministic(obs, actions)
            .map_err(|e| e.to_string())
    })?;
    let mean = |f: &dyn Fn(&eval::EvalRow) -> f64| {
        rows.iter().map(f).sum::<f64>() / rows.len().max(1) as f64
    };
    Ok(EvalReport {
        success_rate: mean(&|r| r.success_rate),
        fall_rate: mean(&|r| r.fall_rate),
        distance_m: mean(&|r| r.mean_distance_m),
        tracking_error_vx: mean(&|r| r.tracking_error.vx),
        episodes: rows.iter().map(|r| r.episodes).sum(),
        mean_return: mean(&|r| r.mean_return),
        seconds: t0.elapsed().as_secs_f64(),
        rows,
    })
}

/// The learner's columns of `progress.csv`.
pub(crate) const COLUMNS: [&str; 17] = [
    "iteration",
    "Train/total_env_steps",
    "Train/mean_reward",
    "Train/mean_episode_length",
    "Train/episodes",
    "Train/invalid_transitions",
    "Episode/terrain_level",
    "Loss/value_function",
    "Loss/surrogate",
    "Loss/entropy",
    "Loss/kl",
    "Loss/distillation",
    "Loss/learning_rate",
    "Policy/mean_noise_std",
    "Perf/total_fps",
    "Perf/collection_time",
    "Perf/learning_time",
];

pub(crate) fn scalars(
    s: &IterationStats,
    level: f64,
    episodes: &[(String, f64)],
) -> Vec<(String, f64)> {
    let u = &s.update;
    let mut v: Vec<(String, f64)> = [
        ("iteration", s.iteration as f64),
        ("Train/total_env_steps", s.total_env_steps as f64),
        ("Train/mean_reward", s.mean_return),
        ("Train/mean_episode_length", s.mean_episode_length),
        ("Train/episodes", s.episodes_finished as f64),
        ("Train/invalid_transitions", s.invalid_transitions as f64),
        ("Episode/terrain_level", level),
        ("Loss/value_function", u.value_loss),
        ("Loss/surrogate", u.surrogate_loss),
        ("Loss/entropy", u.entropy),
        ("Loss/kl", u.kl),
        ("Loss/distillation", u.distillation_loss),
        ("Loss/learning_rate", u.learning_rate),
        ("Policy/mean_noise_std", s.action_std),
        ("Perf/total_fps", s.steps_per_s),
        ("Perf/collection_time", s.collect_s),
        ("Perf/learning_time", s.learn_s),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    v.extend(episodes.iter().map(|(k, x)| (format!("Episode/{k}"), *x)));
    v
}

fn line(s: &IterationStats, total: u64, level: f64, unstable: u64) -> String {
    let u = &s.update;
    // No episode has ended yet: a dash, not NaN.
    let or_dash = |x: f64, width: usize, digits: usize| {
        if x.is_finite() {
            format!("{x:width$.digits$}")
        } else {
            format!("{:>width$}", "–")
        }
    };
    format!(
        "it {:>5}/{total} | collect {:5.1}s learn {:5.1}s | {:6.0} steps/s | return {} len {} | level {:4.2} | value {:.4} surr {:+.4} ent {:6.2}{} | kl {:.4} lr {:.1e} | std {:.3}{}{}",
        s.iteration,
        s.collect_s,
        s.learn_s,
        s.steps_per_s,
        or_dash(s.mean_return, 8, 3),
        or_dash(s.mean_episode_length, 6, 1),
        level,
        u.value_loss,
        u.surrogate_loss,
        u.entropy,
        distill_note(u),
        u.kl,
        u.learning_rate,
        s.action_std,
        if u.skipped_minibatches > 0 {
            format!(
                " | skipped {} non-finite minibatches",
                u.skipped_minibatches
            )
        } else {
            String::new()
        },
        if unstable > 0 {
            format!(" | {unstable} unstable resets")
        } else {
            String::new()
        }
    )
}

/// ` distill X` for a student whose loss has the distillation term, nothing otherwise.
pub(crate) fn distill_note(u: &dppo_rl::UpdateStats) -> String {
    if u.distillation_loss > 0.0 {
        format!(" distill {:.4}", u.distillation_loss)
    } else {
        String::new()
    }
}

/// Seed of the env restart at iteration `it` of a run seeded `seed`.
pub(crate) fn boundary_seed(seed: u64, it: u64) -> u64 {
    seed ^ it.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

/// The config of this invocation. A resumed run starts from its folder's saved `config.toml`
/// (unless `--config` names a file), so resuming needs no options; the command's own options
/// apply on top, and [`check_same_run`] refuses any that change the run.
pub(crate) fn run_config(args: &TrainArgs, resume: bool) -> Result<crate::config::Config> {
    let mut common = args.common.clone();
    let saved = args.out.join(CONFIG_FILE);
    if resume && common.config.is_none() && saved.is_file() {
        common.config = Some(saved);
    }
    if let Some(task) = args.task {
        common.sets.insert(0, format!("task=\"{}\"", task.name()));
    }
    let mut cfg = common.config()?;
    if let Some(n) = args.envs {
        cfg.env.num_envs = n;
    }
    if let Some(n) = args.iterations {
        cfg.runner.iterations = n;
    }
    // Folders written before the run length was saved hold 0: the default then.
    if cfg.runner.iterations == 0 {
        cfg.runner.iterations = crate::config::RunnerConfig::default().iterations;
    }
    cfg.train.seed = cfg.seed;
    Ok(cfg)
}

//! `dppo train`: one driver for every task ([`task::TrainTask`]: the humanoid, the toy
//! pit-jumper) — the run folder, resume, the schedule's stages, ranks, logs, training-time
//! evaluation and checkpoints around the PPO runner.
//!
//! Resuming is exact: envs restart from a seed derived from the run seed and the iteration at
//! every checkpoint boundary (every `runner.save_interval` iterations), and a checkpoint stores
//! the learner (weights, optimiser, normaliser, RNGs) plus the curriculum. A run killed at any
//! moment and resumed with `--resume` ends with the same weights, bit for bit, as one that ran
//! straight through.

mod humanoid;
mod logs;
pub(crate) mod pit_jumper;
mod task;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use dppo_rl::collective::Collective;
use dppo_rl::{IterationHooks, IterationStats, OnPolicyRunner};
use dppo_terrain::Curriculum;
use dppo_vecenv::VecEnv;
use indicatif::{ProgressBar, ProgressStyle};

pub(crate) use humanoid::evaluate;
use logs::RunLogs;
use task::TrainTask;

use crate::config::Config;
use crate::run_dir::{
    CONFIG_FILE, RunLock, check_same_run, checkpoints, load_learner, load_newest_intact,
    newest_checkpoint, read_curriculum, read_rank_curriculum, save, write_atomic,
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
    /// Training stage (default: teacher; a resumed run keeps its own).
    #[arg(long, value_enum)]
    pub stage: Option<Stage>,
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

/// `dppo train`: the run's config, then the driver on the config's task.
pub fn run(args: &TrainArgs) -> Result<()> {
    dppo_nn::memory::keep_freed_memory();
    let threads = runtime::init_threads(args.common.threads)?;
    let world = crate::ranks::world()?;
    let meter = Arc::new(crate::ranks::Metered::new(world));
    let comm: Arc<dyn Collective> = meter.clone();
    let root = comm.rank() == 0;
    let out = &args.out;
    let has_run = !checkpoints(out)?.is_empty();
    let resume = args.resume || (args.resume_or_start && has_run);
    if resume && !has_run {
        bail!("--resume: no checkpoint in {}", out.display());
    }
    let mut cfg = run_config(args, resume)?;
    match (args.stage, resume) {
        (Some(Stage::Student), false) => {
            if args.init_from.is_some() {
                bail!("--init-from: a student starts from its --teacher");
            }
            crate::student::configure(&mut cfg, args.method.into(), args.teacher.as_deref())?
        }
        (Some(Stage::Student), true) if cfg.train.student.is_none() => {
            bail!(
                "--stage student --resume: {} holds a teacher's run",
                out.display()
            )
        }
        (Some(Stage::Teacher), true) if cfg.train.student.is_some() => bail!(
            "--stage teacher --resume: {} holds a student's run",
            out.display()
        ),
        _ => {}
    }
    cfg.check_restart_period()?;
    // A refused config leaves no folder behind.
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    // Held by rank 0 until the training returns: no second run interleaves its files with
    // this one's.
    let _lock = if root {
        Some(RunLock::acquire(out)?)
    } else {
        None
    };
    if comm.size() > 1 {
        check_ranks(&*comm, &cfg)?;
    }
    let run = Run {
        args,
        cfg: &cfg,
        resume,
        has_run,
        threads,
        comm,
        meter,
    };
    match cfg.task {
        crate::config::Task::Humanoid => drive(humanoid::Humanoid::new(&cfg)?, run),
        crate::config::Task::PitJumper => drive(pit_jumper::PitJumperTask::new(&cfg)?, run),
    }
}

/// What the driver is handed: the invocation, its config and the ranks.
struct Run<'a> {
    args: &'a TrainArgs,
    cfg: &'a Config,
    resume: bool,
    /// `--out` held a checkpoint before this invocation.
    has_run: bool,
    threads: usize,
    comm: Arc<dyn Collective>,
    /// What `comm` spent, taken every iteration.
    meter: Arc<crate::ranks::Metered>,
}

/// The one training loop: the learner started, resumed or taken from `--init-from`, the
/// task's env for the stage the run is in, and [`TrainHooks`] around every iteration.
fn drive<T: TrainTask>(mut task: T, run: Run<'_>) -> Result<()> {
    let Run {
        args,
        cfg,
        resume,
        has_run,
        threads,
        comm,
        meter,
    } = run;
    let root = comm.rank() == 0;
    let out = &args.out;
    // The stage the run goes on in: the env and the learner are that stage's.
    let expected_start = match (resume, &args.init_from) {
        (true, _) => newest_checkpoint(out)?.map_or(0, |(it, _)| it),
        (false, Some(path)) => {
            dppo_rl::checkpoint::read_meta(crate::policy::resolve_checkpoint(path)?)?.iteration
        }
        (false, None) => 0,
    };
    let stage = cfg.stage_at(expected_start)?;
    let mut env = task.env(&stage, &*comm)?;
    let spec = env.spec().clone();
    let adds = task.adds_actions(&stage);
    let mut runner = match (has_run, resume) {
        (true, true) => {
            check_same_run(out, cfg)?;
            let rank = comm.rank();
            let (runner, curriculum) = match task.curriculum(&env) {
                None => (
                    load_newest_intact(out, &spec, &stage.train, adds, |_| Ok(()))?.0,
                    None,
                ),
                Some(_) if comm.size() == 1 => {
                    let (r, c) =
                        load_newest_intact(out, &spec, &stage.train, adds, read_curriculum)?;
                    // A run of several ranks saved each rank's envs apart.
                    (r, Some(c).filter(|c| c.num_envs() == spec.num_envs))
                }
                // A rank whose curriculum is missing, or saved by a run of another rank count,
                // starts a fresh one.
                Some(_) => load_newest_intact(out, &spec, &stage.train, adds, |s| {
                    Ok(read_rank_curriculum(s, rank).filter(|c| c.num_envs() == spec.num_envs))
                })?,
            };
            if curriculum.is_none() && task.curriculum(&env).is_some() && root {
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
                task.set_curriculum(&mut env, curriculum)?;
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
                let runner = load_learner(&stem, &spec, &stage.train, adds)
                    .with_context(|| format!("--init-from {}", path.display()))?;
                if root {
                    println!(
                        "starting from {} (iteration {}, {} env steps)",
                        stem.display(),
                        runner.iteration(),
                        runner.total_env_steps()
                    );
                }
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
        logs::print_start(
            task.describe(&stage),
            cfg,
            &spec,
            &*comm,
            threads,
            (start, total),
            out,
        );
        let bar = ProgressBar::new(total).with_position(start);
        bar.set_style(
            ProgressStyle::with_template(
                "{bar:40} {pos}/{len} iterations, {elapsed} elapsed, ETA {eta}",
            )
            .expect("valid template"),
        );
        (Some(RunLogs::open(out, start, task.columns())?), bar)
    } else {
        (None, ProgressBar::hidden())
    };
    let t0 = Instant::now();
    let unstable_before = task.unstable_resets(&env);
    let episode_keys = task
        .columns()
        .iter()
        .filter_map(|c| c.strip_prefix("Episode/").map(String::from))
        .collect();
    let mut hooks = TrainHooks {
        task,
        base: cfg,
        stage,
        out,
        start,
        total,
        comm: comm.clone(),
        meter,
        logs,
        bar: bar.clone(),
        all_skipped: 0,
        unstable_before,
        episode_keys,
    };
    runner.train(&mut env, total, &mut hooks)?;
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

/// What `dppo train` does around each iteration: restart the envs at checkpoint boundaries
/// (exact resume), begin the schedule's stages, stop a run whose minibatches all fail, log,
/// evaluate and checkpoint.
struct TrainHooks<'a, T: TrainTask> {
    task: T,
    /// The run's config, schedule included.
    base: &'a Config,
    /// The config of the stage the run is in.
    stage: Config,
    out: &'a Path,
    start: u64,
    total: u64,
    /// The ranks of the run; rank 0 alone logs, evaluates and writes checkpoints.
    comm: Arc<dyn Collective>,
    /// What `comm` spent, taken every iteration.
    meter: Arc<crate::ranks::Metered>,
    /// TensorBoard and the CSV (rank 0's; `None` on the other ranks).
    logs: Option<RunLogs>,
    bar: ProgressBar,
    /// Consecutive iterations whose every minibatch was skipped.
    all_skipped: u64,
    unstable_before: u64,
    /// The episode extras the CSV has a column for, in its order: what the ranks sum.
    episode_keys: Vec<String>,
}

impl<T: TrainTask> TrainHooks<'_, T> {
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
        env: &mut T::Env,
    ) -> Result<()> {
        let base = self.base;
        let stage = base.stage_at(it)?;
        let mut fresh = self
            .task
            .env(&stage, &*self.comm)
            .with_context(|| format!("schedule stage {k} (at = {it})"))?;
        if base.keeps_curriculum_at(it)?
            && let Some(old) = self.task.curriculum(env)
        {
            let mut curriculum = old.clone();
            curriculum
                .set_rule(&stage.curriculum, &stage.terrain)
                .with_context(|| format!("schedule stage {k} (at = {it}): the curriculum"))?;
            self.task.set_curriculum(&mut fresh, curriculum)?;
        }
        *env = fresh;
        self.unstable_before = self.task.unstable_resets(env);
        let spec = env.spec().clone();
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

impl<T: TrainTask> IterationHooks<T::Env> for TrainHooks<'_, T> {
    type Error = anyhow::Error;

    fn before(&mut self, runner: &mut OnPolicyRunner, env: &mut T::Env) -> Result<()> {
        let it = runner.iteration();
        if it != self.start
            && let Some((k, _)) = self.base.stage_starting_at(it)
        {
            self.enter_stage(k, it, runner, env)?;
        }
        if it.is_multiple_of(self.base.runner.save_interval) || it == self.start {
            let (rank, seed) = (self.comm.rank(), self.base.seed);
            if self.comm.size() > 1 {
                runner.reseed_streams(crate::ranks::stream_seed(seed, rank, it));
            }
            let env_seed = crate::ranks::env_seed(seed, rank);
            let obs = self.task.restart(env, boundary_seed(env_seed, it));
            runner.set_observations(obs)?;
        }
        Ok(())
    }

    fn after(
        &mut self,
        runner: &OnPolicyRunner,
        env: &mut T::Env,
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
        let unstable = self.task.unstable_resets(env) - self.unstable_before;
        self.unstable_before += unstable;
        let curriculum = self.task.curriculum(env);
        let (stats, level) = &over_ranks(
            &*self.comm,
            stats,
            curriculum.map(Curriculum::mean_level),
            &self.episode_keys,
        );
        let level = *level;
        let mut row = logs::scalars(stats, level);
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
                share_checkpoint(&*self.comm, runner, curriculum, None)?;
            }
            return Ok(true);
        }
        let every = cfg.runner.eval_interval;
        if every > 0 && stats.iteration.is_multiple_of(every) {
            let eval = self.task.evaluate(cfg, runner)?;
            self.print(format!(
                "eval at iteration {}: {}",
                stats.iteration, eval.summary
            ));
            row.extend(eval.scalars);
        }
        self.logs
            .as_mut()
            .expect("rank 0 logs")
            .write(stats.iteration, &row)?;
        let mut text = logs::line(stats, self.total, level, unstable);
        if self.comm.size() > 1 {
            text.push_str(&format!(" | comm {comm_s:.2}s {comm_mb:.0}MB"));
        }
        self.print(text);
        self.bar.inc(1);
        if checkpoint {
            if self.comm.size() > 1 {
                share_checkpoint(&*self.comm, runner, curriculum, Some(self.out))?;
            }
            match curriculum {
                Some(c) => save(self.out, runner, c)?,
                None => {
                    let stem = self.out.join(format!("model_{}", runner.iteration()));
                    runner
                        .save_checkpoint(&stem)
                        .with_context(|| format!("cannot write checkpoint {}", stem.display()))?;
                }
            }
        }
        Ok(true)
    }
}

/// The iteration's episode counts and means and the curriculum's mean level over every rank's
/// envs (one rank: as they are), for the logs. `keys`: the episode extras summed, in one order
/// on every rank. The running mean return and length stay rank 0's (its last 100 episodes).
fn over_ranks(
    comm: &dyn Collective,
    stats: &IterationStats,
    level: Option<f64>,
    keys: &[String],
) -> (IterationStats, Option<f64>) {
    if comm.size() == 1 {
        return (stats.clone(), level);
    }
    let n = stats.episodes_finished as f64;
    let mut sums = vec![n, stats.invalid_transitions as f64, level.unwrap_or(0.0)];
    sums.extend(keys.iter().map(|k| {
        let mean = stats.episode_extras.iter().find(|(e, _)| e == k);
        mean.map_or(0.0, |(_, x)| x * n)
    }));
    comm.sum_f64(&mut sums);
    let mut all = stats.clone();
    all.episodes_finished = sums[0] as usize;
    all.invalid_transitions = sums[1] as usize;
    all.episode_extras = if sums[0] > 0.0 {
        keys.iter()
            .zip(&sums[3..])
            .map(|(k, s)| (k.clone(), s / sums[0]))
            .collect()
    } else {
        Vec::new()
    };
    (all, level.map(|_| sums[2] / comm.size() as f64))
}

/// A checkpoint of a run of several ranks, on every rank: the weights compared (a hash; a
/// rank that differs from rank 0 ends the run, before anything is written), then every
/// rank's curriculum (where the task has one) written by rank 0 (`out`) beside the checkpoint
/// it is about to save.
fn share_checkpoint(
    comm: &dyn Collective,
    runner: &OnPolicyRunner,
    curriculum: Option<&Curriculum>,
    out: Option<&Path>,
) -> Result<()> {
    dppo_rl::collective::check_same(comm, weights_hash(runner)?, "weights")
        .with_context(|| format!("iteration {}", runner.iteration()))?;
    let Some(curriculum) = curriculum else {
        return Ok(());
    };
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

/// Before a run of several ranks: the env count splits evenly, and every rank was started
/// with the same config and the same binary (compared by hash; the error names the first rank
/// that differs).
fn check_ranks(comm: &dyn Collective, cfg: &Config) -> Result<()> {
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

/// Seed of the env restart at iteration `it` of a run seeded `seed`.
pub(crate) fn boundary_seed(seed: u64, it: u64) -> u64 {
    seed ^ it.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

/// The config of this invocation. A resumed run starts from its folder's saved `config.toml`
/// (unless `--resume` is given a `--config`), so resuming needs no options; the command's own
/// options apply on top, and [`check_same_run`] refuses any that change the run. Under
/// `--resume-or-start` a `--config` is the file the run started from: a resume reads the saved
/// one, which holds what the start added to it (a student's teacher and method).
pub(crate) fn run_config(args: &TrainArgs, resume: bool) -> Result<Config> {
    let mut common = args.common.clone();
    let saved = args.out.join(CONFIG_FILE);
    if resume && saved.is_file() && (common.config.is_none() || args.resume_or_start) {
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

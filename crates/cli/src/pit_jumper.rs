//! `dppo train --task pit-jumper`: the teacher and student stages on the built-in perceptive
//! toy task ([`PitJumper`]), with the run folder of a humanoid run (`config.toml`,
//! `progress.csv` under the same column names, `model_N` checkpoints, exact resume), so that
//! `dppo compare` and `dppo plot` read both. A run takes seconds.

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Result, bail};
use dppo_metrics::CsvWriter;
use dppo_rl::collective::{Collective, check_same};
use dppo_rl::tasks::pit_jumper::PitJumper;
use dppo_rl::{IterationHooks, IterationStats, OnPolicyRunner, checkpoint};
use dppo_vecenv::VecEnv;

use crate::config::Config;
use crate::run_dir::{self, CONFIG_FILE};
use crate::train::{self, TrainArgs};

/// Steps after which an evaluation gives up on unfinished episodes (episodes last 160).
const EVAL_MAX_STEPS: usize = 1_000;
/// Seed of the evaluation tracks (none of the training streams).
pub const EVAL_SEED: u64 = 0x5EED_E7A1;

/// `(success rate, mean return)` of the runner's deterministic policy over `episodes` tracks
/// with `noise_scale` × the nominal scan noise.
pub fn evaluate(runner: &OnPolicyRunner, episodes: usize, noise_scale: f64) -> Result<(f64, f64)> {
    let mut env = PitJumper::new(episodes.max(1), EVAL_SEED, noise_scale);
    let s = runner.evaluate(&mut env, EVAL_MAX_STEPS)?;
    Ok((s.success_rate(), s.mean_return))
}

fn columns() -> Vec<String> {
    let mut c: Vec<String> = train::COLUMNS.iter().map(|s| s.to_string()).collect();
    c.extend(["Eval/success_rate", "Eval/mean_return"].map(String::from));
    c
}

/// Trains (or resumes) the run `cfg` describes into `args.out`.
pub fn train(
    args: &TrainArgs,
    cfg: &Config,
    resume: bool,
    has_run: bool,
    threads: usize,
    comm: Arc<dyn Collective>,
) -> Result<()> {
    let out = &args.out;
    let root = comm.rank() == 0;
    let scale = cfg.env.scan_noise.scale;
    // Each rank of a data-parallel run steps its share of the envs (see `crate::ranks`).
    let n = cfg.env.num_envs / comm.size();
    let env_seed = crate::ranks::env_seed(cfg.seed, comm.rank());
    let mut env = PitJumper::new(n, train::boundary_seed(env_seed, 0), scale);
    let spec = env.spec().clone();
    let mut runner = match (has_run, resume) {
        (true, true) => {
            run_dir::check_same_run(out, cfg)?;
            run_dir::load_newest_intact(out, &spec, &cfg.train, false, |_| Ok(()))?.0
        }
        (false, true) => bail!("--resume: no checkpoint in {}", out.display()),
        (true, false) => bail!(
            "{} already holds a run: pass --resume to continue it, or choose another --out",
            out.display()
        ),
        (false, false) => match &args.init_from {
            Some(path) => {
                let stem = crate::policy::resolve_checkpoint(path)?;
                OnPolicyRunner::from_state(
                    &spec,
                    checkpoint::LearnerState::read(&stem, &spec, Some(cfg.train.clone()))?,
                )?
            }
            None => OnPolicyRunner::new(&spec, cfg.train.clone())?,
        },
    };
    crate::student::attach_teacher(&mut runner, &spec, !resume)?;
    runner.set_collective(comm.clone());
    let (start, total) = (runner.iteration(), cfg.runner.iterations);
    if !root {
        let mut hooks = Hooks {
            cfg,
            out,
            start,
            total,
            csv: None,
            columns: Vec::new(),
            comm,
        };
        return runner.train(&mut env, total, &mut hooks);
    }
    run_dir::write_atomic(&out.join(CONFIG_FILE), cfg.to_toml().as_bytes())?;
    println!(
        "train --task pit-jumper --stage {}: {n} envs × {} steps, scan noise × {scale}, {threads} threads, iterations {start}→{total}, out {}",
        match &cfg.train.student {
            Some(s) => format!("student, {}", crate::student::describe(s)),
            None => "teacher".into(),
        },
        cfg.train.num_steps_per_env,
        out.display()
    );
    let csv_path = out.join("progress.csv");
    run_dir::drop_rows_after(&csv_path, start)?;
    let columns = columns();
    let refs: Vec<&str> = columns.iter().map(String::as_str).collect();
    let mut hooks = Hooks {
        cfg,
        out,
        start,
        total,
        csv: Some(CsvWriter::open(&csv_path, &refs)?),
        columns,
        comm,
    };
    let t0 = Instant::now();
    runner.train(&mut env, total, &mut hooks)?;
    println!(
        "done: iterations {start}→{total} in {:.1} s; newest checkpoint in {}",
        t0.elapsed().as_secs_f64(),
        out.display()
    );
    Ok(())
}

struct Hooks<'a> {
    cfg: &'a Config,
    out: &'a Path,
    start: u64,
    total: u64,
    /// Rank 0's CSV (the other ranks of a data-parallel run write nothing).
    csv: Option<CsvWriter>,
    columns: Vec<String>,
    comm: Arc<dyn Collective>,
}

impl IterationHooks<PitJumper> for Hooks<'_> {
    type Error = anyhow::Error;

    /// At every checkpoint boundary the tracks restart from a seed of the run seed and the
    /// iteration, so a resumed run continues exactly as one that never stopped.
    fn before(&mut self, runner: &mut OnPolicyRunner, env: &mut PitJumper) -> Result<()> {
        let it = runner.iteration();
        if it.is_multiple_of(self.cfg.runner.save_interval) || it == self.start {
            let (seed, rank) = (self.cfg.seed, self.comm.rank());
            if self.comm.size() > 1 {
                runner.reseed_streams(crate::ranks::stream_seed(seed, rank, it));
            }
            let n = env.spec().num_envs;
            *env = PitJumper::new(
                n,
                train::boundary_seed(crate::ranks::env_seed(seed, rank), it),
                env.noise_scale(),
            );
            runner.set_observations(env.reset())?;
        }
        Ok(())
    }

    fn after(
        &mut self,
        runner: &OnPolicyRunner,
        env: &mut PitJumper,
        stats: &IterationStats,
    ) -> Result<bool> {
        let checkpoint = stats
            .iteration
            .is_multiple_of(self.cfg.runner.save_interval)
            || stats.iteration == self.total;
        if self.comm.size() > 1 && checkpoint {
            check_same(&*self.comm, train::weights_hash(runner)?, "weights")?;
        }
        let Some(csv) = self.csv.as_mut() else {
            return Ok(true);
        };
        let mut row = train::scalars(stats, 0.0, &[]);
        let every = self.cfg.runner.eval_interval;
        let mut eval = String::new();
        if every > 0 && stats.iteration.is_multiple_of(every) {
            let (success, ret) =
                evaluate(runner, self.cfg.runner.eval_episodes, env.noise_scale())?;
            row.push(("Eval/success_rate".into(), success));
            row.push(("Eval/mean_return".into(), ret));
            eval = format!(" | eval success {success:.2} return {ret:.1}");
        }
        let values: Vec<f64> = self
            .columns
            .iter()
            .map(|c| {
                row.iter()
                    .find(|(k, _)| k == c)
                    .map_or(f64::NAN, |(_, v)| *v)
            })
            .collect();
        csv.row(&values)?;
        let u = &stats.update;
        println!(
            "it {:>4}/{} | {:6.0} steps/s | return {:7.2} len {:5.1} | kl {:.4} lr {:.1e}{} | std {:.3}{eval}",
            stats.iteration,
            self.total,
            stats.steps_per_s,
            stats.mean_return,
            stats.mean_episode_length,
            u.kl,
            u.learning_rate,
            train::distill_note(u),
            stats.action_std,
        );
        if checkpoint {
            let stem = self.out.join(format!("model_{}", stats.iteration));
            runner.save_checkpoint(&stem)?;
        }
        Ok(true)
    }
}

//! What a run writes as it trains: its first lines, one line per iteration, and rank 0's
//! TensorBoard events and `progress.csv` (the same names as the TensorBoard tags).

use std::path::Path;

use anyhow::Result;
use dppo_metrics::{CsvWriter, TensorBoardWriter};
use dppo_rl::IterationStats;

use crate::run_dir::drop_rows_after;

/// Rank 0's TensorBoard events and `progress.csv`.
pub(super) struct RunLogs {
    tb: TensorBoardWriter,
    csv: CsvWriter,
    columns: Vec<String>,
}

impl RunLogs {
    /// Opens both in `out`, dropping the CSV rows after `start` (a resumed run repeats them);
    /// the CSV's columns are the learner's ([`COLUMNS`]) and then `task_columns`.
    pub(super) fn open(out: &Path, start: u64, task_columns: Vec<String>) -> Result<Self> {
        let tb = TensorBoardWriter::create(out)?;
        let csv_path = out.join("progress.csv");
        drop_rows_after(&csv_path, start)?;
        let mut columns: Vec<String> = COLUMNS.iter().map(|s| s.to_string()).collect();
        columns.extend(task_columns);
        let refs: Vec<&str> = columns.iter().map(String::as_str).collect();
        let csv = CsvWriter::open(&csv_path, &refs)?;
        Ok(Self { tb, csv, columns })
    }

    /// One iteration's scalars: all of them to TensorBoard, the CSV's columns (NaN where absent).
    pub(super) fn write(&mut self, iteration: u64, row: &[(String, f64)]) -> Result<()> {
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

/// The learner's columns of `progress.csv`.
pub(super) const COLUMNS: [&str; 17] = [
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

/// The learner's scalars of an iteration, the env's episode means (`Episode/…`) and the
/// curriculum's mean level where the task has one.
pub(super) fn scalars(s: &IterationStats, level: Option<f64>) -> Vec<(String, f64)> {
    let u = &s.update;
    let mut v: Vec<(String, f64)> = [
        ("iteration", s.iteration as f64),
        ("Train/total_env_steps", s.total_env_steps as f64),
        ("Train/mean_reward", s.mean_return),
        ("Train/mean_episode_length", s.mean_episode_length),
        ("Train/episodes", s.episodes_finished as f64),
        ("Train/invalid_transitions", s.invalid_transitions as f64),
        ("Episode/terrain_level", level.unwrap_or(f64::NAN)),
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
    v.extend(
        s.episode_extras
            .iter()
            .map(|(k, x)| (format!("Episode/{k}"), *x)),
    );
    v
}

/// The log line of an iteration.
pub(super) fn line(s: &IterationStats, total: u64, level: Option<f64>, unstable: u64) -> String {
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
        "it {:>5}/{total} | collect {:5.1}s learn {:5.1}s | {:6.0} steps/s | return {} len {}{} | value {:.4} surr {:+.4} ent {:6.2}{} | kl {:.4} lr {:.1e} | std {:.3}{}{}",
        s.iteration,
        s.collect_s,
        s.learn_s,
        s.steps_per_s,
        or_dash(s.mean_return, 8, 3),
        or_dash(s.mean_episode_length, 6, 1),
        level.map_or(String::new(), |l| format!(" | level {l:4.2}")),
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
pub(super) fn distill_note(u: &dppo_rl::UpdateStats) -> String {
    if u.distillation_loss > 0.0 {
        format!(" distill {:.4}", u.distillation_loss)
    } else {
        String::new()
    }
}

/// The run's first lines: what trains, on what, for how long, and the schedule's stage.
pub(super) fn print_start(
    task: (String, String),
    cfg: &crate::config::Config,
    spec: &dppo_vecenv::EnvSpec,
    comm: &dyn dppo_rl::collective::Collective,
    threads: usize,
    (start, total): (u64, u64),
    out: &Path,
) {
    let ranks = match comm.size() {
        1 => String::new(),
        n => format!(" on each of {n} ranks"),
    };
    let (name, note) = task;
    println!(
        "train{name} --stage {}: {} envs × {} steps{ranks}{note}, threads {}, iterations {start}→{total}, out {}",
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

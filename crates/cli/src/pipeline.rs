//! `dppo pipeline`: the main job on a small budget — the teacher (the built-in one by default)
//! evaluated on the terrain suite, one `play` episode with its video, and a short continuation
//! of its training, all into one folder with a `README.md` that links what was made.
//!
//! Every step is the same `dppo` command a user would type, run as a child process of this
//! binary; the command lines are printed and kept in `commands.sh`, so each step can be rerun
//! or scaled up by hand. A step whose output is already there is skipped, so an interrupted
//! pipeline goes on where it stopped.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use anyhow::{Context, Result, bail};
use clap::Args;
use serde::Deserialize;

use crate::policy::resolve_checkpoint;

/// Options of `dppo pipeline`.
#[derive(Args)]
pub struct PipelineArgs {
    /// Output folder (evaluation, play episode, training run, README.md).
    #[arg(long, default_value = "runs/pipeline")]
    pub out: PathBuf,
    /// The teacher to start from: `teacher` (the built-in one), a checkpoint or a run folder.
    #[arg(long, default_value = "teacher")]
    pub checkpoint: PathBuf,
    /// Evaluation rows, `TYPE` or `TYPE:LEVEL` (repeatable); default: the whole suite.
    #[arg(long = "terrain", value_name = "TYPE[:LEVEL]")]
    pub terrains: Vec<String>,
    /// Evaluation episodes per row.
    #[arg(long, default_value_t = 2)]
    pub episodes: usize,
    /// The tile of the `play` episode.
    #[arg(long, default_value = "stairs_up:3")]
    pub play_terrain: String,
    /// The `play` episode's command `VX,VY,YAW`.
    #[arg(long, default_value = "0.6,0,0", allow_hyphen_values = true)]
    pub play_command: String,
    /// The `play` episode's length (s).
    #[arg(long, default_value_t = 10.0)]
    pub play_seconds: f64,
    /// A student to evaluate as on the robot (its scan from each robot's depth camera through an
    /// elevation map): default the built-in `student` when this binary ships one.
    #[arg(long, value_name = "CHECKPOINT")]
    pub student: Option<PathBuf>,
    /// Iterations of training continued from the checkpoint (its run's settings, exact resume).
    #[arg(long, default_value_t = 10)]
    pub iterations: u64,
    /// Worker threads of every step (default: RAYON_NUM_THREADS, else all cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

/// The evaluation table, the play summary line and the student's table, as the steps print them.
const EVAL_MD: &str = "eval.md";
const PLAY_TXT: &str = "play.txt";
const STUDENT_EVAL_MD: &str = "student_eval.md";
/// The settings the folder's steps were made with.
const SETTINGS_JSON: &str = "pipeline.json";

/// The parts of `dppo eval --save-json` the summary reads.
#[derive(Deserialize)]
struct EvalReport {
    iteration: u64,
    rows: Vec<EvalRowSummary>,
}

#[derive(Deserialize)]
struct EvalRowSummary {
    terrain: String,
    level: usize,
    episodes: usize,
    success_rate: f64,
    fall_rate: f64,
}

pub fn run(args: &PipelineArgs) -> Result<()> {
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    if !(args.play_seconds > 0.0 && args.play_seconds.is_finite()) {
        bail!("--play-seconds must be > 0 (got {})", args.play_seconds);
    }
    let out = &args.out;
    let stem = resolve_checkpoint(&args.checkpoint)?;
    let stem = std::path::absolute(&stem).unwrap_or(stem);
    check_continuation(&stem, args.iterations)?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    check_same_settings(args, &stem)?;
    let mut steps = Steps::new(out, args.threads)?;
    println!(
        "pipeline: {} → {}",
        args.checkpoint.display(),
        out.display()
    );

    // 1. Evaluation on the terrain suite.
    let eval_md = out.join(EVAL_MD);
    let eval_json = out.join("eval.json");
    let a = eval_args(args, &args.checkpoint, &eval_json, None);
    if !eval_json.is_file() {
        steps.run(&a, Some(&eval_md))?;
    } else {
        steps.skip(&a, &eval_json)?;
    }
    let report = read_report(&eval_json)?;

    // 2. One episode with its video.
    let play_dir = out.join("play");
    let play_summary = out.join(PLAY_TXT);
    let a: Vec<OsString> = vec![
        "play".into(),
        "--checkpoint".into(),
        args.checkpoint.clone().into(),
        "--terrain".into(),
        args.play_terrain.clone().into(),
        "--command".into(),
        args.play_command.clone().into(),
        "--seconds".into(),
        args.play_seconds.to_string().into(),
        "--out".into(),
        play_dir.clone().into(),
    ];
    if !play_summary.is_file() {
        steps.run(&a, Some(&play_summary))?;
    } else {
        steps.skip(&a, &play_summary)?;
    }

    // 3. The student through the robot's perception pipeline, when there is one.
    let student = args.student.clone().or_else(|| {
        crate::builtin::BUILTINS
            .iter()
            .any(|b| b.name == "student")
            .then(|| PathBuf::from("student"))
    });
    let student_md = out.join(STUDENT_EVAL_MD);
    let student_report = match &student {
        Some(s) => {
            let json = out.join("student_eval.json");
            let a = eval_args(args, s, &json, Some("elevation-map"));
            if json.is_file() {
                steps.skip(&a, &json)?;
            } else {
                steps.run(&a, Some(&student_md))?;
            }
            Some(read_report(&json)?)
        }
        None => None,
    };

    // 4. Training continued from the checkpoint: its run folder's config and curriculum, so the
    // continuation is the same run, resumed.
    let train_dir = out.join("train");
    let start = seed_run(&stem, &train_dir)?;
    let total = start + args.iterations;
    let a = vec![
        "train".into(),
        "--resume".into(),
        "--iterations".into(),
        total.to_string().into(),
        "--out".into(),
        train_dir.clone().into(),
    ];
    steps.run(&a, None)?;
    steps.run(&["plot".into(), train_dir.clone().into()], None)?;

    let (succ, eps) = overall_success(&report);
    let readme = summary(
        args,
        &Outcome {
            stem,
            report,
            student: student.zip(student_report),
            start,
            total,
        },
    );
    crate::run_dir::write_atomic(&out.join("README.md"), readme.as_bytes())?;
    println!(
        "pipeline done: success {succ:.2} over {eps} evaluation episodes; training {start}→{total}; \
         see {}",
        out.join("README.md").display()
    );
    Ok(())
}

/// The child processes of the pipeline and the script that repeats them.
struct Steps {
    exe: PathBuf,
    threads: Option<usize>,
    script: PathBuf,
}

impl Steps {
    fn new(out: &Path, threads: Option<usize>) -> Result<Self> {
        let exe = std::env::current_exe().context("cannot find the dppo binary")?;
        let script = out.join("commands.sh");
        std::fs::write(
            &script,
            "#!/bin/sh\n# The steps of `dppo pipeline`, in order.\nset -e\n",
        )
        .with_context(|| format!("cannot write {}", script.display()))?;
        Ok(Self {
            exe,
            threads,
            script,
        })
    }

    /// Records `dppo ARGS…` without running it: `done` shows it ran before.
    fn skip(&mut self, args: &[OsString], done: &Path) -> Result<()> {
        let line = self.record(args)?;
        println!("skipped (done: {} is there): {line}", done.display());
        Ok(())
    }

    /// `dppo ARGS…` with the pipeline's thread count, as a shell line appended to the script.
    fn record(&mut self, args: &[OsString]) -> Result<String> {
        let line = std::iter::once("dppo".to_string())
            .chain(
                self.with_threads(args)
                    .iter()
                    .map(|a| shell_word(&a.to_string_lossy())),
            )
            .collect::<Vec<_>>()
            .join(" ");
        let mut script = std::fs::read_to_string(&self.script).unwrap_or_default();
        script.push_str(&line);
        script.push('\n');
        std::fs::write(&self.script, script)
            .with_context(|| format!("cannot write {}", self.script.display()))?;
        Ok(line)
    }

    fn with_threads(&self, args: &[OsString]) -> Vec<OsString> {
        let mut args = args.to_vec();
        if let Some(t) = self.threads
            && args[0] != "plot"
        {
            args.extend(["--threads".into(), t.to_string().into()]);
        }
        args
    }

    /// Runs `dppo ARGS…`; with `capture`, its standard output also goes to that file (written
    /// after the step succeeds, so a file there means a finished step).
    fn run(&mut self, args: &[OsString], capture: Option<&Path>) -> Result<()> {
        let line = self.record(args)?;
        println!("$ {line}");
        let mut cmd = Command::new(&self.exe);
        cmd.args(self.with_threads(args)).stdin(Stdio::null());
        let status = match capture {
            None => cmd.status(),
            Some(file) => {
                let output = cmd.stderr(Stdio::inherit()).output();
                output.and_then(|o| {
                    print!("{}", String::from_utf8_lossy(&o.stdout));
                    if o.status.success() {
                        crate::run_dir::write_atomic(file, &o.stdout)
                            .map_err(std::io::Error::other)?;
                    }
                    Ok(o.status)
                })
            }
        }
        .with_context(|| format!("cannot run {}", self.exe.display()))?;
        if !status.success() {
            bail!("step failed ({status}): {line}");
        }
        Ok(())
    }
}

/// Quotes `w` for a POSIX shell when it needs it.
fn shell_word(w: &str) -> String {
    if !w.is_empty()
        && w.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./:,=+".contains(c))
    {
        w.to_string()
    } else {
        format!("'{}'", w.replace('\'', r"'\''"))
    }
}

/// Copies the checkpoint `stem` (its files and its run's `config.toml`) into `dir` unless `dir`
/// already holds a run; returns the checkpoint's iteration, where the continuation starts.
/// Refuses, before anything runs, a checkpoint whose run cannot go on `iterations` more as
/// the training step would (its config's checkpoints closer together than an episode).
fn check_continuation(stem: &Path, iterations: u64) -> Result<()> {
    let config = stem
        .parent()
        .unwrap_or(Path::new("."))
        .join(crate::run_dir::CONFIG_FILE);
    let Ok(text) = std::fs::read_to_string(&config) else {
        return Ok(()); // `seed_run` names the missing file.
    };
    let mut cfg = crate::config::Config::from_toml_str(&text)
        .with_context(|| format!("{}", config.display()))?;
    let meta = dppo_rl::checkpoint::read_meta(stem)
        .with_context(|| format!("cannot read {}", stem.display()))?;
    cfg.runner.iterations = meta.iteration + iterations;
    cfg.check_restart_period().with_context(|| {
        format!(
            "{}: its run cannot be continued by the pipeline's training step",
            stem.display()
        )
    })
}

fn seed_run(stem: &Path, dir: &Path) -> Result<u64> {
    let meta = dppo_rl::checkpoint::read_meta(stem)
        .with_context(|| format!("cannot read {}", stem.display()))?;
    if crate::run_dir::newest_checkpoint(dir)?.is_some() {
        return Ok(meta.iteration);
    }
    let src = stem.parent().unwrap_or(Path::new("."));
    let config = src.join(crate::run_dir::CONFIG_FILE);
    if !config.is_file() {
        bail!(
            "{}: its run folder has no {} to continue the training with",
            stem.display(),
            crate::run_dir::CONFIG_FILE
        );
    }
    let name = stem
        .file_name()
        .and_then(|n| n.to_str())
        .context("checkpoint names are UTF-8")?;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    // Files into a temporary name first: a half-copied checkpoint must not look like a run.
    let mut copied = Vec::new();
    for entry in std::fs::read_dir(src).with_context(|| format!("cannot read {}", src.display()))? {
        let path = entry?.path();
        let file = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if file.starts_with(&format!("{name}.")) {
            let tmp = dir.join(format!(".{file}.tmp"));
            std::fs::copy(&path, &tmp)
                .with_context(|| format!("cannot copy {} to {}", path.display(), dir.display()))?;
            copied.push((tmp, dir.join(file)));
        }
    }
    std::fs::copy(&config, dir.join(crate::run_dir::CONFIG_FILE))
        .with_context(|| format!("cannot copy {}", config.display()))?;
    // The sidecar (`model_N.json`) is what marks a checkpoint: rename it last.
    copied.sort_by_key(|(_, to)| to.extension().is_some_and(|e| e == "json") && !is_curriculum(to));
    for (tmp, to) in copied {
        std::fs::rename(&tmp, &to).with_context(|| format!("cannot write {}", to.display()))?;
    }
    Ok(meta.iteration)
}

fn is_curriculum(p: &Path) -> bool {
    p.to_string_lossy().ends_with(".curriculum.json")
}

/// `dppo eval` of `checkpoint` on the pipeline's rows, its report saved to `json`.
fn eval_args(
    args: &PipelineArgs,
    checkpoint: &Path,
    json: &Path,
    perception: Option<&str>,
) -> Vec<OsString> {
    let mut a: Vec<OsString> = vec!["eval".into(), "--checkpoint".into(), checkpoint.into()];
    if let Some(p) = perception {
        a.extend(["--perception".into(), p.into()]);
    }
    a.extend([
        "--episodes".into(),
        args.episodes.to_string().into(),
        "--save-json".into(),
        json.into(),
    ]);
    for t in &args.terrains {
        a.extend(["--terrain".into(), t.into()]);
    }
    a
}

/// Records the settings a folder's finished steps were made with, and refuses other settings
/// there: a rerun skips finished steps, which must not belong to another checkpoint.
fn check_same_settings(args: &PipelineArgs, stem: &Path) -> Result<()> {
    let settings = serde_json::json!({
        "checkpoint": stem.display().to_string(),
        "student": args.student.as_ref().map(|s| s.display().to_string()),
        "terrains": args.terrains,
        "episodes": args.episodes,
        "play_terrain": args.play_terrain,
        "play_command": args.play_command,
        "play_seconds": args.play_seconds,
    });
    let path = args.out.join(SETTINGS_JSON);
    if let Ok(bytes) = std::fs::read(&path) {
        let saved: serde_json::Value = serde_json::from_slice(&bytes)
            .with_context(|| format!("{} is not a pipeline's settings file", path.display()))?;
        if saved != settings {
            let changed = settings
                .as_object()
                .into_iter()
                .flatten()
                .find(|(k, v)| saved.get(k.as_str()) != Some(v))
                .map_or("?".to_string(), |(k, _)| k.clone());
            bail!(
                "{} holds a pipeline made with other settings ({changed} differs): choose \
                 another --out",
                args.out.display()
            );
        }
        return Ok(());
    }
    crate::run_dir::write_atomic(&path, serde_json::to_string_pretty(&settings)?.as_bytes())
}

fn read_report(path: &Path) -> Result<EvalReport> {
    serde_json::from_slice(
        &std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?,
    )
    .with_context(|| format!("{} is not an eval report", path.display()))
}

/// Success over every evaluation episode, and their number.
fn overall_success(r: &EvalReport) -> (f64, usize) {
    let eps: usize = r.rows.iter().map(|row| row.episodes).sum();
    let ok: f64 = r
        .rows
        .iter()
        .map(|row| row.success_rate * row.episodes as f64)
        .sum();
    (ok / eps.max(1) as f64, eps)
}

/// Success per terrain type, level by level, one table row a type in the suite's order.
fn by_type(r: &EvalReport) -> String {
    let mut types: Vec<&str> = Vec::new();
    for row in &r.rows {
        if !types.contains(&row.terrain.as_str()) {
            types.push(&row.terrain);
        }
    }
    let mut s = String::from("  | terrain | success by level |\n  | --- | --- |\n");
    for t in types {
        let cells: Vec<String> = r
            .rows
            .iter()
            .filter(|row| row.terrain == t)
            .map(|row| format!("{} {:.2}", row.level, row.success_rate))
            .collect();
        s.push_str(&format!("  | {t} | {} |\n", cells.join(", ")));
    }
    s
}

/// What the pipeline made, for its `README.md`.
struct Outcome {
    stem: PathBuf,
    report: EvalReport,
    /// The student evaluated and its report.
    student: Option<(PathBuf, EvalReport)>,
    start: u64,
    total: u64,
}

/// The folder's `README.md`: what each file is, the evaluation tables and the play summary.
fn summary(args: &PipelineArgs, o: &Outcome) -> String {
    let (report, stem, start, total) = (&o.report, &o.stem, o.start, o.total);
    let read = |p: &Path| std::fs::read_to_string(p).unwrap_or_default();
    let (succ, eps) = overall_success(report);
    let falls: f64 = report
        .rows
        .iter()
        .map(|r| r.fall_rate * r.episodes as f64)
        .sum::<f64>()
        / eps.max(1) as f64;
    let (student_line, student_section) = match &o.student {
        Some((name, r)) => {
            let (succ, eps) = overall_success(r);
            (
                format!(
                    "- `student_eval.md`, `student_eval.json`: the student `{}` (iteration {}) on \
                     the same rows, its scan from each robot's depth camera through an elevation \
                     map — success {succ:.2} over {eps} episodes.\n",
                    name.display(),
                    r.iteration
                ),
                format!(
                    "\n## Student, through the elevation map\n\n{}\n",
                    read(&args.out.join(STUDENT_EVAL_MD)).trim()
                ),
            )
        }
        None => (String::new(), String::new()),
    };
    format!(
        "# dppo pipeline\n\n\
         Checkpoint `{}` (`{}`, iteration {}).\n\n\
         - `eval.md`, `eval.json`: the evaluation suite, {} episodes per row — success {succ:.2}, \
         falls {falls:.2} over {eps} episodes; by terrain type:\n\n{}\n\
         - `play/`: one episode on `{}` at command `{}` — `video.gif`, `still.png` (its middle frame), `contacts.png` (foot \
         contacts against the gait's expected stance), `velocity.png`, `trajectory.csv`.\n\
         {student_line}\
         - `train/`: the training continued from iteration {start} to {total} (`progress.csv`, \
         TensorBoard events, checkpoints, `plots/`); `dppo train --resume --iterations N --out \
         {}` goes on with it.\n\
         - `commands.sh`: the commands that made all of this.\n\n\
         ## Evaluation\n\n{}\n\n## Play\n\n{}\n{student_section}",
        args.checkpoint.display(),
        stem.display(),
        report.iteration,
        args.episodes,
        by_type(report),
        args.play_terrain,
        args.play_command,
        args.out.join("train").display(),
        read(&args.out.join(EVAL_MD)).trim(),
        read(&args.out.join(PLAY_TXT)).trim(),
    )
}

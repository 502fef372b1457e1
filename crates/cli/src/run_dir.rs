//! A run folder: its `config.toml`, its checkpoints (`model_N` with the curriculum beside
//! them), its `progress.csv`, and the rules that keep it whole — every file written to a
//! temporary name and renamed, a resume that finds the newest checkpoint that loads, a resume
//! that refuses another config, and CSV rows of the iterations a resume repeats dropped first.
//! `dppo train` for both tasks, `compare`, `eval` and `pipeline` all go through it.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use dppo_rl::checkpoint::{self, LearnerState};
use dppo_rl::{OnPolicyRunner, TrainConfig};
use dppo_terrain::Curriculum;
use dppo_vecenv::EnvSpec;

use crate::runtime;

/// The run folder's copy of the run's config.
pub const CONFIG_FILE: &str = "config.toml";

/// The curriculum is written first; the learner's sidecar (`model_N.json`), written last, marks
/// the checkpoint complete.
pub(crate) fn save(out: &Path, runner: &OnPolicyRunner, curriculum: &Curriculum) -> Result<()> {
    let stem = out.join(format!("model_{}", runner.iteration()));
    let json = serde_json::to_vec(curriculum).context("serialising the curriculum")?;
    write_atomic(&curriculum_path(&stem), &json)?;
    runner
        .save_checkpoint(&stem)
        .with_context(|| format!("cannot write checkpoint {}", stem.display()))?;
    Ok(())
}

fn curriculum_path(stem: &Path) -> PathBuf {
    stem.with_extension("curriculum.json")
}

/// Where rank `rank` (≥ 1) of a run of several ranks keeps its curriculum beside checkpoint
/// `stem` (rank 0's is the plain `STEM.curriculum.json`).
pub(crate) fn rank_curriculum_path(stem: &Path, rank: usize) -> PathBuf {
    if rank == 0 {
        curriculum_path(stem)
    } else {
        stem.with_extension(format!("curriculum.rank{rank}.json"))
    }
}

/// The curriculum rank `rank` saved beside checkpoint `stem`, if it is there and reads.
pub(crate) fn read_rank_curriculum(stem: &Path, rank: usize) -> Option<Curriculum> {
    let bytes = std::fs::read(rank_curriculum_path(stem, rank)).ok()?;
    serde_json::from_slice(&bytes).ok()
}

pub(crate) fn read_curriculum(stem: &Path) -> Result<Curriculum> {
    let p = curriculum_path(stem);
    let bytes = std::fs::read(&p).with_context(|| format!("cannot read {}", p.display()))?;
    serde_json::from_slice(&bytes)
        .with_context(|| format!("{} is not a curriculum state", p.display()))
}

/// Every checkpoint `model_N` in `dir` whose sidecar exists, newest first: `(N, stem)`.
pub fn checkpoints(dir: &Path) -> Result<Vec<(u64, PathBuf)>> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(Vec::new());
    };
    let mut found = Vec::new();
    for e in entries {
        let name = e
            .with_context(|| format!("cannot list {}", dir.display()))?
            .file_name();
        let name = name.to_string_lossy();
        if let Some(n) = name
            .strip_prefix("model_")
            .and_then(|r| r.strip_suffix(".json"))
            .and_then(|n| n.parse::<u64>().ok())
        {
            found.push((n, dir.join(format!("model_{n}"))));
        }
    }
    found.sort_by_key(|f| std::cmp::Reverse(f.0));
    Ok(found)
}

/// The newest checkpoint `model_N` in `dir` (by its sidecar): `(N, stem)`.
pub fn newest_checkpoint(dir: &Path) -> Result<Option<(u64, PathBuf)>> {
    Ok(checkpoints(dir)?.into_iter().next())
}

/// The learner and curriculum of the newest checkpoint in `dir` that loads whole; each newer one
/// that does not (a truncated or corrupt file) is named on stderr with the reason, and skipped.
/// `adds_actions`: a checkpoint with fewer actions than the env gets the missing ones added
/// (see [`load_learner`]).
pub(crate) fn load_newest_intact<T>(
    dir: &Path,
    spec: &EnvSpec,
    train: &TrainConfig,
    adds_actions: bool,
    extra: impl Fn(&Path) -> Result<T>,
) -> Result<(OnPolicyRunner, T)> {
    let mut skipped = Vec::new();
    for (_, stem) in checkpoints(dir)? {
        if let Ok(saved) = checkpoint::saved_config(&stem)
            && let Some(change) = first_change(&saved, train)
        {
            eprintln!(
                "note: the run's config.toml trains with other settings than {} was saved with ({change}); \
                 going on with the config's",
                stem.display()
            );
        }
        let loaded = load_learner(&stem, spec, train, adds_actions)
            .and_then(|runner| Ok((runner, extra(&stem)?)));
        match loaded {
            Ok(found) => {
                if !skipped.is_empty() {
                    eprintln!(
                        "resuming from {} (skipped {})",
                        stem.display(),
                        skipped.join("; ")
                    );
                }
                return Ok(found);
            }
            Err(e) => skipped.push(format!(
                "{}: {}",
                stem.display(),
                runtime::one_line_error(&e)
            )),
        }
    }
    bail!(
        "no checkpoint in {} can be loaded: {}",
        dir.display(),
        skipped.join("; ")
    )
}

/// Whether a checkpoint saved without the gait's phase-rate action gets it added: the config
/// turns the action on (`env.gait.phase_rate_action`), e.g. a fork of a run without it.
pub(crate) fn adds_phase_action(cfg: &crate::config::Config) -> bool {
    cfg.env.gait.phase_rate_action.is_some()
}

/// The learner of checkpoint `stem`, trained with `train`. With `adds_actions`, a checkpoint
/// saved with fewer actions than the env's gets the missing ones added at mean 0
/// ([`LearnerState::read_adding_actions`]), and says so.
pub(crate) fn load_learner(
    stem: &Path,
    spec: &EnvSpec,
    train: &TrainConfig,
    adds_actions: bool,
) -> Result<OnPolicyRunner> {
    let saved = checkpoint::read_meta(stem)?.action_dim;
    if adds_actions && saved < spec.action_dim {
        println!(
            "{}: adding the gait's phase-rate action to its {saved} actions (it starts at rate 1)",
            stem.display()
        );
        let state = LearnerState::read_adding_actions(stem, spec, Some(train.clone()))?;
        return Ok(OnPolicyRunner::from_state(spec, state)?);
    }
    let state = LearnerState::read(stem, spec, Some(train.clone()))?;
    Ok(OnPolicyRunner::from_state(spec, state)?)
}

/// The config as saved in the run folder, without the run length (which `--resume` may change).
fn comparable(cfg: &crate::config::Config) -> String {
    let mut c = cfg.clone();
    c.runner.iterations = 0;
    c.to_toml()
}

/// The first line in which two training configs differ, as "`old` became `new`".
fn first_change(old: &TrainConfig, new: &TrainConfig) -> Option<String> {
    first_line_change(&toml::to_string(old).ok()?, &toml::to_string(new).ok()?)
}

/// The first line in which two texts differ, as "`old` became `new`".
fn first_line_change(old: &str, new: &str) -> Option<String> {
    old.lines()
        .zip(new.lines())
        .find(|(x, y)| x != y)
        .map(|(x, y)| format!("`{x}` became `{y}`"))
}

pub(crate) fn check_same_run(out: &Path, cfg: &crate::config::Config) -> Result<()> {
    let p = out.join(CONFIG_FILE);
    let Ok(saved) = std::fs::read_to_string(&p) else {
        return Ok(());
    };
    let saved = match crate::config::Config::from_toml_str(&saved) {
        Ok(c) => comparable(&c),
        Err(e) => bail!("{}: {e}", p.display()),
    };
    let now = comparable(cfg);
    if saved != now {
        let diff = first_line_change(&saved, &now);
        bail!(
            "--resume with a different config than the run in {} ({}); resume with the same options",
            out.display(),
            diff.unwrap_or_else(|| "sections differ".into())
        );
    }
    Ok(())
}

/// A resumed run repeats the iterations after its checkpoint: drop their old CSV rows first.
pub(crate) fn drop_rows_after(csv: &Path, iteration: u64) -> Result<()> {
    let Ok(text) = std::fs::read_to_string(csv) else {
        return Ok(());
    };
    let keep: Vec<&str> = text
        .lines()
        .enumerate()
        .filter(|(i, l)| {
            *i == 0
                || l.split(',')
                    .next()
                    .and_then(|v| v.parse::<f64>().ok())
                    .is_some_and(|v| v <= iteration as f64)
        })
        .map(|(_, l)| l)
        .collect();
    if keep.len() < text.lines().count() {
        write_atomic(csv, (keep.join("\n") + "\n").as_bytes())?;
    }
    Ok(())
}

/// Writes `bytes` to a temporary file beside `path`, syncs it and renames it over `path`.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    let tmp = path.with_extension("tmp");
    let mut f =
        std::fs::File::create(&tmp).with_context(|| format!("cannot write {}", tmp.display()))?;
    f.write_all(bytes)
        .and_then(|_| f.sync_all())
        .with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// The lock file a training holds in its run folder.
pub const LOCK_FILE: &str = "dppo.lock";

/// A run folder held by one training: created with the folder's `dppo.lock` (this process's
/// pid and its start time), removed when dropped. A second training into the same folder is
/// refused naming the holder; a lock whose process is gone (a killed run) is taken over.
#[derive(Debug)]
pub struct RunLock {
    path: PathBuf,
}

impl RunLock {
    /// Takes the lock of `dir`.
    pub fn acquire(dir: &Path) -> Result<Self> {
        let path = dir.join(LOCK_FILE);
        let me = holder_id(std::process::id());
        // Written whole under a name of its own, then linked to the lock's name: the link
        // fails if a lock exists, so no reader ever sees a half-written one.
        let tmp = dir.join(format!("{LOCK_FILE}.{}.tmp", std::process::id()));
        std::fs::write(&tmp, me.as_bytes())
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        let taken = Self::link(&tmp, &path, dir);
        let _ = std::fs::remove_file(&tmp);
        taken
    }

    fn link(tmp: &Path, path: &Path, dir: &Path) -> Result<Self> {
        for _ in 0..3 {
            match std::fs::hard_link(tmp, path) {
                Ok(()) => {
                    return Ok(Self {
                        path: path.to_path_buf(),
                    });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let held = std::fs::read_to_string(path).unwrap_or_default();
                    let pid = held
                        .split_whitespace()
                        .next()
                        .and_then(|p| p.parse::<u32>().ok());
                    if let Some(pid) = pid
                        && holder_id(pid) == held.trim()
                    {
                        bail!(
                            "{} is in use by another training (pid {pid}, {}); wait for it or stop \
                             it, or choose another --out",
                            dir.display(),
                            path.display()
                        );
                    }
                    // Its process is gone (or the file is torn): the lock is stale.
                    eprintln!(
                        "note: taking over the lock of a training that is gone ({}: `{}`)",
                        path.display(),
                        held.trim()
                    );
                    let _ = std::fs::remove_file(path);
                }
                Err(e) => {
                    return Err(e).with_context(|| format!("cannot create {}", path.display()));
                }
            }
        }
        bail!("cannot take {}: it keeps coming back", path.display())
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// `"PID START"`: a process id and its start time (clock ticks after boot, from
/// `/proc/PID/stat`), so that a pid the system reused after a killed run does not hold the
/// lock; `"PID ?"` where the process is gone: no `/proc` entry, or one that has exited and
/// waits to be reaped (a zombie: in a container without an init that reaps orphans, a rank
/// that `mpirun` killed stays one).
fn holder_id(pid: u32) -> String {
    let start = std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|s| {
            // The command name (field 2) may hold spaces; fields after its `)` are plain:
            // the state (field 3), …, the start time (field 22).
            let mut rest = s[s.rfind(')')? + 1..].split_whitespace();
            let state = rest.next()?;
            if state == "Z" || state == "X" {
                return None;
            }
            rest.nth(18).map(str::to_string)
        });
    format!("{pid} {}", start.as_deref().unwrap_or("?"))
}

#[cfg(test)]
mod tests {
    use super::holder_id;

    #[test]
    fn a_process_that_has_exited_holds_no_lock_even_unreaped() {
        let me = holder_id(std::process::id());
        assert!(!me.ends_with(" ?"), "{me}");
        // A child that has exited and is not waited for: a zombie, with a /proc entry.
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = child.id();
        let t0 = std::time::Instant::now();
        while !std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .unwrap()
            .contains(") Z ")
        {
            assert!(t0.elapsed().as_secs() < 10, "the child did not exit");
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        assert_eq!(holder_id(pid), format!("{pid} ?"));
        child.wait().unwrap();
        assert_eq!(holder_id(pid), format!("{pid} ?"));
    }
}

//! The run config: built-in defaults, then `--config FILE`, then `--set key=value`, in that order.
//!
//! Overrides are merged as TOML trees and the result is deserialised once with
//! `deny_unknown_fields`, so a misspelt key — in a file or in `--set` — is an error naming it.
//! A file may say `extends = "other.toml"` (a path relative to the file): the other file's
//! overrides come first and this file's are merged over them, chains included; a
//! `[[schedule]]` list replaces, never joins, the one it extends. The schedule's stages:
//! [`crate::schedule`].

use std::path::Path;

use anyhow::{Context, Result, bail};
use dppo_locomotion::EnvConfig;
use dppo_locomotion::error::one_line;
use dppo_rl::TrainConfig;
use dppo_terrain::{CurriculumConfig, TerrainConfig};
use serde::{Deserialize, Serialize};
use toml::{Table, Value};

/// What a run trains on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Task {
    /// The MuJoCo humanoid on the terrain curriculum (every section of the config).
    #[default]
    Humanoid,
    /// The built-in perceptive toy task (`dppo_rl::tasks::pit_jumper`): a point mass that jumps
    /// the pits of a noisy height scan; seconds per run. It reads `seed`, `env.num_envs`,
    /// `env.scan_noise.scale` (the student's noise), `train` and `runner`.
    PitJumper,
}

impl Task {
    /// The name in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Task::Humanoid => "humanoid",
            Task::PitJumper => "pit-jumper",
        }
    }
}

/// Everything a run is made of.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// What the run trains on; its defaults are the task's.
    pub task: Task,
    /// Seed of every random stream of the run.
    pub seed: u64,
    /// The robot's TOML (`--robot`; its `mjcf` path is relative to it), recorded in the run's
    /// `config.toml` so that a resume, an evaluation and a student of the run build the same
    /// robot; none: the built-in humanoid. A path relative to the working directory.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub robot: Option<std::path::PathBuf>,
    /// The locomotion env.
    pub env: EnvConfig,
    /// The terrain grid.
    pub terrain: TerrainConfig,
    /// The terrain curriculum.
    pub curriculum: CurriculumConfig,
    /// The learner: networks, PPO, observation normalisation, steps per env per iteration.
    /// (`train.seed` is ignored: the run's `seed` seeds the learner too.)
    pub train: TrainConfig,
    /// Length of the run, checkpoints and logs.
    pub runner: RunnerConfig,
    /// The run's stages: keys set from an iteration on ([`crate::schedule`]).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub schedule: Vec<crate::schedule::ScheduleEntry>,
}

/// How long a training run is and how often it saves.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunnerConfig {
    /// Total iterations of the run (a resumed run stops at the same total).
    pub iterations: u64,
    /// Iterations between checkpoints. Envs restart from a seed at every checkpoint boundary, so
    /// a run resumed from a checkpoint continues exactly as one that never stopped.
    pub save_interval: u64,
    /// Stop the run (without saving) after this many consecutive iterations in which every
    /// minibatch was skipped for a non-finite loss or gradient.
    pub max_skipped_iterations: u64,
    /// Iterations between evaluations on the suite (`dppo eval`'s, smaller): every terrain type
    /// at its easiest level and at two thirds of the way up, logged as `Eval/…`; 0 turns it off.
    pub eval_interval: u64,
    /// Episodes per row of those evaluations.
    pub eval_episodes: usize,
    /// The perturbation those evaluations run under (a name of `dppo eval --perturb`):
    /// `nominal` (randomisation off), or `randomised`, the run's own `[env.domain_rand]` drawn
    /// per episode — for a world whose dynamics are the point, as a student's world's are.
    pub eval_perturb: String,
}

impl Default for RunnerConfig {
    fn default() -> Self {
        Self {
            iterations: 1500,
            save_interval: 50,
            max_skipped_iterations: 3,
            eval_interval: 50,
            eval_episodes: 6,
            eval_perturb: "nominal".into(),
        }
    }
}

impl Config {
    /// The built-in defaults of `task`.
    pub fn defaults(task: Task) -> Self {
        match task {
            Task::Humanoid => Config::default(),
            Task::PitJumper => {
                let mut c = Config {
                    task,
                    train: dppo_rl::tasks::pit_jumper::teacher_config(1),
                    runner: RunnerConfig {
                        iterations: 100,
                        save_interval: 10,
                        eval_interval: 5,
                        eval_episodes: 200,
                        ..RunnerConfig::default()
                    },
                    ..Config::default()
                };
                c.env.num_envs = dppo_rl::tasks::pit_jumper::NUM_ENVS;
                c
            }
        }
    }

    /// The defaults of the task the overrides name (`task = …`, the humanoid if none),
    /// overlaid with `file` (if any) and then with each `key=value` of `sets`.
    pub fn load(file: Option<&Path>, sets: &[String]) -> Result<Self> {
        let mut over = Value::Table(Table::new());
        if let Some(path) = file {
            merge(
                &mut over,
                Value::Table(read_extending(path, &mut Vec::new())?),
            );
        }
        // The file's overrides alone, to tell a bad value of the file from one of `--set`.
        let from_file = over.clone();
        for set in sets {
            apply_set(&mut over, set)?;
        }
        let task = match over.get("task") {
            None => Task::Humanoid,
            Some(v) => v.clone().try_into().map_err(|_| {
                anyhow::anyhow!(
                    "invalid config: `task` must be \"humanoid\" or \"pit-jumper\", got {v}"
                )
            })?,
        };
        let defaults =
            Value::try_from(Config::defaults(task)).context("serialising the defaults")?;
        let mut tree = defaults.clone();
        merge(&mut tree, over);
        let origin = || {
            let file_alone_fails = || {
                let mut t = defaults.clone();
                merge(&mut t, from_file.clone());
                t.try_into::<Config>().is_err()
            };
            match file {
                Some(p) if sets.is_empty() || file_alone_fails() => p.display().to_string(),
                _ => "--set".into(),
            }
        };
        let config = Config::from_tree_naming(tree, origin)?;
        config.check_schedule()?;
        Ok(config)
    }

    /// A config from a whole tree (defaults included), validated.
    pub(crate) fn from_tree(tree: Value) -> Result<Self> {
        Self::from_tree_naming(tree, String::new)
    }

    /// [`Self::from_tree`], naming `origin()` (the file or `--set`) when the tree does not
    /// deserialise.
    fn from_tree_naming(tree: Value, origin: impl Fn() -> String) -> Result<Self> {
        if let Some(key) = first_non_finite(&tree, "") {
            bail!("invalid config: `{key}` is not a finite number (NaN and inf are refused)");
        }
        let config: Config = tree.try_into().map_err(|e: toml::de::Error| {
            let origin = origin();
            let msg = one_line(&e.to_string());
            if origin.is_empty() {
                anyhow::anyhow!("invalid config: {msg}")
            } else {
                anyhow::anyhow!("invalid config ({origin}): {msg}")
            }
        })?;
        config.validate()?;
        Ok(config)
    }

    /// Checks every section's values and their consistency.
    fn validate(&self) -> Result<()> {
        self.env
            .validate()
            .map_err(|e| anyhow::anyhow!("invalid config: {e}"))?;
        self.train
            .validate()
            .map_err(|e| anyhow::anyhow!("invalid config: train: {e}"))?;
        if self.runner.save_interval == 0 || self.runner.max_skipped_iterations == 0 {
            bail!(
                "invalid config: runner.save_interval and runner.max_skipped_iterations must be ≥ 1"
            );
        }
        dppo_locomotion::perturbation::Perturbation::parse(&self.runner.eval_perturb)
            .map_err(|e| anyhow::anyhow!("invalid config: runner.eval_perturb: {e}"))?;
        self.terrain
            .validate()
            .map_err(|e| anyhow::anyhow!("invalid config: terrain: {e}"))?;
        self.curriculum
            .validate(&self.terrain)
            .map_err(|e| anyhow::anyhow!("invalid config: curriculum: {e}"))?;
        Ok(())
    }

    /// Every checkpoint restarts every env from a seed (that is what makes `--resume` exact:
    /// a checkpoint holds no env state), so checkpoints closer together than an episode would
    /// cut every episode there: no robot would live long enough to be pushed, to climb the far
    /// end of its tile or to be promoted by the curriculum. Refused before a training starts or
    /// goes on (every stage of the schedule), naming the interval needed, unless the run ends
    /// by its first checkpoint; a config that only evaluates or plays a policy is not held to it.
    pub(crate) fn check_restart_period(&self) -> Result<()> {
        self.stage_restart_period()?;
        for e in &self.schedule {
            self.stage_at(e.at)?.stage_restart_period()?;
        }
        Ok(())
    }

    /// [`Self::check_restart_period`] for this stage's keys alone.
    fn stage_restart_period(&self) -> Result<()> {
        let (episode, what) = match self.task {
            Task::Humanoid => (
                self.env.max_episode_steps(),
                format!("env.episode_length_s = {} s", self.env.episode_length_s),
            ),
            Task::PitJumper => (
                dppo_rl::tasks::pit_jumper::EPISODE_STEPS,
                "the pit-jumper's".to_string(),
            ),
        };
        let steps = self.train.num_steps_per_env.max(1);
        let between = self.runner.save_interval as usize * steps;
        // A run that ends by its first checkpoint restarts nothing on the way.
        let restarts = self.runner.iterations > self.runner.save_interval;
        if restarts && between < episode {
            bail!(
                "invalid config: runner.save_interval = {} checkpoints every {between} env steps, \
                 fewer than an episode ({what}: {episode} steps), and every checkpoint restarts \
                 the envs, so every episode would be cut there; set runner.save_interval ≥ {}",
                self.runner.save_interval,
                episode.div_ceil(steps)
            );
        }
        Ok(())
    }

    /// Parses a whole config (a run folder's `config.toml`); unknown keys are errors.
    pub fn from_toml_str(text: &str) -> Result<Self> {
        toml::from_str(text).map_err(|e| anyhow::anyhow!("{}", one_line(&e.to_string())))
    }

    /// The config as TOML (what `dppo config show` prints).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("configs serialise")
    }
}

/// The overrides of the config file `path`: its table merged over those of the file its
/// `extends` names (relative to `path`'s folder), recursively. `chain` holds the files that
/// extend this one, to name a cycle.
fn read_extending(path: &Path, chain: &mut Vec<std::path::PathBuf>) -> Result<Table> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read config {}", path.display()))?;
    let mut table: Table = text.parse().map_err(|e: toml::de::Error| {
        anyhow::anyhow!("{}: {}", path.display(), one_line(&e.to_string()))
    })?;
    let Some(parent) = table.remove("extends") else {
        return Ok(table);
    };
    let Value::String(parent) = parent else {
        bail!(
            "{}: `extends` must be a file name in quotes, got {parent}",
            path.display()
        );
    };
    let here = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
    chain.push(here);
    let parent_path = path.parent().unwrap_or(Path::new("")).join(&parent);
    let canonical = std::fs::canonicalize(&parent_path).unwrap_or_else(|_| parent_path.clone());
    if chain.contains(&canonical) {
        let names: Vec<String> = chain
            .iter()
            .chain(std::iter::once(&canonical))
            .map(|p| p.display().to_string())
            .collect();
        bail!("extends: a cycle: {}", names.join(" → "));
    }
    if !parent_path.is_file() {
        bail!(
            "{}: extends = {parent:?}: no such file {}",
            path.display(),
            parent_path.display()
        );
    }
    let mut base = Value::Table(read_extending(&parent_path, chain)?);
    chain.pop();
    // A schedule replaces the one it extends: entries from two files would interleave unseen.
    if table.contains_key("schedule")
        && let Value::Table(b) = &mut base
    {
        b.remove("schedule");
    }
    merge(&mut base, Value::Table(table));
    match base {
        Value::Table(t) => Ok(t),
        _ => unreachable!("merged tables stay tables"),
    }
}

/// Merges `over` into `base`: tables key by key, anything else replaced.
pub(crate) fn merge(base: &mut Value, over: Value) {
    match (base, over) {
        (Value::Table(b), Value::Table(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}

/// The dotted key of the first NaN or infinite float in `v` (arrays index as `key[i]`).
fn first_non_finite(v: &Value, key: &str) -> Option<String> {
    match v {
        Value::Float(x) if !x.is_finite() => Some(key.to_string()),
        Value::Table(t) => t.iter().find_map(|(k, v)| {
            let key = if key.is_empty() {
                k.clone()
            } else {
                format!("{key}.{k}")
            };
            first_non_finite(v, &key)
        }),
        Value::Array(a) => a
            .iter()
            .enumerate()
            .find_map(|(i, v)| first_non_finite(v, &format!("{key}[{i}]"))),
        _ => None,
    }
}

/// `a.b.c=value`: the value is read as TOML (numbers, booleans, arrays, strings in quotes),
/// and as a bare string if it does not parse.
fn apply_set(tree: &mut Value, set: &str) -> Result<()> {
    let Some((key, raw)) = set.split_once('=') else {
        bail!("--set {set:?}: expected key=value");
    };
    let key = key.trim();
    if key.is_empty() || key.split('.').any(str::is_empty) {
        bail!("--set {set:?}: malformed key");
    }
    let value = match format!("v = {raw}").parse::<Table>() {
        Ok(mut t) => t.remove("v").expect("just parsed"),
        Err(_) => Value::String(raw.trim().to_string()),
    };
    let mut node = tree;
    let parts: Vec<&str> = key.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        let Value::Table(t) = node else {
            bail!("--set {key}: `{}` is not a section", parts[..i].join("."));
        };
        if i + 1 == parts.len() {
            t.insert(part.to_string(), value);
            return Ok(());
        }
        node = t
            .entry(part.to_string())
            .or_insert_with(|| Value::Table(Table::new()));
    }
    unreachable!("the key has at least one part")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The stage configs of `configs/` and the run configs of the shipped checkpoints are what
    /// the docs tell users to pass: each must load as `--config` (or as a run folder's config).
    #[test]
    fn every_shipped_config_loads() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let mut stage_configs = 0;
        for entry in std::fs::read_dir(root.join("configs")).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                Config::load(Some(&path), &[]).unwrap_or_else(|e| panic!("{e:#}"));
                stage_configs += 1;
            }
        }
        assert!(stage_configs >= 5, "{stage_configs} configs");
        for name in ["teacher", "student"] {
            let path = root.join("recipes").join(format!("{name}.toml"));
            Config::load(Some(&path), &[]).unwrap_or_else(|e| panic!("{e:#}"));
        }
        for name in ["teacher", "student", "teacher-robust"] {
            let path = root.join("checkpoints").join(name).join("config.toml");
            let text = std::fs::read_to_string(&path).unwrap();
            Config::from_toml_str(&text).unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
        }
    }

    /// `recipes/teacher.toml` is the built-in teacher's recipe: each of its stages is the
    /// stage config the staged commands of docs/TRAINING.md ran, and its last stage is the
    /// built-in teacher's own config (but for the seed, which the command line gives).
    #[test]
    fn the_teacher_recipe_s_stages_are_the_built_in_teacher_s_configs() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let recipe = Config::load(Some(&root.join("recipes/teacher.toml")), &[]).unwrap();
        let comparable = |mut c: Config| {
            c.runner.iterations = recipe.runner.iterations;
            c.schedule.clear();
            c
        };
        for (at, file) in [
            (0, "teacher_flat.toml"),
            (300, "teacher_flat_tracking.toml"),
            (600, "teacher_terrain_recipe.toml"),
        ] {
            let stage = Config::load(Some(&root.join("configs").join(file)), &[]).unwrap();
            assert!(
                recipe.stage_at(at).unwrap() == comparable(stage),
                "the recipe at {at} is not {file}"
            );
        }
        let text = std::fs::read_to_string(root.join("checkpoints/teacher/config.toml")).unwrap();
        let mut teacher = Config::from_toml_str(&text).unwrap();
        teacher.seed = recipe.seed;
        teacher.train.seed = recipe.train.seed;
        assert!(recipe.stage_at(4350).unwrap() == comparable(teacher));
        assert_eq!(
            recipe.stage_at(4349).unwrap().env.rewards.tracking_weights,
            [1.0, 0.5, 0.5]
        );
    }

    #[test]
    fn checkpoints_closer_than_an_episode_are_refused_for_training() {
        let load = |sets: &[&str]| {
            let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
            Config::load(None, &sets).unwrap()
        };
        // It loads (to evaluate or play with), but does not train: 10 × 24 steps < 1000.
        let c = load(&["runner.save_interval=10"]);
        let err = c.check_restart_period().unwrap_err().to_string();
        assert!(
            err.contains("runner.save_interval = 10 checkpoints every 240 env steps")
                && err.contains("20 s: 1000 steps")
                && err.ends_with("set runner.save_interval ≥ 42"),
            "{err}"
        );
        load(&["runner.save_interval=42"])
            .check_restart_period()
            .unwrap();
        // Episodes as long as the period between checkpoints, or a run that ends by the first.
        load(&["runner.save_interval=10", "env.episode_length_s=4.8"])
            .check_restart_period()
            .unwrap();
        load(&["runner.save_interval=10", "runner.iterations=10"])
            .check_restart_period()
            .unwrap();
        // Fewer steps per iteration count too.
        let c = load(&["train.num_steps_per_env=8"]);
        assert!(c.check_restart_period().is_err());
        // So does a later stage that lengthens the episodes.
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.toml");
        std::fs::write(
            &p,
            "[env]\nepisode_length_s = 4.8\n[runner]\nsave_interval = 10\n\
             [[schedule]]\nat = 20\nset.env.episode_length_s = 20.0\n",
        )
        .unwrap();
        let c = Config::load(Some(&p), &[]).unwrap();
        let err = c.check_restart_period().unwrap_err().to_string();
        assert!(err.contains("20 s"), "{err}");
        // The pit-jumper's 160-step episodes against its 10 × 32 steps.
        Config::defaults(Task::PitJumper)
            .check_restart_period()
            .unwrap();
    }

    #[test]
    fn defaults_load_and_show_round_trips() {
        let c = Config::load(None, &[]).unwrap();
        let back: Config = toml::from_str(&c.to_toml()).unwrap();
        assert_eq!(c, back);
    }

    #[test]
    fn set_overrides_nested_values() {
        let c = Config::load(
            None,
            &[
                "env.num_envs=7".into(),
                "env.commands.lin_vel_x=[0.0, 0.5]".into(),
                "seed=3".into(),
            ],
        )
        .unwrap();
        assert_eq!(c.env.num_envs, 7);
        assert_eq!(c.env.commands.lin_vel_x, [0.0, 0.5]);
        assert_eq!(c.seed, 3);
    }

    #[test]
    fn unknown_keys_are_named() {
        let err = Config::load(None, &["env.num_env=7".into()])
            .unwrap_err()
            .to_string();
        assert!(err.contains("num_env"), "{err}");
        let err = Config::load(None, &["env.num_envs=lots".into()])
            .unwrap_err()
            .to_string();
        assert!(err.contains("num_envs"), "{err}");
    }

    #[test]
    fn file_overrides_and_errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.toml");
        std::fs::write(&p, "seed = 9\n[env]\ndecimation = 2\n").unwrap();
        let c = Config::load(Some(&p), &["env.decimation=3".into()]).unwrap();
        assert_eq!((c.seed, c.env.decimation), (9, 3));
        std::fs::write(&p, "[env]\ndecimaton = 2\n").unwrap();
        let err = Config::load(Some(&p), &[]).unwrap_err().to_string();
        assert!(err.contains("decimaton") && err.contains("c.toml"), "{err}");
        // A bad `--set` beside a good file names `--set`; a bad file beside a good `--set`, the file.
        std::fs::write(&p, "[env]\ndecimation = 2\n").unwrap();
        let err = Config::load(Some(&p), &["env.num_envs=-3".into()])
            .unwrap_err()
            .to_string();
        assert!(err.contains("(--set)") && err.contains("num_envs"), "{err}");
        std::fs::write(&p, "[env]\nnum_envs = -3\n").unwrap();
        let err = Config::load(Some(&p), &["env.decimation=3".into()])
            .unwrap_err()
            .to_string();
        assert!(err.contains("c.toml") && err.contains("num_envs"), "{err}");
        std::fs::write(&p, "[env\n").unwrap();
        assert!(
            Config::load(Some(&p), &[])
                .unwrap_err()
                .to_string()
                .contains("c.toml")
        );
    }

    #[test]
    fn non_finite_numbers_are_refused_by_key() {
        for (set, key) in [
            ("env.rewards.termination=nan", "env.rewards.termination"),
            (
                "env.rewards.orientation.weight=inf",
                "env.rewards.orientation.weight",
            ),
            (
                "env.commands.lin_vel_x=[0.0, -inf]",
                "env.commands.lin_vel_x[1]",
            ),
            ("train.ppo.learning_rate=nan", "train.ppo.learning_rate"),
        ] {
            let err = Config::load(None, &[set.into()]).unwrap_err().to_string();
            assert!(
                err.contains(&format!("`{key}`")) && err.contains("finite"),
                "{err}"
            );
        }
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.toml");
        std::fs::write(&p, "[env.rewards]\ncollision = { weight = nan }\n").unwrap();
        let err = Config::load(Some(&p), &[]).unwrap_err().to_string();
        assert!(err.contains("env.rewards.collision.weight"), "{err}");
    }

    #[test]
    fn a_file_extends_another_and_cycles_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let base = dir.path().join("base.toml");
        let sub = dir.path().join("sub");
        std::fs::create_dir(&sub).unwrap();
        let child = sub.join("child.toml");
        std::fs::write(
            &base,
            "seed = 4\n[env]\ndecimation = 2\n[[schedule]]\nat = 50\nset.seed = 1\n",
        )
        .unwrap();
        // The child's path is relative to its own folder; its keys win; its schedule (none
        // here) would replace the base's — but it has none, so the base's stays.
        std::fs::write(
            &child,
            "extends = \"../base.toml\"\n[env]\ndecimation = 3\n",
        )
        .unwrap();
        let err = Config::load(Some(&child), &[]).unwrap_err().to_string();
        assert!(err.contains("`seed` cannot change"), "{err}");
        std::fs::write(
            &base,
            "seed = 4\n[env]\ndecimation = 2\nnum_envs = 9\n\
             [[schedule]]\nat = 50\nset.train.ppo.entropy_coef = 0.0\n",
        )
        .unwrap();
        let c = Config::load(Some(&child), &[]).unwrap();
        assert_eq!((c.seed, c.env.decimation, c.env.num_envs), (4, 3, 9));
        assert_eq!(c.schedule.len(), 1);
        std::fs::write(
            &child,
            "extends = \"../base.toml\"\n[[schedule]]\nat = 100\nset.train.ppo.entropy_coef = 0.01\n",
        )
        .unwrap();
        let c = Config::load(Some(&child), &[]).unwrap();
        assert_eq!(c.schedule.len(), 1);
        assert_eq!(c.schedule[0].at, 100);
        std::fs::write(&base, "extends = \"sub/child.toml\"\n").unwrap();
        let err = Config::load(Some(&child), &[]).unwrap_err().to_string();
        assert!(err.contains("cycle") && err.contains("child.toml"), "{err}");
        std::fs::write(&child, "extends = \"missing.toml\"\n").unwrap();
        let err = Config::load(Some(&child), &[]).unwrap_err().to_string();
        assert!(
            err.contains("missing.toml") && err.contains("no such file"),
            "{err}"
        );
        std::fs::write(&child, "extends = 3\n").unwrap();
        let err = Config::load(Some(&child), &[]).unwrap_err().to_string();
        assert!(err.contains("`extends`"), "{err}");
    }

    #[test]
    fn invalid_values_are_named() {
        let err = Config::load(None, &["env.sim_dt=-1.0".into()])
            .unwrap_err()
            .to_string();
        assert!(err.contains("env.sim_dt"), "{err}");
    }
}

//! A run's stages: `[[schedule]]` entries of its config that set keys from an iteration on.
//!
//! ```toml
//! [[schedule]]
//! at = 4350                                          # once 4350 iterations are done
//! set.env.rewards.tracking_weights = [1.0, 0.5, 1.0] # any key `--set` takes
//! ```
//!
//! The config of the iterations after `it` is the run's config with every entry whose `at ≤ it`
//! applied in order ([`Config::stage_at`]). A stage begins at a checkpoint (`at` is a multiple
//! of `runner.save_interval`), where the envs restart from a seed anyway: there the env is built
//! anew from the stage's config and the learner goes on with the stage's `train` — what
//! `--resume` from that checkpoint does — so a run resumed anywhere, across a boundary or not,
//! ends bit-identical to one that ran straight through. A stage that turns
//! `env.gait.phase_rate_action` on adds that action to the policy
//! ([`dppo_rl::checkpoint::LearnerState::with_added_actions`]); one that changes `[terrain]`
//! starts a fresh curriculum (its levels mean nothing on other tiles); any other change keeps
//! the curriculum's levels under the stage's rule.

use anyhow::{Result, anyhow, bail};
use serde::{Deserialize, Serialize};
use toml::{Table, Value};

use crate::config::{Config, merge};

/// One stage: from `at` on, `set`'s keys take these values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduleEntry {
    /// The stage begins once this many iterations are done (a multiple of
    /// `runner.save_interval`: a stage begins where a checkpoint is).
    pub at: u64,
    /// Keys to set, nested as in a config file (`set.env.rewards.collision.weight = -5.0`) or
    /// as quoted dotted keys (`set = { "train.ppo.entropy_coef" = 0.0 }`).
    #[serde(default)]
    pub set: Table,
}

/// Keys a stage may not set, with what they fix: the run's identity, shape and networks.
const FROZEN: &[(&str, &str)] = &[
    ("task", "the task"),
    ("seed", "the run's seed"),
    ("robot", "the robot"),
    ("env.num_envs", "the env count"),
    ("env.sim_dt", "the physics step"),
    ("env.decimation", "the policy step"),
    ("env.scan", "the observation layout"),
    ("train.seed", "the run's seed"),
    ("train.policy", "the networks"),
    ("train.normalizer", "the observation statistics"),
    ("train.student", "the student's method and teacher"),
    ("runner.iterations", "the run's length"),
    ("runner.save_interval", "where stages begin"),
    ("schedule", "the schedule"),
    ("extends", "the file the config extends"),
];

impl ScheduleEntry {
    /// `set` with dotted keys split into nested tables.
    pub fn nested(&self) -> Table {
        let mut out = Value::Table(Table::new());
        for (key, value) in &self.set {
            let nested = key.rsplit('.').fold(value.clone(), |inner, part| {
                let mut t = Table::new();
                t.insert(part.to_string(), inner);
                Value::Table(t)
            });
            merge(&mut out, nested);
        }
        match out {
            Value::Table(t) => t,
            _ => unreachable!("built as a table"),
        }
    }

    /// Every key this entry sets, dotted (`env.rewards.collision.weight`).
    pub fn keys(&self) -> Vec<String> {
        self.leaves().into_iter().map(|(k, _)| k).collect()
    }

    /// `key = value, …` of every key set, for the log line at the stage's start.
    pub fn describe(&self) -> String {
        let parts: Vec<String> = self
            .leaves()
            .into_iter()
            .map(|(k, v)| format!("{k} = {v}"))
            .collect();
        parts.join(", ")
    }

    /// Every value this entry sets, with its dotted key, in the table's order.
    fn leaves(&self) -> Vec<(String, Value)> {
        fn walk(t: &Table, prefix: &str, out: &mut Vec<(String, Value)>) {
            for (k, v) in t {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                match v {
                    Value::Table(inner) if !inner.is_empty() => walk(inner, &key, out),
                    v => out.push((key, v.clone())),
                }
            }
        }
        let mut out = Vec::new();
        walk(&self.nested(), "", &mut out);
        out
    }
}

impl Config {
    /// The config of the iterations after the first `it`: this one with every schedule entry
    /// whose `at ≤ it` applied in order, validated; it has no schedule of its own.
    pub fn stage_at(&self, it: u64) -> Result<Config> {
        let base = Config {
            schedule: Vec::new(),
            ..self.clone()
        };
        if self.schedule.iter().all(|e| e.at > it) {
            return Ok(base);
        }
        let mut tree = Value::try_from(base).map_err(|e| anyhow!("serialising the config: {e}"))?;
        for e in self.schedule.iter().filter(|e| e.at <= it) {
            merge(&mut tree, Value::Table(e.nested()));
        }
        Config::from_tree(tree)
    }

    /// Index of the stage the iterations after the first `it` are in: 0 before the first
    /// entry, `k` from the `k`-th entry's `at` on.
    pub fn stage_index(&self, it: u64) -> usize {
        self.schedule.iter().filter(|e| e.at <= it).count()
    }

    /// The entry whose stage begins once `it` iterations are done, with its index (from 1).
    pub fn stage_starting_at(&self, it: u64) -> Option<(usize, &ScheduleEntry)> {
        self.schedule
            .iter()
            .enumerate()
            .find(|(_, e)| e.at == it)
            .map(|(i, e)| (i + 1, e))
    }

    /// Whether the curriculum's levels go on into the stage beginning at `it`: they do unless
    /// that stage changes the terrain grid.
    pub fn keeps_curriculum_at(&self, it: u64) -> Result<bool> {
        if self.stage_starting_at(it).is_none() || it == 0 {
            return Ok(true);
        }
        Ok(self.stage_at(it - 1)?.terrain == self.stage_at(it)?.terrain)
    }

    /// Checks the schedule: entries in increasing `at`, each at a checkpoint, none setting a
    /// frozen key, and every stage's config valid. Errors name the entry and the key.
    pub(crate) fn check_schedule(&self) -> Result<()> {
        let every = self.runner.save_interval;
        let mut last = None;
        for (i, e) in self.schedule.iter().enumerate() {
            let name = format!("schedule[{i}] (at = {})", e.at);
            if e.at == 0 {
                bail!("invalid config: {name}: `at` must be ≥ 1 (the run's own config is stage 0)");
            }
            if last.is_some_and(|l| e.at <= l) {
                bail!("invalid config: {name}: entries must come in increasing `at`");
            }
            last = Some(e.at);
            if !e.at.is_multiple_of(every) {
                bail!(
                    "invalid config: {name}: `at` is not a multiple of runner.save_interval ({every}): a stage begins where a checkpoint is"
                );
            }
            if e.set.is_empty() {
                bail!("invalid config: {name}: `set` names no key");
            }
            for key in e.keys() {
                if let Some((frozen, what)) = FROZEN
                    .iter()
                    .find(|(f, _)| key == *f || key.starts_with(&format!("{f}.")))
                {
                    bail!(
                        "invalid config: {name}: `{key}` cannot change in a run (`{frozen}` fixes {what})"
                    );
                }
            }
            self.stage_at(e.at)
                .map_err(|err| anyhow!("{name}: {err:#}"))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with_schedule(text: &str) -> Result<Config> {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.toml");
        std::fs::write(&p, text).unwrap();
        Config::load(Some(&p), &[])
    }

    #[test]
    fn stages_apply_their_keys_from_their_iteration_on() {
        let c = with_schedule(
            "[env.rewards]\ntracking_weights = [1.0, 0.5, 0.5]\n\
             [[schedule]]\nat = 100\nset.env.rewards.tracking_weights = [1.0, 0.5, 1.0]\n\
             set.train.ppo.entropy_coef = 0.0\n\
             [[schedule]]\nat = 200\nset = { \"env.domain_rand.push_vel_xy\" = 0.5 }\n",
        )
        .unwrap();
        assert_eq!(c.schedule.len(), 2);
        let s0 = c.stage_at(99).unwrap();
        assert_eq!(s0.env.rewards.tracking_weights, [1.0, 0.5, 0.5]);
        assert!(s0.schedule.is_empty());
        let s1 = c.stage_at(100).unwrap();
        assert_eq!(s1.env.rewards.tracking_weights, [1.0, 0.5, 1.0]);
        assert_eq!(s1.train.ppo.entropy_coef, 0.0);
        assert_eq!(
            s1.env.domain_rand.push_vel_xy,
            c.env.domain_rand.push_vel_xy
        );
        let s2 = c.stage_at(5000).unwrap();
        assert_eq!(s2.env.domain_rand.push_vel_xy, 0.5);
        assert_eq!(s2.env.rewards.tracking_weights, [1.0, 0.5, 1.0]);
        assert_eq!(
            (c.stage_index(99), c.stage_index(100), c.stage_index(250)),
            (0, 1, 2)
        );
        assert_eq!(c.stage_starting_at(200).map(|(i, _)| i), Some(2));
        assert!(c.stage_starting_at(150).is_none());
        assert_eq!(
            c.schedule[1].describe(),
            "env.domain_rand.push_vel_xy = 0.5"
        );
        // The whole schedule is saved with the run and read back.
        let back = Config::from_toml_str(&c.to_toml()).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn a_terrain_change_starts_a_fresh_curriculum() {
        let c = with_schedule(
            "[[schedule]]\nat = 50\nset.curriculum.max_init_level = 2\n\
             [[schedule]]\nat = 100\nset.terrain.types = [\"flat\", \"stairs_up\"]\n",
        )
        .unwrap();
        assert!(c.keeps_curriculum_at(50).unwrap());
        assert!(!c.keeps_curriculum_at(100).unwrap());
        assert!(c.keeps_curriculum_at(150).unwrap());
    }

    #[test]
    fn bad_schedules_are_named() {
        for (text, expect) in [
            (
                "[[schedule]]\nat = 75\nset.seed = 2\n",
                "multiple of runner.save_interval",
            ),
            (
                "[[schedule]]\nat = 100\nset.seed = 2\n",
                "`seed` cannot change",
            ),
            (
                "[[schedule]]\nat = 100\nset.train.policy.actor_hidden = [8]\n",
                "`train.policy.actor_hidden` cannot change",
            ),
            (
                "[[schedule]]\nat = 100\nset.env.num_envs = 8\n",
                "`env.num_envs` cannot change",
            ),
            (
                "[[schedule]]\nat = 100\nset.env.rewards.colision = 1.0\n",
                "schedule[0] (at = 100)",
            ),
            ("[[schedule]]\nat = 100\nset.env.sim_dtt = 1.0\n", "sim_dtt"),
            (
                "[[schedule]]\nat = 100\nset.env.domain_rand.friction = [1.0, -1.0]\n",
                "schedule[0] (at = 100)",
            ),
            (
                "[[schedule]]\nat = 200\nset.train.ppo.entropy_coef = 0.0\n\
                 [[schedule]]\nat = 100\nset.train.ppo.entropy_coef = 0.1\n",
                "increasing `at`",
            ),
            ("[[schedule]]\nat = 100\n", "names no key"),
            ("[[schedule]]\nat = 100\nsett.x = 1\n", "sett"),
            ("[[schedule]]\nset.train.ppo.entropy_coef = 0.0\n", "at"),
        ] {
            let err = format!("{:#}", with_schedule(text).unwrap_err());
            assert!(err.contains(expect), "{text}: {err}");
            assert!(!err.contains('\n'), "one line: {err}");
        }
    }
}

//! The terrain curriculum: which tile each env's robot starts on (legged_gym's
//! `_update_terrain_curriculum`).
//!
//! Each env keeps its column (terrain type) for the whole run and moves between levels
//! (difficulty) at every reset: up after walking far enough, down after falling well short of
//! its command. A robot that passes the top level goes to a random level, so the hardest tiles
//! do not fill up with robots that have solved them.
//!
//! Random draws come from a per-env ChaCha8 stream, each draw at its own fixed position in it, so
//! the outcome does not depend on the order envs are updated in, and the whole state (levels,
//! columns, draw counters) serialises to resume a run exactly.

use std::collections::BTreeMap;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::de::IntoDeserializer;
use serde::{Deserialize, Serialize};

use crate::config::{TerrainConfig, TerrainType};
use crate::error::{Result, invalid};

/// Each draw starts 2^this words into the env's stream after the last: far more than one uses.
const WORDS_PER_DRAW_LOG2: u32 = 32;

/// When robots move between levels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CurriculumConfig {
    /// Move robots between levels; when false every env keeps its initial level.
    pub enabled: bool,
    /// Initial levels are drawn uniformly from `0..=max_init_level`.
    pub max_init_level: usize,
    /// Promote when the distance walked in an episode exceeds `promote_fraction · tile_length`
    /// (legged_gym: half the tile, i.e. walking out of it).
    pub promote_fraction: f64,
    /// Demote when the distance walked is below `demote_fraction` times the commanded distance
    /// (command speed × episode length) and the robot was not promoted.
    pub demote_fraction: f64,
    /// Promotion distance (m) of some terrain types, in place of `promote_fraction ·
    /// tile_length`: e.g. `{ gap = 1.8 }` promotes a robot on a gap tile once it has crossed
    /// the first ditch (at `terrain.ring_offset`), so that with several ditches per tile
    /// (`terrain.gap_count`) the level follows the crossing of one ditch, not of all of them.
    pub promote_distance: BTreeMap<String, f64>,
}

impl Default for CurriculumConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            max_init_level: 4,
            promote_fraction: 0.5,
            demote_fraction: 0.5,
            promote_distance: BTreeMap::new(),
        }
    }
}

impl CurriculumConfig {
    /// Checks the config against the terrain it will run on; the error names the bad field.
    pub fn validate(&self, terrain: &TerrainConfig) -> Result<()> {
        if self.max_init_level >= terrain.num_levels {
            return Err(invalid(
                "max_init_level",
                format!(
                    "= {} must be below num_levels ({})",
                    self.max_init_level, terrain.num_levels
                ),
            ));
        }
        for (field, value) in [
            ("promote_fraction", self.promote_fraction),
            ("demote_fraction", self.demote_fraction),
        ] {
            if !(value >= 0.0 && value.is_finite()) {
                return Err(invalid(
                    field,
                    format!("= {value} must be a non-negative number"),
                ));
            }
        }
        for (name, &d) in &self.promote_distance {
            let known = parse_type(name).is_some_and(|t| terrain.types.contains(&t));
            if !known {
                return Err(invalid(
                    "promote_distance",
                    format!("`{name}` is not one of this terrain's types"),
                ));
            }
            if !(d >= 0.0 && d.is_finite()) {
                return Err(invalid(
                    "promote_distance",
                    format!("{name} = {d} must be a non-negative number"),
                ));
            }
        }
        Ok(())
    }

    /// Promotion distance (m) of each column of `terrain`.
    fn promote_by_column(&self, terrain: &TerrainConfig) -> Vec<f64> {
        let default = self.promote_fraction * terrain.tile_length;
        (0..terrain.num_columns())
            .map(|c| {
                let t = terrain.column_type(c);
                self.promote_distance
                    .iter()
                    .find(|(name, _)| parse_type(name) == Some(t))
                    .map_or(default, |(_, &d)| d)
            })
            .collect()
    }
}

/// The terrain type a config names (`"gap"`, `"stairs_up"`, …).
fn parse_type(name: &str) -> Option<TerrainType> {
    let de: serde::de::value::StrDeserializer<'_, serde::de::value::Error> =
        name.into_deserializer();
    TerrainType::deserialize(de).ok()
}

/// Per-env tile assignment and its update rule.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Curriculum {
    enabled: bool,
    num_levels: usize,
    promote_distance: f64,
    demote_fraction: f64,
    seed: u64,
    /// Promotion distance per column (`promote_distance` when empty: a state saved before it).
    #[serde(default)]
    promote_by_column: Vec<f64>,
    levels: Vec<usize>,
    columns: Vec<usize>,
    /// Random draws made so far, per env: the position of the next one in the env's stream.
    draws: Vec<u64>,
}

impl Curriculum {
    /// Assigns `num_envs` envs to tiles: env `e` gets column `e · num_columns / num_envs`, so
    /// types are spread evenly, and a level drawn uniformly from `0..=max_init_level`.
    pub fn new(
        config: &CurriculumConfig,
        terrain: &TerrainConfig,
        num_envs: usize,
        seed: u64,
    ) -> Result<Self> {
        terrain.validate()?;
        config.validate(terrain)?;
        let num_columns = terrain.num_columns();
        let mut curriculum = Self {
            enabled: config.enabled,
            num_levels: terrain.num_levels,
            promote_distance: config.promote_fraction * terrain.tile_length,
            demote_fraction: config.demote_fraction,
            seed,
            promote_by_column: config.promote_by_column(terrain),
            levels: vec![0; num_envs],
            columns: (0..num_envs)
                .map(|env| env * num_columns / num_envs)
                .collect(),
            draws: vec![0; num_envs],
        };
        for env in 0..num_envs {
            curriculum.levels[env] = curriculum.draw(env, config.max_init_level + 1);
        }
        Ok(curriculum)
    }

    /// Pins env `e` to `tiles[e] = (level, column)` for good (no promotion, no demotion): the
    /// tiles of an evaluation suite.
    pub fn fixed(terrain: &TerrainConfig, tiles: &[(usize, usize)]) -> Result<Self> {
        terrain.validate()?;
        if let Some(&(level, column)) = tiles
            .iter()
            .find(|(l, c)| *l >= terrain.num_levels || *c >= terrain.num_columns())
        {
            return Err(invalid(
                "tiles",
                format!(
                    "({level}, {column}) is outside the {} × {} grid",
                    terrain.num_levels,
                    terrain.num_columns()
                ),
            ));
        }
        Ok(Self {
            enabled: false,
            num_levels: terrain.num_levels,
            promote_distance: 0.0,
            demote_fraction: 0.0,
            seed: 0,
            promote_by_column: Vec::new(),
            levels: tiles.iter().map(|t| t.0).collect(),
            columns: tiles.iter().map(|t| t.1).collect(),
            draws: vec![0; tiles.len()],
        })
    }

    /// Takes the promotion and demotion rule (and `enabled`) from `config`, keeping every env's
    /// tile and random stream: what a resumed run does, so that a rule changed in the run's
    /// config applies from the resume on (an unchanged one changes nothing).
    pub fn set_rule(&mut self, config: &CurriculumConfig, terrain: &TerrainConfig) -> Result<()> {
        terrain.validate()?;
        config.validate(terrain)?;
        if terrain.num_levels != self.num_levels {
            return Err(invalid(
                "num_levels",
                format!(
                    "= {} but the saved curriculum has {} levels",
                    terrain.num_levels, self.num_levels
                ),
            ));
        }
        if let Some(&c) = self.columns.iter().max()
            && c >= terrain.num_columns()
        {
            return Err(invalid(
                "types",
                format!(
                    "{} columns, but the saved curriculum uses column {c}",
                    terrain.num_columns()
                ),
            ));
        }
        self.enabled = config.enabled;
        self.promote_distance = config.promote_fraction * terrain.tile_length;
        self.demote_fraction = config.demote_fraction;
        self.promote_by_column = config.promote_by_column(terrain);
        Ok(())
    }

    /// Updates env `env`'s level at the end of its episode and returns the new level.
    ///
    /// `distance_walked` is how far the robot got from its spawn point (m); `commanded_distance`
    /// is how far its commands asked it to go (m). Up one level past the promotion distance
    /// (to a random level when already on the top one), else down one (not below 0) when short
    /// of `demote_fraction · commanded_distance`.
    ///
    /// # Panics
    /// If `env >= num_envs()`.
    pub fn update(&mut self, env: usize, distance_walked: f64, commanded_distance: f64) -> usize {
        if self.enabled {
            let level = self.levels[env];
            let promote = self
                .promote_by_column
                .get(self.columns[env])
                .copied()
                .unwrap_or(self.promote_distance);
            self.levels[env] = if distance_walked > promote {
                if level + 1 < self.num_levels {
                    level + 1
                } else {
                    self.draw(env, self.num_levels)
                }
            } else if distance_walked < self.demote_fraction * commanded_distance {
                level.saturating_sub(1)
            } else {
                level
            };
        }
        self.levels[env]
    }

    /// Number of envs.
    pub fn num_envs(&self) -> usize {
        self.levels.len()
    }

    /// Current level of each env.
    pub fn levels(&self) -> &[usize] {
        &self.levels
    }

    /// Column (terrain type) of each env.
    pub fn columns(&self) -> &[usize] {
        &self.columns
    }

    /// The tile `(level, column)` env `env` spawns on.
    ///
    /// # Panics
    /// If `env >= num_envs()`.
    pub fn tile(&self, env: usize) -> (usize, usize) {
        (self.levels[env], self.columns[env])
    }

    /// Mean level over all envs (0 when there are none): the curriculum's progress.
    pub fn mean_level(&self) -> f64 {
        if self.levels.is_empty() {
            return 0.0;
        }
        self.levels.iter().sum::<usize>() as f64 / self.levels.len() as f64
    }

    /// Env `env`'s next uniform draw from `0..n`.
    fn draw(&mut self, env: usize, n: usize) -> usize {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(env as u64);
        rng.set_word_pos(u128::from(self.draws[env]) << WORDS_PER_DRAW_LOG2);
        self.draws[env] += 1;
        rng.random_range(0..n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_tiles_never_move() {
        let terrain = TerrainConfig::default();
        let mut c = Curriculum::fixed(&terrain, &[(3, 4), (9, 0)]).unwrap();
        assert_eq!(c.update(0, 100.0, 1.0), 3);
        assert_eq!(c.update(1, 0.0, 100.0), 9);
        assert_eq!(c.tile(0), (3, 4));
        assert_eq!(c.tile(1), (9, 0));
        let err = Curriculum::fixed(&terrain, &[(10, 0)]).unwrap_err();
        assert!(err.to_string().contains("tiles"), "{err}");
    }

    fn terrain() -> TerrainConfig {
        TerrainConfig::default()
    }

    fn new(config: CurriculumConfig, num_envs: usize, seed: u64) -> Curriculum {
        Curriculum::new(&config, &terrain(), num_envs, seed).unwrap()
    }

    /// A curriculum whose every env starts on `level`.
    fn at_level(level: usize, num_envs: usize) -> Curriculum {
        let mut curriculum = new(CurriculumConfig::default(), num_envs, 7);
        curriculum.levels.fill(level);
        curriculum
    }

    #[test]
    fn columns_spread_evenly_and_initial_levels_respect_the_bound() {
        let curriculum = new(
            CurriculumConfig {
                max_init_level: 2,
                ..Default::default()
            },
            90,
            1,
        );
        for column in 0..9 {
            assert_eq!(
                curriculum
                    .columns()
                    .iter()
                    .filter(|&&c| c == column)
                    .count(),
                10
            );
        }
        assert!(curriculum.columns().windows(2).all(|w| w[0] <= w[1]));
        assert!(curriculum.levels().iter().all(|&l| l <= 2));
        for level in 0..=2 {
            assert!(
                curriculum.levels().contains(&level),
                "level {level} never drawn"
            );
        }
    }

    #[test]
    fn walking_out_of_the_tile_promotes() {
        let mut curriculum = at_level(3, 1);
        // Promotion distance: half the 8 m tile.
        assert_eq!(curriculum.update(0, 4.1, 5.0), 4);
        assert_eq!(curriculum.update(0, 3.9, 5.0), 4);
    }

    fn gap_at(distance: f64) -> CurriculumConfig {
        CurriculumConfig {
            promote_distance: BTreeMap::from([("gap".to_string(), distance)]),
            ..Default::default()
        }
    }

    #[test]
    fn a_type_with_its_own_promotion_distance_promotes_there() {
        // 90 envs over the nine default columns: env 70 is on the gap column (7), env 0 on flat.
        let mut c = new(gap_at(1.8), 90, 2);
        assert_eq!(c.columns()[70], 7);
        assert_eq!(c.columns()[0], 0);
        c.levels.fill(3);
        assert_eq!(c.update(70, 1.9, 5.0), 4, "past the gap's 1.8 m");
        assert_eq!(
            c.update(0, 1.9, 3.0),
            3,
            "flat keeps the 4 m of half a tile"
        );
        assert_eq!(c.update(0, 4.1, 3.0), 4);
    }

    #[test]
    fn promotion_distances_must_name_a_type_of_the_terrain() {
        let terrain = TerrainConfig {
            types: vec![TerrainType::Flat, TerrainType::StairsUp],
            ..Default::default()
        };
        for (config, what) in [
            (gap_at(1.8), "`gap` is not one of"),
            (
                CurriculumConfig {
                    promote_distance: BTreeMap::from([("ditch".to_string(), 1.0)]),
                    ..Default::default()
                },
                "`ditch` is not one of",
            ),
            (
                CurriculumConfig {
                    promote_distance: BTreeMap::from([("flat".to_string(), -1.0)]),
                    ..Default::default()
                },
                "must be a non-negative number",
            ),
        ] {
            let err = config.validate(&terrain).unwrap_err().to_string();
            assert!(
                err.contains("promote_distance") && err.contains(what),
                "{err}"
            );
        }
        let parsed: CurriculumConfig = toml::from_str("promote_distance = { gap = 1.8 }").unwrap();
        assert_eq!(parsed, gap_at(1.8));
    }

    #[test]
    fn a_resumed_curriculum_takes_the_rule_of_the_config() {
        let mut c = new(CurriculumConfig::default(), 90, 2);
        c.levels.fill(3);
        let before = (c.levels().to_vec(), c.columns().to_vec());
        c.set_rule(&gap_at(1.8), &terrain()).unwrap();
        assert_eq!((c.levels().to_vec(), c.columns().to_vec()), before);
        assert_eq!(c.update(70, 1.9, 5.0), 4);
        // A state saved before per-type distances reads as the uniform rule.
        let mut old: Curriculum = serde_json::from_str(
            &serde_json::to_string(&new(CurriculumConfig::default(), 90, 2))
                .unwrap()
                .replace(
                    "\"promote_by_column\":[4.0,4.0,4.0,4.0,4.0,4.0,4.0,4.0,4.0],",
                    "",
                ),
        )
        .unwrap();
        assert!(old.promote_by_column.is_empty());
        old.levels.fill(3);
        assert_eq!(old.update(70, 1.9, 3.0), 3);
        let fewer = TerrainConfig {
            types: vec![TerrainType::Flat],
            ..Default::default()
        };
        let err = c
            .set_rule(&CurriculumConfig::default(), &fewer)
            .unwrap_err();
        assert!(err.to_string().contains("column"), "{err}");
    }

    #[test]
    fn falling_short_of_the_command_demotes_and_stops_at_zero() {
        let mut curriculum = at_level(1, 1);
        assert_eq!(curriculum.update(0, 2.4, 5.0), 0);
        assert_eq!(curriculum.update(0, 0.0, 5.0), 0);
        // Exactly half the command is not short of it.
        let mut curriculum = at_level(1, 1);
        assert_eq!(curriculum.update(0, 2.5, 5.0), 1);
    }

    #[test]
    fn promotion_wins_over_demotion() {
        let mut curriculum = at_level(2, 1);
        assert_eq!(curriculum.update(0, 5.0, 20.0), 3);
    }

    #[test]
    fn passing_the_top_level_redistributes_over_all_levels() {
        let mut curriculum = at_level(9, 400);
        let mut seen = [false; 10];
        for env in 0..400 {
            let level = curriculum.update(env, 6.0, 5.0);
            assert!(level < 10);
            seen[level] = true;
        }
        assert!(
            seen.iter().all(|&s| s),
            "redistribution missed a level: {seen:?}"
        );
    }

    #[test]
    fn disabled_curriculum_keeps_levels() {
        let mut curriculum = new(
            CurriculumConfig {
                enabled: false,
                ..Default::default()
            },
            8,
            3,
        );
        let initial = curriculum.levels().to_vec();
        for env in 0..8 {
            curriculum.update(env, 100.0, 1.0);
            curriculum.update(env, 0.0, 100.0);
        }
        assert_eq!(curriculum.levels(), initial);
    }

    /// Drives every env through episodes that promote most of the time, so envs reach the top
    /// and draw random levels.
    fn run(curriculum: &mut Curriculum, episodes: usize) {
        for episode in 0..episodes {
            for env in 0..curriculum.num_envs() {
                let walked = if (episode + env) % 5 == 0 { 0.5 } else { 4.5 };
                curriculum.update(env, walked, 4.0);
            }
        }
    }

    /// The ceiling of the mean level: robots that cross every tile they are given climb one
    /// level per episode and restart at a random level from the top, so level `k` holds robots
    /// in proportion to `k + 1` and the mean settles at `Σ k(k+1) / Σ (k+1)` = 6.0 of 0–9.
    #[test]
    fn a_policy_that_crosses_every_tile_settles_at_a_mean_level_of_six() {
        let mut curriculum = at_level(0, 1000);
        assert_eq!(curriculum.num_levels, 10);
        let mut means = Vec::new();
        for episode in 0..400 {
            for env in 0..curriculum.num_envs() {
                curriculum.update(env, 10.0, 4.0);
            }
            if episode >= 200 {
                means.push(curriculum.mean_level());
            }
        }
        let mean = means.iter().sum::<f64>() / means.len() as f64;
        assert!((mean - 6.0).abs() < 0.05, "{mean}");
    }

    #[test]
    fn same_seed_same_levels_different_seed_different_levels() {
        let (mut a, mut b, mut c) = (at_level(5, 64), at_level(5, 64), at_level(5, 64));
        c.seed = 8;
        for curriculum in [&mut a, &mut b, &mut c] {
            run(curriculum, 40);
        }
        assert_eq!(a.levels(), b.levels());
        assert_ne!(a.levels(), c.levels());
        assert_ne!(
            new(CurriculumConfig::default(), 64, 1).levels(),
            new(CurriculumConfig::default(), 64, 2).levels()
        );
    }

    #[test]
    fn update_order_does_not_change_outcomes() {
        let mut forward = at_level(9, 16);
        let mut backward = at_level(9, 16);
        for env in 0..16 {
            forward.update(env, 6.0, 1.0);
            backward.update(15 - env, 6.0, 1.0);
        }
        assert_eq!(forward.levels(), backward.levels());
    }

    #[test]
    fn serde_round_trip_continues_identically() {
        let mut original = new(CurriculumConfig::default(), 32, 11);
        run(&mut original, 25);
        let mut restored: Curriculum =
            serde_json::from_str(&serde_json::to_string(&original).unwrap()).unwrap();
        assert_eq!(restored, original);
        run(&mut original, 25);
        run(&mut restored, 25);
        assert_eq!(restored.levels(), original.levels());
        assert!(
            original.draws.iter().any(|&d| d > 1),
            "the test never redistributed"
        );
    }

    #[test]
    fn mean_level_averages() {
        let mut curriculum = at_level(0, 4);
        curriculum.levels.copy_from_slice(&[0, 1, 2, 5]);
        assert_eq!(curriculum.mean_level(), 2.0);
        assert_eq!(new(CurriculumConfig::default(), 0, 1).mean_level(), 0.0);
    }

    #[test]
    fn config_rejects_unknown_keys_and_bad_values() {
        let err = toml::from_str::<CurriculumConfig>("promote_distance = 3.0").unwrap_err();
        assert!(err.to_string().contains("promote_distance"), "{err}");
        let bad = CurriculumConfig {
            max_init_level: 10,
            ..Default::default()
        };
        let err = Curriculum::new(&bad, &terrain(), 4, 0).unwrap_err();
        assert!(err.to_string().contains("max_init_level"), "{err}");
        let text = toml::to_string(&CurriculumConfig::default()).unwrap();
        assert_eq!(
            toml::from_str::<CurriculumConfig>(&text).unwrap(),
            CurriculumConfig::default()
        );
    }
}

//! The evaluation suite: deterministic episodes on pinned terrain tiles with pinned commands,
//! summarised per terrain type and level (docs/EVALUATION.md).
//!
//! All episodes of a suite run at once, one env each, in a single [`LocomotionEnv`] whose
//! curriculum is frozen on the suite's tiles: one model compile, and every step batched. Each
//! env's *first* episode is the one counted; envs that finish early keep stepping (their later
//! episodes are ignored) until the last first episode ends. The policy is any function from
//! observations to actions, so this module needs no network code.

use dppo_terrain::{Curriculum, CurriculumConfig, TerrainConfig, TerrainType, TileParams};
use dppo_vecenv::{EpisodeEnd, EpisodeInfo, Observations, VecEnv};
use serde::Serialize;

use crate::config::EnvConfig;
use crate::env::{LocomotionEnv, TRACKING_ERROR_NAMES};
use crate::error::{Error, Result};
use crate::perturbation::{PUSH_WINDOW_S, Perturbation};
use crate::robot::RobotDescription;

/// One row of the suite: a terrain type on one level.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EvalCase {
    /// The terrain type (its column in the run's terrain grid).
    pub terrain: TerrainType,
    /// The level (row of the grid).
    pub level: usize,
}

/// What to run.
#[derive(Clone, Debug, PartialEq)]
pub struct SuiteConfig {
    /// The rows.
    pub cases: Vec<EvalCase>,
    /// Episodes per row.
    pub episodes: usize,
    /// Commands `(vx, vy, ωz)`, handed to a row's episodes in turn.
    pub commands: Vec<[f64; 3]>,
    /// Multiplies the observation noise and the scan noise of the env config (0: clean).
    pub noise_scale: f64,
    /// Seed of the env (spawn points, headings, noise).
    pub seed: u64,
    /// The perturbations each case runs under, one row per case and perturbation
    /// (perturbation-major); `[nominal]` for the plain suite.
    pub perturbations: Vec<Perturbation>,
}

/// The default commands: straight ahead at three speeds, all fast enough to leave the tile.
pub const DEFAULT_COMMANDS: [[f64; 3]; 3] = [[0.4, 0.0, 0.0], [0.7, 0.0, 0.0], [1.0, 0.0, 0.0]];

/// Levels of the default suite: the easiest, the hardest and two between.
pub fn default_levels(terrain: &TerrainConfig) -> Vec<usize> {
    let top = terrain.num_levels - 1;
    let mut levels = vec![0, top / 3, (2 * top).div_ceil(3), top];
    levels.dedup();
    levels
}

/// Every terrain type of `terrain` at [`default_levels`].
pub fn default_cases(terrain: &TerrainConfig) -> Vec<EvalCase> {
    let mut types = terrain.types.clone();
    types.dedup();
    types
        .iter()
        .flat_map(|&t| {
            default_levels(terrain)
                .into_iter()
                .map(move |level| EvalCase { terrain: t, level })
        })
        .collect()
}

/// Mean absolute velocity-tracking errors over an episode's steps.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct TrackingError {
    /// Forward (m/s).
    pub vx: f64,
    /// Lateral (m/s).
    pub vy: f64,
    /// Yaw rate (rad/s).
    pub yaw: f64,
}

/// The summary of one row.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EvalRow {
    /// The perturbation the row ran under (`nominal`, `friction`, …; docs/EVALUATION.md).
    pub perturbation: String,
    /// Its value (`null` for `nominal`).
    pub value: Option<f64>,
    /// Terrain type, as the config names it (`stairs_up`, …).
    pub terrain: String,
    /// Level.
    pub level: usize,
    /// The level's difficulty in SI units: slope in degrees, step / platform / obstacle height
    /// and gap width in metres, roughness amplitude in metres, 0 for flat.
    pub parameter: f64,
    /// Episodes counted.
    pub episodes: usize,
    /// Episodes that left the tile (got at least half a tile length from the spawn point)
    /// before they fell, if they fell at all.
    pub success_rate: f64,
    /// Wilson 95 % interval of the success rate.
    pub success_ci95: [f64; 2],
    /// Episodes that ended in a fall (tilt, base height or a forbidden contact) on the tile,
    /// before leaving it. Success, these falls and the episodes that timed out on the tile
    /// add up to the row.
    pub fall_rate: f64,
    /// Episodes that left the tile and fell later, on the tiles around it (counted as
    /// successes).
    pub falls_after_leaving: usize,
    /// Episodes in which a body that `env.termination.penalise_only` excuses (a shank on a
    /// step nosing) touched the terrain before the robot left the tile. 0 when none is excused.
    pub excused_touches_on_tile: usize,
    /// The success rate under the strict rule, where every body of the robot's termination
    /// list ends the episode: episodes that left the tile before any fall and before their
    /// first excused touch. The episode is the same under either rule up to that touch, so
    /// this is what a run with `penalise_only = []` measures. Equals `success_rate` when no
    /// body is excused.
    pub strict_success_rate: f64,
    /// Wilson 95 % interval of the strict success rate.
    pub strict_success_ci95: [f64; 2],
    /// Episodes ended because the simulation became unstable.
    pub unstable: usize,
    /// Mean planar distance from the spawn point at the episode's end (m).
    pub mean_distance_m: f64,
    /// Mean episode duration (s).
    pub mean_episode_s: f64,
    /// Mean undiscounted return of the episodes.
    pub mean_return: f64,
    /// Mean absolute tracking errors.
    pub tracking_error: TrackingError,
}

/// The difficulty of `params` in the units of [`EvalRow::parameter`].
pub fn parameter(params: TileParams) -> f64 {
    match params {
        TileParams::Flat => 0.0,
        TileParams::Rough { amplitude } => amplitude,
        TileParams::Slope { grade } => grade.abs().atan().to_degrees(),
        TileParams::Stairs { step_height, .. } => step_height.abs(),
        TileParams::Platform { height } => height,
        TileParams::Gap { width, .. } => width,
        TileParams::Obstacles { height } => height,
    }
}

/// Wilson score interval at 95 % for `successes` out of `n` (`[0, 1]` when `n = 0`).
pub fn wilson_ci95(successes: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let z = 1.959_963_984_540_054_f64;
    let (n, p) = (n as f64, successes as f64 / n as f64);
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    // Exact at the ends: rounding would otherwise leave ~1e-17 above 0 (or below 1).
    let lo = if successes == 0 {
        0.0
    } else {
        (centre - half).max(0.0)
    };
    let hi = if successes as f64 == n {
        1.0
    } else {
        (centre + half).min(1.0)
    };
    [lo, hi]
}

/// The env config an evaluation runs with: no domain randomisation or pushes, no stall rule
/// (a training device: a robot that waits before crossing still crosses), commands pinned,
/// noise scaled.
pub fn eval_env_config(cfg: &EnvConfig, num_envs: usize, noise_scale: f64) -> EnvConfig {
    let mut cfg = cfg.clone();
    cfg.num_envs = num_envs;
    cfg.domain_rand.enabled = false;
    cfg.termination.stall_seconds = 0.0;
    cfg.observations.noise_level *= noise_scale;
    cfg.scan_noise.scale *= noise_scale;
    cfg
}

/// Runs the suite with `policy` (observations → actions, `[num_envs × action_dim]`) and
/// returns one row per case, in the order of `suite.cases`.
pub fn evaluate<P>(
    env_cfg: &EnvConfig,
    terrain: &TerrainConfig,
    robot: &RobotDescription,
    suite: &SuiteConfig,
    mut policy: P,
) -> Result<Vec<EvalRow>>
where
    P: FnMut(&Observations, &mut [f32]) -> std::result::Result<(), String>,
{
    evaluate_with_env(env_cfg, terrain, robot, suite, |env, actions| {
        policy(env.observations(), actions)
    })
}

/// As [`evaluate`], but the policy is handed the env itself (its MuJoCo states, for a
/// controller that reads the robot's state as a robot would instead of the observations).
pub fn evaluate_with_env<P>(
    env_cfg: &EnvConfig,
    terrain: &TerrainConfig,
    robot: &RobotDescription,
    suite: &SuiteConfig,
    mut policy: P,
) -> Result<Vec<EvalRow>>
where
    P: FnMut(&mut LocomotionEnv, &mut [f32]) -> std::result::Result<(), String>,
{
    if suite.perturbations.is_empty() {
        return Err(Error::Config(
            "evaluation needs at least one perturbation (`nominal` for none)".into(),
        ));
    }
    let mut rows = Vec::new();
    for p in &suite.perturbations {
        rows.extend(evaluate_perturbed(
            env_cfg,
            terrain,
            robot,
            suite,
            p,
            &mut policy,
        )?);
    }
    Ok(rows)
}

/// The suite's cases under one perturbation.
fn evaluate_perturbed<P>(
    env_cfg: &EnvConfig,
    terrain: &TerrainConfig,
    robot: &RobotDescription,
    suite: &SuiteConfig,
    perturbation: &Perturbation,
    policy: &mut P,
) -> Result<Vec<EvalRow>>
where
    P: FnMut(&mut LocomotionEnv, &mut [f32]) -> std::result::Result<(), String>,
{
    if suite.cases.is_empty() || suite.episodes == 0 || suite.commands.is_empty() {
        return Err(Error::Config(
            "evaluation needs at least one case, one episode and one command".into(),
        ));
    }
    if !(suite.noise_scale >= 0.0 && suite.noise_scale.is_finite()) {
        return Err(Error::Config(format!(
            "noise scale must be ≥ 0 (got {})",
            suite.noise_scale
        )));
    }
    let mut tiles = Vec::with_capacity(suite.cases.len() * suite.episodes);
    for case in &suite.cases {
        let column = terrain
            .types
            .iter()
            .position(|&t| t == case.terrain)
            .ok_or_else(|| {
                Error::Config(format!(
                    "the terrain has no `{}` tiles (its types: {})",
                    type_name(case.terrain),
                    terrain
                        .types
                        .iter()
                        .map(|&t| type_name(t))
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
            })?
            * terrain.columns_per_type;
        if case.level >= terrain.num_levels {
            return Err(Error::Config(format!(
                "level {} of `{}` does not exist (levels 0–{})",
                case.level,
                type_name(case.terrain),
                terrain.num_levels - 1
            )));
        }
        tiles.extend(std::iter::repeat_n((case.level, column), suite.episodes));
    }
    let n = tiles.len();
    let mut cfg = eval_env_config(env_cfg, n, suite.noise_scale);
    if perturbation.keeps_randomisation() {
        cfg.domain_rand.enabled = env_cfg.domain_rand.enabled;
    }
    perturbation
        .apply(&mut cfg)
        .map_err(|e| Error::Config(format!("--perturb {}: {e}", perturbation.label())))?;
    let curriculum_cfg = CurriculumConfig {
        enabled: false,
        max_init_level: 0,
        ..CurriculumConfig::default()
    };
    let mut env = LocomotionEnv::new(cfg, terrain, &curriculum_cfg, robot, suite.seed)?;
    env.set_curriculum(
        Curriculum::fixed(terrain, &tiles).map_err(|e| Error::Terrain(e.to_string()))?,
    )?;
    for (i, e) in env.envs_mut().iter_mut().enumerate() {
        e.pin_command(Some(
            suite.commands[(i % suite.episodes) % suite.commands.len()],
        ));
    }
    let action_dim = env.spec().action_dim;
    let max_steps = env.spec().max_episode_steps + 1;
    let mut actions = vec![0.0f32; n * action_dim];
    let mut first: Vec<Option<EpisodeInfo>> = vec![None; n];
    let mut pending = n;
    env.restart(suite.seed);
    for _ in 0..max_steps {
        policy(&mut env, &mut actions).map_err(Error::Policy)?;
        let out = env.step(&actions);
        for ep in out.episodes {
            if first[ep.env].is_none() {
                first[ep.env] = Some(ep.clone());
                pending -= 1;
            }
        }
        if pending == 0 {
            break;
        }
    }
    let step_dt = env.spec().step_dt;
    let success_distance = 0.5 * terrain.tile_length;
    Ok(suite
        .cases
        .iter()
        .zip(first.chunks(suite.episodes))
        .map(|(case, eps)| {
            let eps: Vec<&EpisodeInfo> = eps.iter().flatten().collect();
            let mut row = summarise(case, terrain, &eps, step_dt, success_distance, perturbation);
            row.perturbation = perturbation.kind.name.to_string();
            row.value = perturbation.value;
            row
        })
        .collect())
}

fn extra(ep: &EpisodeInfo, name: &str) -> f64 {
    ep.extras
        .iter()
        .find(|(k, _)| k == name)
        .map_or(f64::NAN, |(_, v)| *v)
}

fn summarise(
    case: &EvalCase,
    terrain: &TerrainConfig,
    eps: &[&EpisodeInfo],
    step_dt: f64,
    success_distance: f64,
    perturbation: &Perturbation,
) -> EvalRow {
    let n = eps.len();
    let mean = |f: &dyn Fn(&EpisodeInfo) -> f64| {
        if n == 0 {
            f64::NAN
        } else {
            eps.iter().map(|e| f(e)).sum::<f64>() / n as f64
        }
    };
    // An episode runs on after the robot left its tile, over the neighbouring tiles (other
    // levels and types, in a random heading): a fall there does not undo the crossing, so
    // success is "got half a tile length away before the episode ended" and a fall counts
    // against the row only when it came first.
    let left_tile = |e: &EpisodeInfo| extra(e, "max_distance_m") >= success_distance;
    // Episodes that report no strict distance had no excused body.
    let left_tile_strictly = |e: &EpisodeInfo| {
        let d = extra(e, "max_distance_strict_m");
        (if d.is_nan() {
            extra(e, "max_distance_m")
        } else {
            d
        }) >= success_distance
    };
    let count = |p: &dyn Fn(&EpisodeInfo) -> bool| eps.iter().filter(|e| p(e)).count();
    let stable = |e: &EpisodeInfo| e.end != EpisodeEnd::Unstable;
    let fell = |e: &EpisodeInfo| e.end == EpisodeEnd::Terminated;
    // A push row also asks for no fall in the window after the push, on the tile or past it.
    let survived_push = |e: &EpisodeInfo| match perturbation.push_time_s() {
        Some(t) => !(fell(e) && (e.length as f64 * step_dt) < t + PUSH_WINDOW_S),
        None => true,
    };
    let successes = count(&|e| stable(e) && left_tile(e) && survived_push(e));
    let falls = count(&|e| fell(e) && !left_tile(e));
    let falls_after = count(&|e| fell(e) && left_tile(e));
    let strict_successes = count(&|e| stable(e) && left_tile_strictly(e) && survived_push(e));
    let touches = count(&|e| extra(e, "excused_touch") > 0.0 && !left_tile_strictly(e));
    let [vx, vy, yaw] = TRACKING_ERROR_NAMES.map(|name| mean(&|e| extra(e, name)));
    EvalRow {
        perturbation: String::new(),
        value: None,
        terrain: type_name(case.terrain).to_string(),
        level: case.level,
        parameter: parameter(terrain.tile_params(case.terrain, case.level)),
        episodes: n,
        success_rate: ratio(successes, n),
        success_ci95: wilson_ci95(successes, n),
        fall_rate: ratio(falls, n),
        falls_after_leaving: falls_after,
        excused_touches_on_tile: touches,
        strict_success_rate: ratio(strict_successes, n),
        strict_success_ci95: wilson_ci95(strict_successes, n),
        unstable: count(&|e| !stable(e)),
        mean_distance_m: mean(&|e| extra(e, "distance_m")),
        mean_episode_s: mean(&|e| e.length as f64 * step_dt),
        mean_return: mean(&|e| e.return_),
        tracking_error: TrackingError { vx, vy, yaw },
    }
}

fn ratio(k: usize, n: usize) -> f64 {
    if n == 0 {
        f64::NAN
    } else {
        k as f64 / n as f64
    }
}

/// The config's name of a terrain type (`stairs_up`, …).
pub fn type_name(t: TerrainType) -> &'static str {
    match t {
        TerrainType::Flat => "flat",
        TerrainType::Rough => "rough",
        TerrainType::SlopeUp => "slope_up",
        TerrainType::SlopeDown => "slope_down",
        TerrainType::StairsUp => "stairs_up",
        TerrainType::StairsDown => "stairs_down",
        TerrainType::Platform => "platform",
        TerrainType::Gap => "gap",
        TerrainType::Obstacles => "obstacles",
    }
}

/// The terrain type a config name names.
pub fn parse_type(name: &str) -> Option<TerrainType> {
    TerrainType::ALL.into_iter().find(|&t| type_name(t) == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_interval_matches_reference_values() {
        // Wilson's score interval, z = 1.96: 45 of 50 → [0.7864, 0.9565]; 0 of 10 → [0, 0.2775].
        let [lo, hi] = wilson_ci95(45, 50);
        assert!((lo - 0.786_397_7).abs() < 1e-6, "{lo}");
        assert!((hi - 0.956_524_2).abs() < 1e-6, "{hi}");
        let [lo, hi] = wilson_ci95(0, 10);
        assert_eq!(lo, 0.0);
        assert!((hi - 0.277_532_8).abs() < 1e-6, "{hi}");
        assert_eq!(wilson_ci95(10, 10)[1], 1.0);
        assert_eq!(wilson_ci95(0, 0), [0.0, 1.0]);
    }

    fn episode(end: EpisodeEnd, distance: f64, max_distance: f64) -> EpisodeInfo {
        EpisodeInfo {
            env: 0,
            return_: 1.0,
            length: 100,
            end,
            extras: vec![
                ("distance_m".into(), distance),
                ("max_distance_m".into(), max_distance),
            ],
        }
    }

    #[test]
    fn a_fall_after_leaving_the_tile_is_a_success_and_one_before_is_a_fall() {
        let t = TerrainConfig::default();
        let case = EvalCase {
            terrain: TerrainType::StairsUp,
            level: 6,
        };
        let eps = [
            // Crossed, then fell on a neighbouring tile.
            episode(EpisodeEnd::Terminated, 6.0, 6.0),
            // Fell on the tile.
            episode(EpisodeEnd::Terminated, 2.0, 2.5),
            // Crossed and kept going.
            episode(EpisodeEnd::TimeOut, 9.0, 9.0),
            // Crossed, walked back and timed out inside the tile's radius.
            episode(EpisodeEnd::TimeOut, 3.0, 4.5),
            // Stayed on the tile.
            episode(EpisodeEnd::TimeOut, 1.0, 1.0),
            // Blew up after crossing: never a success.
            episode(EpisodeEnd::Unstable, 5.0, 5.0),
        ];
        let eps: Vec<&EpisodeInfo> = eps.iter().collect();
        let row = summarise(
            &case,
            &t,
            &eps,
            0.02,
            0.5 * t.tile_length,
            &Perturbation::nominal(),
        );
        assert_eq!(row.episodes, 6);
        assert!((row.success_rate - 3.0 / 6.0).abs() < 1e-12, "{row:?}");
        assert!((row.fall_rate - 1.0 / 6.0).abs() < 1e-12, "{row:?}");
        assert_eq!(row.falls_after_leaving, 1);
        assert_eq!(row.unstable, 1);
        assert!((row.mean_distance_m - 26.0 / 6.0).abs() < 1e-12, "{row:?}");
        assert_eq!(row.strict_success_rate, row.success_rate);
        assert_eq!(row.excused_touches_on_tile, 0);
    }

    /// A push row (pushed at 5 s) counts a crossing only if the robot did not fall in the 5 s
    /// after the push, wherever it was; a fall later is a crossing as in any row.
    #[test]
    fn a_push_row_fails_a_fall_within_five_seconds_of_the_push() {
        let t = TerrainConfig::default();
        let case = EvalCase {
            terrain: TerrainType::Flat,
            level: 0,
        };
        let at = |end: EpisodeEnd, seconds: f64| {
            let mut e = episode(end, 9.0, 9.0);
            e.length = (seconds / 0.02) as usize;
            e
        };
        let eps = [
            // Crossed, fell 2 s after the push.
            at(EpisodeEnd::Terminated, 7.0),
            // Crossed, fell 6 s after the push.
            at(EpisodeEnd::Terminated, 11.0),
            // Crossed and caught the push.
            at(EpisodeEnd::TimeOut, 20.0),
        ];
        let eps: Vec<&EpisodeInfo> = eps.iter().collect();
        let push = Perturbation::parse("push_forward=1.0").unwrap();
        let row = summarise(&case, &t, &eps, 0.02, 0.5 * t.tile_length, &push);
        assert!((row.success_rate - 2.0 / 3.0).abs() < 1e-12, "{row:?}");
        let row = summarise(
            &case,
            &t,
            &eps,
            0.02,
            0.5 * t.tile_length,
            &Perturbation::nominal(),
        );
        assert_eq!(row.success_rate, 1.0);
    }

    #[test]
    fn an_excused_touch_before_leaving_the_tile_fails_the_strict_rule_only() {
        let t = TerrainConfig::default();
        let case = EvalCase {
            terrain: TerrainType::StairsUp,
            level: 6,
        };
        let touched = |max_distance: f64, at_touch: f64| {
            let mut e = episode(EpisodeEnd::TimeOut, max_distance, max_distance);
            e.extras.push(("excused_touch".into(), 1.0));
            e.extras.push(("max_distance_strict_m".into(), at_touch));
            e
        };
        let eps = [
            // A shank touched a step at 1.5 m and the robot walked on across the tile.
            touched(9.0, 1.5),
            // It touched only after leaving the tile.
            touched(9.0, 5.0),
            // No touch at all.
            episode(EpisodeEnd::TimeOut, 9.0, 9.0),
            // Touched, then fell on the tile.
            {
                let mut e = touched(2.0, 1.0);
                e.end = EpisodeEnd::Terminated;
                e
            },
        ];
        let eps: Vec<&EpisodeInfo> = eps.iter().collect();
        let row = summarise(
            &case,
            &t,
            &eps,
            0.02,
            0.5 * t.tile_length,
            &Perturbation::nominal(),
        );
        assert!((row.success_rate - 3.0 / 4.0).abs() < 1e-12, "{row:?}");
        assert!(
            (row.strict_success_rate - 2.0 / 4.0).abs() < 1e-12,
            "{row:?}"
        );
        assert_eq!(row.strict_success_ci95, wilson_ci95(2, 4));
        assert_eq!(row.excused_touches_on_tile, 2);
    }

    #[test]
    fn parameters_are_in_si_units() {
        let t = TerrainConfig::default();
        let top = t.num_levels - 1;
        let slope = parameter(t.tile_params(TerrainType::SlopeDown, top));
        assert!((slope - 0.35f64.atan().to_degrees()).abs() < 1e-9);
        assert!((parameter(t.tile_params(TerrainType::StairsDown, top)) - 0.16).abs() < 1e-12);
        assert!((parameter(t.tile_params(TerrainType::Gap, top)) - 0.30).abs() < 1e-12);
        assert_eq!(parameter(t.tile_params(TerrainType::Flat, 3)), 0.0);
    }

    #[test]
    fn type_names_round_trip_and_match_the_config() {
        for t in TerrainType::ALL {
            assert_eq!(parse_type(type_name(t)), Some(t));
            let toml = toml::to_string(&TerrainConfig {
                types: vec![t],
                ..TerrainConfig::default()
            })
            .unwrap();
            assert!(toml.contains(&format!("\"{}\"", type_name(t))), "{toml}");
        }
        assert_eq!(parse_type("stairs"), None);
    }

    #[test]
    fn default_suite_covers_every_type_at_four_levels() {
        let t = TerrainConfig::default();
        assert_eq!(default_levels(&t), vec![0, 3, 6, 9]);
        assert_eq!(default_cases(&t).len(), 9 * 4);
    }
}

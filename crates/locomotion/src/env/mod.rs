//! The batched locomotion env: one MuJoCo model (with variants for domain randomisation), one
//! `MjData` per env, stepped in parallel on rayon's pool; envs that finish are reset in place.
//!
//! A step runs in three phases: (1) every env steps in parallel and writes its own rows of the
//! shared observation buffers; (2) serially, finished episodes are collected, time-out rows are
//! copied to `final_obs`, and the curriculum moves robots between levels (in env order, so the
//! bookkeeping does not depend on thread scheduling); (3) finished envs reset in parallel.
//! Each env, and each env's curriculum draws, has its own random stream, so results do not
//! depend on the thread count.

mod drives;
mod episode_tally;
mod map_scan;
mod readout;
mod scan_source;
mod sensors;
mod simulation;
mod state;
mod task;
mod world;

use dppo_perception::ScanGrid;
use dppo_terrain::{Curriculum, CurriculumConfig, Terrain, TerrainConfig};
use dppo_vecenv::{EnvSpec, EpisodeInfo, Observations, StepOut, VecEnv};
use rayon::prelude::*;

pub use readout::{BodyRole, Data, MeasuredState, geom_lowest_z, measured_state};
pub use state::{EnvState, Probe, Rows, StepFlags, TRACKING_ERROR_NAMES};
pub use task::FallCause;
pub use world::World;

use crate::config::EnvConfig;
use crate::domain_rand::build_variants;
use crate::error::{Error, Result};
use crate::gait::VonMisesCdf;
use crate::mirror::env_mirror;
use crate::observations::ObsLayout;
use crate::robot::{HeightfieldInput, RobotDescription, SimSettings, build_model};
use dppo_obs::action::ActionDecoder;

/// Counters of unusual events since construction.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EnvCounters {
    /// Envs reset because their simulation became unstable.
    pub unstable_resets: u64,
    /// Episodes that ended in failure.
    pub terminations: u64,
    /// Episodes that timed out.
    pub time_outs: u64,
}

/// The humanoid locomotion env.
pub struct LocomotionEnv {
    world: World,
    envs: Vec<EnvState>,
    curriculum: Curriculum,
    spec: EnvSpec,
    obs: Observations,
    final_obs: Observations,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    invalid: Vec<bool>,
    done: Vec<bool>,
    episodes: Vec<EpisodeInfo>,
    /// Which action entries took effect, `[env × action]`: kept only with a phase rate held
    /// per swing (`env.gait.phase_rate_per_swing`), where the rate entry is ignored between
    /// swings; empty otherwise (every entry acts).
    action_used: Vec<bool>,
    counters: EnvCounters,
    mirror_unavailable: Option<String>,
    stagger_first_episodes: bool,
}

impl LocomotionEnv {
    /// Builds the terrain, compiles robot + terrain into a model, and creates `cfg.num_envs` envs.
    pub fn new(
        cfg: EnvConfig,
        terrain_cfg: &TerrainConfig,
        curriculum_cfg: &CurriculumConfig,
        robot: &RobotDescription,
        seed: u64,
    ) -> Result<Self> {
        cfg.validate().map_err(Error::Config)?;
        if cfg.gait.leg_offsets.len() != robot.config.feet.len() {
            return Err(Error::Config(format!(
                "env.gait.leg_offsets has {} entries but the robot has {} feet",
                cfg.gait.leg_offsets.len(),
                robot.config.feet.len()
            )));
        }
        let terrain =
            Terrain::generate(terrain_cfg, seed).map_err(|e| Error::Terrain(e.to_string()))?;
        let curriculum = Curriculum::new(curriculum_cfg, terrain_cfg, cfg.num_envs, seed)
            .map_err(|e| Error::Terrain(e.to_string()))?;
        let field = terrain.field();
        let hf = HeightfieldInput {
            heights: field.heights(),
            nx: field.nx(),
            ny: field.ny(),
            scale: field.horizontal_scale(),
        };
        let sim = SimSettings {
            dt: cfg.sim_dt,
            memory_bytes: cfg.mujoco_memory_bytes,
            plane_when_flat: cfg.plane_when_flat,
        };
        let (model, index) = build_model(robot, &hf, sim)?;
        let mut roles = readout::body_roles(&model, &index);
        for name in &cfg.termination.penalise_only {
            let b = model
                .name_to_id(mujoco_rs::prelude::MjtObjBase::mjOBJ_BODY, name)
                .filter(|b| index.termination_bodies.contains(b))
                .ok_or_else(|| {
                    Error::Config(format!(
                        "env.termination.penalise_only: `{name}` is not one of the robot's termination_contacts"
                    ))
                })?;
            roles[b].terminates = false;
            roles[b].penalised = true;
            roles[b].excused = true;
        }
        let body_names = (0..model.ffi().nbody as usize)
            .map(|b| {
                model
                    .id_to_name(mujoco_rs::prelude::MjtObjBase::mjOBJ_BODY, b)
                    .map_or_else(|| format!("body{b}"), str::to_string)
            })
            .collect();
        let variants = build_variants(model, &index, &cfg.domain_rand, seed)?;
        let layout = ObsLayout {
            joints: index.joints.len(),
            feet: index.feet.len(),
            dots: cfg.scan.num_x * cfg.scan.num_y,
        };
        let dt = cfg.step_dt();
        let q_default: Vec<f64> = index.joints.iter().map(|j| j.default).collect();
        let decoder = ActionDecoder {
            q_default: q_default.clone(),
            action_scale: robot.config.action_scale,
            action_clip: cfg.action_clip,
            phase_rate_action: cfg.gait.phase_rate_action,
            phase_rate_per_swing: cfg.gait.phase_rate_per_swing,
        };
        let world = World {
            grid: ScanGrid::new(&cfg.scan),
            vm: VonMisesCdf::new(cfg.gait.kappa),
            layout,
            soft_limits: World::soft_limits(&index, cfg.rewards.soft_dof_limit),
            q_default,
            decoder,
            base_init_height: robot.config.base_init_height,
            body_weight: index.total_mass * 9.81,
            max_steps: cfg.max_episode_steps(),
            dt,
            max_cycle_steps: ((cfg.gait.cycle_time[1] / dt).round() as usize).max(1),
            body_names,
            terrain,
            variants,
            index,
            roles,
            cfg,
        };
        let n = world.cfg.num_envs;
        let mirror = env_mirror(&world.variants[0].model, &world.index, &world.cfg);
        let spec = EnvSpec {
            num_envs: n,
            action_dim: world.decoder.width(),
            obs_groups: layout.groups(),
            step_dt: dt,
            max_episode_steps: world.max_steps,
            mirror: mirror.as_ref().ok().cloned(),
        };
        if world.cfg.perception.source == crate::config::ScanSource::ElevationMap {
            map_scan::MapScan::new(&world, seed)
                .map_err(|e| Error::Config(format!("env.perception: {e}")))?;
        }
        let envs = (0..n).map(|i| EnvState::new(&world, i, seed)).collect();
        let obs = Observations::zeros(&spec);
        let action_used = if world.cfg.gait.phase_rate_per_swing {
            vec![true; n * spec.action_dim]
        } else {
            Vec::new()
        };
        Ok(Self {
            final_obs: obs.clone(),
            obs,
            world,
            envs,
            curriculum,
            spec,
            rewards: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            invalid: vec![false; n],
            done: vec![false; n],
            episodes: Vec::new(),
            action_used,
            counters: EnvCounters::default(),
            mirror_unavailable: mirror.err(),
            stagger_first_episodes: false,
        })
    }

    /// With `on`, every [`VecEnv::reset`] lets each env's first episode time out after a random
    /// number of steps (uniform up to the episode length), as legged_gym starts training at
    /// random episode lengths: otherwise all envs start together and, once robots stop falling,
    /// time out together, so that whole rollouts hold only the first second of episodes and
    /// every logged episode statistic swings with the wave. Off for evaluation.
    pub fn set_stagger_first_episodes(&mut self, on: bool) {
        self.stagger_first_episodes = on;
    }

    /// Why the env has no mirror maps (`spec().mirror` is `None`), if it has none.
    pub fn mirror_unavailable(&self) -> Option<&str> {
        self.mirror_unavailable.as_deref()
    }

    /// The shared read-only context.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The envs (read-only).
    pub fn envs(&self) -> &[EnvState] {
        &self.envs
    }

    /// The envs, mutably (tests and evaluation set commands or states).
    pub fn envs_mut(&mut self) -> &mut [EnvState] {
        &mut self.envs
    }

    /// The current observations.
    pub fn observations(&self) -> &Observations {
        &self.obs
    }

    /// The curriculum.
    pub fn curriculum(&self) -> &Curriculum {
        &self.curriculum
    }

    /// Event counters.
    pub fn counters(&self) -> EnvCounters {
        self.counters
    }

    /// Replaces the curriculum state (resuming a run).
    pub fn set_curriculum(&mut self, curriculum: Curriculum) -> Result<()> {
        if curriculum.num_envs() != self.envs.len() {
            return Err(Error::Config(format!(
                "the saved curriculum has {} envs, this run {}",
                curriculum.num_envs(),
                self.envs.len()
            )));
        }
        self.curriculum = curriculum;
        Ok(())
    }

    /// Starts every env afresh from a state that depends only on `seed` and the curriculum: each
    /// env's random stream is re-seeded, then all are reset. A run resumed from a checkpoint
    /// taken at such a boundary continues exactly as the run that never stopped.
    pub fn restart(&mut self, seed: u64) -> &Observations {
        for e in &mut self.envs {
            e.reseed(seed);
        }
        self.reset()
    }

    /// Runs `f` on every env (or only those with `mask[i]`) in parallel, with its observation rows.
    fn for_each_env<F>(&mut self, mask: Option<&[bool]>, f: F)
    where
        F: Fn(&World, usize, &mut EnvState, Rows<'_>) + Sync,
    {
        let world = &self.world;
        let [p, h, sc, s, pr] = self.obs.buffers.as_mut_slice() else {
            unreachable!("five groups")
        };
        let d = state::row_dims(&world.layout);
        (
            self.envs.par_iter_mut(),
            p.par_chunks_mut(d[0]),
            h.par_chunks_mut(d[1]),
            sc.par_chunks_mut(d[2]),
            s.par_chunks_mut(d[3]),
            pr.par_chunks_mut(d[4]),
        )
            .into_par_iter()
            .enumerate()
            .filter(|(i, _)| mask.is_none_or(|m| m[*i]))
            .for_each(
                |(i, (env, proprio, history, scan_clean, scan, privileged))| {
                    f(
                        world,
                        i,
                        env,
                        Rows {
                            proprio,
                            history,
                            scan_clean,
                            scan,
                            privileged,
                        },
                    )
                },
            );
    }
}

impl VecEnv for LocomotionEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self) -> &Observations {
        let tiles: Vec<_> = (0..self.envs.len())
            .map(|i| self.curriculum.tile(i))
            .collect();
        self.for_each_env(None, |world, i, env, rows| env.reset(world, tiles[i], rows));
        if self.stagger_first_episodes {
            let max = self.world.max_steps;
            self.envs.iter_mut().for_each(|e| e.shorten_episode(max));
        }
        &self.obs
    }

    fn step(&mut self, actions: &[f32]) -> StepOut<'_> {
        let a = self.spec.action_dim;
        assert_eq!(
            actions.len(),
            a * self.envs.len(),
            "actions must be [num_envs × action_dim]"
        );
        // Phase 1: step every env.
        self.for_each_env(None, |world, i, env, rows| {
            env.flags = env.step(world, &actions[i * a..(i + 1) * a], rows);
        });
        // Phase 2: bookkeeping, in env order.
        self.episodes.clear();
        let mut any_done = false;
        for i in 0..self.envs.len() {
            let f = self.envs[i].flags;
            self.rewards[i] = f.reward;
            self.terminated[i] = f.terminated;
            self.truncated[i] = f.truncated;
            self.invalid[i] = f.invalid;
            self.done[i] = f.done();
            if !self.action_used.is_empty() {
                // The rate is the last entry of a row.
                self.action_used[(i + 1) * a - 1] = self.envs[i].rate_taken;
            }
            if !f.done() {
                continue;
            }
            any_done = true;
            self.counters.unstable_resets += f.invalid as u64;
            self.counters.terminations += f.terminated as u64;
            self.counters.time_outs += f.truncated as u64;
            if f.truncated {
                for (dst, (src, &d)) in self
                    .final_obs
                    .buffers
                    .iter_mut()
                    .zip(self.obs.buffers.iter().zip(&self.obs.dims))
                {
                    dst[i * d..(i + 1) * d].copy_from_slice(&src[i * d..(i + 1) * d]);
                }
            }
            let env = &mut self.envs[i];
            if let Some(info) = env.finished.take() {
                self.episodes.push(info);
            }
            if !f.invalid {
                self.curriculum.update(i, env.walked(), env.commanded());
            }
        }
        // Phase 3: reset finished envs (their tiles were just updated by the curriculum).
        if any_done {
            let done = std::mem::take(&mut self.done);
            let curriculum = &self.curriculum;
            let tiles: Vec<_> = (0..self.envs.len()).map(|i| curriculum.tile(i)).collect();
            self.for_each_env(Some(&done), |world, i, env, rows| {
                env.reset(world, tiles[i], rows)
            });
            self.done = done;
        }
        StepOut {
            obs: &self.obs,
            rewards: &self.rewards,
            terminated: &self.terminated,
            truncated: &self.truncated,
            invalid: &self.invalid,
            final_obs: &self.final_obs,
            episodes: &self.episodes,
            action_used: (!self.action_used.is_empty()).then_some(self.action_used.as_slice()),
        }
    }
}

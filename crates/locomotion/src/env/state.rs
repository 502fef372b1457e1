//! One env: its `MjData`, its random stream and the episode's bookkeeping; stepping and
//! resetting it. Everything here touches only this env, so envs step in parallel.

use std::sync::Arc;

use dppo_perception::ScanNoise;
use dppo_vecenv::{EpisodeEnd, EpisodeInfo};
use mujoco_rs::mujoco_c::mjtWarning;
use mujoco_rs::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::drives::Drives;
use super::episode_tally::EpisodeTally;
use super::map_scan::MapScan;
use super::sensing::{self, BaseState, ContactSummary, Data};
use super::world::World;
use crate::commands::{self, uniform};
use crate::config::{BaseHeightReference, ScanSource, TrackingVelocity};
use crate::domain_rand::{self, EpisodeDraw};
use crate::gait::{GaitClock, GaitParams};
use crate::math::{wrap_angle, yaw_quat};
use crate::observations::{self, ObsLayout, PrivilegedInputs, ProprioInputs};
use crate::rewards::{self, RewardState};
use crate::robot::config::FOOT_CLEARANCE;
use dppo_obs::velocity_window::VelocityWindow;

/// The observation rows of one env, borrowed from the batch buffers.
pub struct Rows<'a> {
    /// `proprio` row.
    pub proprio: &'a mut [f32],
    /// `history` row.
    pub history: &'a mut [f32],
    /// `scan_clean` row.
    pub scan_clean: &'a mut [f32],
    /// `scan` row.
    pub scan: &'a mut [f32],
    /// `privileged` row.
    pub privileged: &'a mut [f32],
}

/// What one env step produced.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepFlags {
    /// Reward of the step.
    pub reward: f32,
    /// Failed.
    pub terminated: bool,
    /// Timed out.
    pub truncated: bool,
    /// Simulation became unstable; drop the transition.
    pub invalid: bool,
}

impl StepFlags {
    /// The episode ended (for any reason).
    pub fn done(&self) -> bool {
        self.terminated || self.truncated || self.invalid
    }
}

/// Why an episode failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FallCause {
    /// Roll or pitch beyond `termination.max_tilt`.
    Tilt,
    /// The base below `termination.min_base_height` above the terrain.
    Height,
    /// A termination body (its MuJoCo id) touched the terrain.
    Contact(usize),
    /// The base stayed short of its commands over a stall window
    /// (`termination.stall_seconds`).
    Stall,
}

/// One env's state as a trajectory log sees it.
#[derive(Clone, Debug, PartialEq)]
pub struct Probe {
    /// Base position (world, m).
    pub pos: [f64; 3],
    /// Base roll, pitch, yaw (rad).
    pub rpy: [f64; 3],
    /// Measured `(vx, vy, ωz)` in the yaw frame.
    pub velocity: [f64; 3],
    /// Commanded `(vx, vy, ωz)`.
    pub command: [f64; 3],
    /// Contact force of each foot, in body weights.
    pub foot_force: Vec<f64>,
    /// The gait's expected stance indicator of each foot, `E[I_stance]` in `[0, 1]`.
    pub expected_stance: Vec<f64>,
    /// Gait phase φ ∈ [0, 1).
    pub phase: f64,
    /// Rate the gait clock runs at (1 unless the policy sets it, `env.gait.phase_rate_action`).
    pub phase_rate: f64,
    /// Planar distance from the spawn point (m).
    pub distance: f64,
    /// Joint positions, policy order (rad).
    pub q: Vec<f64>,
    /// PD targets of the last action, policy order (rad).
    pub target: Vec<f64>,
}

/// Episode extras with the mean absolute tracking error of vx, vy (m/s) and ωz (rad/s).
pub const TRACKING_ERROR_NAMES: [&str; 3] = [
    "tracking_error_vx",
    "tracking_error_vy",
    "tracking_error_yaw",
];

/// One env.
pub struct EnvState {
    data: Data,
    model_variant: usize,
    rng: ChaCha8Rng,
    draw: EpisodeDraw,
    /// Curriculum tile `(level, column)` of this episode.
    pub tile: (usize, usize),
    spawn: [f64; 2],
    /// The episode's running sums (shortened by [`EnvState::shorten_episode`]).
    tally: EpisodeTally,
    command: [f64; 3],
    /// A command that replaces every draw (evaluation, play).
    pinned_command: Option<[f64; 3]>,
    /// A spawn heading (rad) that replaces every draw (play).
    pinned_heading: Option<f64>,
    steps_to_resample: usize,
    gait: GaitClock,
    /// Actions, PD targets and commanded torques.
    drives: Drives,
    q: Vec<f64>,
    qd: Vec<f64>,
    last_qd: Vec<f64>,
    dq: Vec<f64>,
    tau: Vec<f64>,
    qd_noisy: Vec<f64>,
    /// Base velocity over the last gait cycle.
    velocity_window: VelocityWindow,
    last_push: [f64; 2],
    since_push: f64,
    /// Pushes this episode.
    pushes: usize,
    /// This episode's offset of each joint's position reading (rad; empty without
    /// `env.domain_rand.encoder_offset`).
    encoder_offset: Vec<f64>,
    scan_noise: ScanNoise,
    /// The camera and elevation map behind `scan` (with `env.perception.source =
    /// "elevation-map"`).
    map_scan: Option<MapScan>,
    scan_points: Vec<[f64; 2]>,
    scan_heights: Vec<f32>,
    frame: Vec<f32>,
    foot_speed: Vec<f64>,
    foot_yaw: Vec<f64>,
    /// Lowest point of each foot above the terrain under it; filled only when a reward reads it.
    foot_clearance: Vec<f64>,
    /// Height range of the terrain under each foot, when the `feet_edge` term reads it.
    foot_terrain_range: Vec<f64>,
    /// Contact force per foot in body weights (from the last `sense`).
    foot_force_bw: Vec<f64>,
    /// Base height above the terrain under it (from the last `sense`).
    base_height: f64,
    contacts: ContactSummary,
    warnings: [i32; mjtWarning::mjNWARNING as usize],
    /// The episode that ended on the last step, if any.
    pub finished: Option<EpisodeInfo>,
    /// What the last step produced.
    pub flags: StepFlags,
    /// The last step's phase-rate action set the clock's rate (false where the rate was held,
    /// `env.gait.phase_rate_per_swing`); unused without the action.
    pub rate_taken: bool,
    /// Index of this env in the batch.
    pub env_id: usize,
}

impl EnvState {
    /// A new env over variant 0; call [`reset`](Self::reset) before stepping.
    pub fn new(world: &World, env_id: usize, seed: u64) -> Self {
        let nj = world.index.joints.len();
        let nf = world.index.feet.len();
        let layout = world.layout;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(env_id as u64 + 1);
        let data = MjData::new(world.variants[0].model.clone());
        Self {
            data,
            model_variant: 0,
            rng,
            draw: EpisodeDraw {
                variant: 0,
                motor_strength: vec![1.0; nj],
                latency_steps: 0,
                steps_to_push: usize::MAX,
            },
            tile: (0, 0),
            spawn: [0.0; 2],
            tally: EpisodeTally::new(world.max_steps),
            command: [0.0; 3],
            pinned_command: None,
            pinned_heading: None,
            steps_to_resample: 0,
            gait: GaitClock::new(GaitParams {
                cycle_time: 1.0,
                swing_ratio: 0.4,
            }),
            drives: Drives::new(&world.q_default),
            q: vec![0.0; nj],
            qd: vec![0.0; nj],
            last_qd: vec![0.0; nj],
            dq: vec![0.0; nj],
            tau: vec![0.0; nj],
            qd_noisy: vec![0.0; nj],
            velocity_window: VelocityWindow::new(world.max_cycle_steps),
            last_push: [0.0; 2],
            since_push: 1e3,
            pushes: 0,
            encoder_offset: Vec::new(),
            scan_noise: ScanNoise::default(),
            map_scan: (world.cfg.perception.source == ScanSource::ElevationMap).then(|| {
                MapScan::new(
                    world,
                    seed ^ (env_id as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
                )
                .expect("LocomotionEnv::new checked the camera")
            }),
            scan_points: vec![[0.0; 2]; layout.dots],
            scan_heights: vec![0.0; layout.dots],
            frame: vec![0.0; layout.proprio()],
            foot_speed: vec![0.0; nf],
            foot_yaw: vec![0.0; nf],
            foot_clearance: Vec::new(),
            foot_terrain_range: Vec::new(),
            foot_force_bw: vec![0.0; nf],
            base_height: 0.0,
            contacts: ContactSummary {
                foot_force: vec![0.0; nf],
                ..Default::default()
            },
            warnings: [0; mjtWarning::mjNWARNING as usize],
            finished: None,
            flags: StepFlags::default(),
            rate_taken: true,
            env_id,
        }
    }

    /// Re-seeds this env's random stream (stream = env index, as at construction).
    pub fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.rng.set_stream(self.env_id as u64 + 1);
    }

    /// The env's `MjData` (for viewers, tests and benchmarks).
    pub fn data(&self) -> &MjData<Arc<MjModel>> {
        &self.data
    }

    /// Mutable access to the `MjData` (tests place the robot by hand).
    pub fn data_mut(&mut self) -> &mut MjData<Arc<MjModel>> {
        &mut self.data
    }

    /// The current command.
    pub fn command(&self) -> [f64; 3] {
        self.command
    }

    /// Overrides the command (evaluation, play, tests); it stays until the next resample.
    pub fn set_command(&mut self, c: [f64; 3]) {
        self.command = c;
    }

    /// Makes `c` the command of every episode from the next reset on, in place of the config's
    /// draws (which are still made, so the env's random stream does not change); `None` undoes it.
    pub fn pin_command(&mut self, c: Option<[f64; 3]>) {
        self.pinned_command = c;
    }

    /// Makes `yaw` (rad, 0 faces +x, the level axis) the spawn heading from the next reset on;
    /// `None` goes back to random headings. The draw is still made, as for [`Self::pin_command`].
    pub fn pin_heading(&mut self, yaw: Option<f64>) {
        self.pinned_heading = yaw;
    }

    /// This episode's randomisation.
    pub fn draw(&self) -> &EpisodeDraw {
        &self.draw
    }

    /// The gait clock.
    pub fn gait(&self) -> &GaitClock {
        &self.gait
    }

    /// Puts this episode's gait clock at `phase` (cycles, wrapped into `[0, 1)`), its rate and
    /// parameters unchanged: for a runtime that keeps its own clock, as the robot-side
    /// controller does from phase 0, so that the env's gait rewards and its decoding of the
    /// phase-rate action run on the clock the policy reads.
    pub fn set_gait_phase(&mut self, phase: f64) {
        self.gait.phase = phase.rem_euclid(1.0);
    }

    /// What a trajectory log records of this env now (after a step or a reset).
    pub fn probe(&self, world: &World) -> Probe {
        let base = sensing::base_state(&self.data, &world.index);
        let expected_stance = world
            .cfg
            .gait
            .leg_offsets
            .iter()
            .map(|&o| self.gait.expected_indicators(&world.vm, o).1)
            .collect();
        Probe {
            pos: base.pos,
            rpy: base.rpy,
            velocity: base.yaw_frame_vel,
            command: self.command,
            foot_force: self.foot_force_bw.clone(),
            expected_stance,
            phase: self.gait.phase,
            phase_rate: self.gait.rate,
            distance: self.tally.distance_walked,
            q: world
                .index
                .joints
                .iter()
                .map(|j| self.data.qpos()[j.qpos])
                .collect(),
            target: self.drives.target.clone(),
        }
    }

    /// Starts a new episode on tile `tile` and writes its first observations.
    pub fn reset(&mut self, world: &World, tile: (usize, usize), rows: Rows<'_>) {
        let cfg = &world.cfg;
        let nj = world.index.joints.len();
        self.draw = domain_rand::draw(
            &cfg.domain_rand,
            world.variants.len(),
            nj,
            world.dt,
            &mut self.rng,
        );
        if self.draw.variant != self.model_variant {
            self.data
                .swap_model(world.variants[self.draw.variant].model.clone());
            self.model_variant = self.draw.variant;
        }
        self.data.reset();
        self.tile = tile;

        let center = world.terrain.tile_center(tile.0, tile.1);
        self.spawn = [
            center[0] + uniform(&mut self.rng, [-0.5, 0.5]),
            center[1] + uniform(&mut self.rng, [-0.5, 0.5]),
        ];
        let drawn = uniform(&mut self.rng, [-std::f64::consts::PI, std::f64::consts::PI]);
        let yaw = self.pinned_heading.unwrap_or(drawn);
        let ground = world
            .terrain
            .field()
            .height_at(self.spawn[0], self.spawn[1]);
        {
            let idx = &world.index;
            let qpos = self.data.qpos_mut();
            let a = idx.base_qpos;
            qpos[a..a + 3].copy_from_slice(&[
                self.spawn[0],
                self.spawn[1],
                ground + world.base_init_height.unwrap_or(1.0),
            ]);
            qpos[a + 3..a + 7].copy_from_slice(&yaw_quat(yaw));
            let dr = &cfg.domain_rand;
            let extra = if dr.enabled { dr.init_joint_noise } else { 0.0 };
            for (i, j) in idx.joints.iter().enumerate() {
                let mut q = world.q_default[i] * uniform(&mut self.rng, [0.9, 1.1]);
                if extra > 0.0 {
                    q += uniform(&mut self.rng, [-extra, extra]);
                }
                qpos[j.qpos] = q.clamp(j.range[0], j.range[1]);
            }
            for j in &idx.held {
                qpos[j.qpos] = j.default;
            }
        }
        self.data.qvel_mut().iter_mut().for_each(|v| *v = 0.0);
        if world.base_init_height.is_none() {
            self.place_feet_above_ground(world);
        }
        self.drives.reset(&world.q_default);
        // Controls that hold the default pose, for `forward` and the first sub-step; the first
        // observation still reads no commanded torque.
        self.drives.apply(
            &mut self.data,
            &world.index,
            0,
            self.draw.latency_steps,
            cfg.decimation,
            &self.draw.motor_strength,
            &world.variants[self.draw.variant],
        );
        self.drives.applied.iter_mut().for_each(|a| *a = 0.0);
        self.data.forward();
        self.warnings = warning_counts(&self.data);

        let g = &cfg.gait;
        self.gait = GaitClock::new(GaitParams {
            cycle_time: uniform(&mut self.rng, g.cycle_time),
            swing_ratio: uniform(&mut self.rng, g.swing_ratio),
        });
        self.gait.phase = self.rng.random::<f64>();
        self.velocity_window
            .reset((self.gait.params.cycle_time / world.dt).round() as usize);

        let drawn = commands::sample(&cfg.commands, &mut self.rng);
        self.command = self.pinned_command.unwrap_or(drawn);
        self.steps_to_resample = resample_steps(world);
        self.last_qd.iter_mut().for_each(|a| *a = 0.0);
        self.last_push = [0.0; 2];
        self.since_push = 1e3;
        self.pushes = 0;
        let dr = &cfg.domain_rand;
        self.encoder_offset.clear();
        if dr.enabled && dr.encoder_offset > 0.0 {
            let e = dr.encoder_offset;
            self.encoder_offset
                .extend((0..nj).map(|_| uniform(&mut self.rng, [-e, e])));
        }
        self.scan_noise.reset(&cfg.scan_noise, &mut self.rng);
        if let Some(m) = &mut self.map_scan {
            m.reset(self.spawn[0], self.spawn[1]);
        }
        self.tally = EpisodeTally::new(world.max_steps);
        self.tally.stall_origin = self.spawn;

        let base = self.sense(world);
        self.write_observations(world, &base, rows, true);
    }

    /// Planar distance walked from the spawn point this episode (for the curriculum).
    pub fn walked(&self) -> f64 {
        self.tally.distance_walked
    }

    /// This episode's offset of each joint's position reading (rad, policy order; empty
    /// without `env.domain_rand.encoder_offset`).
    pub fn encoder_offset(&self) -> &[f64] {
        &self.encoder_offset
    }

    /// Env steps taken in the current episode (0 right after a reset): how a runtime that
    /// drives the env from outside, such as a robot-side controller, sees that an episode
    /// began (`finished` is taken by the vector env within the step that ends an episode).
    pub fn episode_steps(&self) -> usize {
        self.tally.step
    }

    /// Distance the commands asked for this episode (for the curriculum).
    pub fn commanded(&self) -> f64 {
        self.tally.commanded_distance
    }

    /// Lets the current episode time out after a uniformly drawn `1..=max_steps` steps instead of
    /// `max_steps` (drawn from the env's own generator).
    pub fn shorten_episode(&mut self, max_steps: usize) {
        self.tally.time_limit = self.rng.random_range(1..=max_steps.max(1));
    }

    /// Shifts the base vertically so that the lowest foot point of the pose in `qpos` is
    /// [`FOOT_CLEARANCE`] above the terrain beneath it.
    fn place_feet_above_ground(&mut self, world: &World) {
        self.data.kinematics();
        let field = world.terrain.field();
        let clearance = world
            .index
            .feet
            .iter()
            .map(|f| sensing::foot_clearance(&self.data, &f.geoms, field))
            .fold(f64::INFINITY, f64::min);
        if clearance.is_finite() {
            let z = world.index.base_qpos + 2;
            self.data.qpos_mut()[z] += FOOT_CLEARANCE - clearance;
        }
    }

    /// Applies `action` (one row, policy order) for one env step.
    pub fn step(&mut self, world: &World, action: &[f32], rows: Rows<'_>) -> StepFlags {
        let cfg = &world.cfg;
        self.rate_taken = self
            .drives
            .set_action(action, &world.decoder, &mut self.gait);
        self.maybe_push(world);
        for sub in 0..cfg.decimation {
            self.drives.apply(
                &mut self.data,
                &world.index,
                sub,
                self.draw.latency_steps,
                cfg.decimation,
                &self.draw.motor_strength,
                &world.variants[self.draw.variant],
            );
            self.data.step();
        }
        if self.unstable() {
            self.finished = Some(self.episode_info(world, EpisodeEnd::Unstable));
            return StepFlags {
                invalid: true,
                ..Default::default()
            };
        }

        let idx = &world.index;
        let base = self.sense(world);
        sensing::feet(&self.data, idx, &mut self.foot_speed, &mut self.foot_yaw);
        if rewards::needs(&cfg.rewards, rewards::Needs::FootClearance) {
            let field = world.terrain.field();
            self.foot_clearance.clear();
            self.foot_clearance.extend(
                idx.feet
                    .iter()
                    .map(|f| sensing::foot_clearance(&self.data, &f.geoms, field)),
            );
        }
        if rewards::needs(&cfg.rewards, rewards::Needs::FootTerrainRange) {
            let field = world.terrain.field();
            self.foot_terrain_range.clear();
            self.foot_terrain_range.extend(idx.feet.iter().map(|f| {
                sensing::foot_terrain_range(&self.data, &f.geoms, field, rewards::EDGE_REACH)
            }));
        }
        self.gait.advance(world.dt, &cfg.gait.leg_offsets);
        self.tally.step += 1;
        self.since_push += world.dt;
        self.velocity_window.push(base.yaw_frame_vel);
        let commanded = self.command[0].hypot(self.command[1]) * world.dt;
        self.tally.commanded_distance += commanded;
        let stall = &cfg.termination;
        let stalled = stall.stall_seconds > 0.0
            && self.tally.stalled(
                [base.pos[0], base.pos[1]],
                commanded,
                ((stall.stall_seconds / world.dt).round() as usize).max(1),
                stall.stall_fraction,
            );
        self.tally.distance_walked =
            (base.pos[0] - self.spawn[0]).hypot(base.pos[1] - self.spawn[1]);
        self.tally.max_distance = self.tally.max_distance.max(self.tally.distance_walked);
        if self.contacts.excused_touch && self.tally.max_distance_at_excused_touch.is_none() {
            self.tally.max_distance_at_excused_touch = Some(self.tally.max_distance);
        }

        let base_height = self.base_height;
        let reward_base_height = match cfg.rewards.base_height_reference {
            BaseHeightReference::Terrain => base_height,
            BaseHeightReference::Feet => {
                base.pos[2]
                    - sensing::sole_level(
                        &self.data,
                        &idx.feet,
                        &self.foot_force_bw,
                        cfg.rewards.contact_threshold,
                    )
            }
        };
        let torso_yaw = match idx.torso_yaw {
            Some(j) => self.q[j],
            None => wrap_angle(base.rpy[2] - mean_angle(&self.foot_yaw)),
        };
        let terms = rewards::compute(
            &cfg.rewards,
            &world.vm,
            &RewardState {
                command: self.command,
                velocity: match cfg.rewards.tracking_velocity {
                    TrackingVelocity::Instant => base.yaw_frame_vel,
                    TrackingVelocity::CycleMean => self.velocity_window.mean(),
                },
                lin_vel_z: base.lin_vel_world[2],
                ang_vel_xy: [base.ang_vel_body[0], base.ang_vel_body[1]],
                roll_pitch: [base.rpy[0], base.rpy[1]],
                torso_yaw,
                base_height: reward_base_height,
                action: &self.drives.action,
                last_action: &self.drives.last_action,
                q: &self.q,
                qd: &self.qd,
                last_qd: &self.last_qd,
                q_default: &world.q_default,
                soft_limits: &world.soft_limits,
                torques: &self.tau,
                arm_joints: &idx.arm_joints,
                foot_force: &self.foot_force_bw,
                foot_speed: &self.foot_speed,
                foot_clearance: &self.foot_clearance,
                foot_terrain_range: &self.foot_terrain_range,
                collisions: self.contacts.penalised,
                gait: &self.gait,
                leg_offsets: &cfg.gait.leg_offsets,
                swing_reference: &idx.swing_reference,
                dt: world.dt,
            },
        );
        let t = &cfg.termination;
        self.tally.fall = if let Some(body) = self.contacts.terminating {
            Some(FallCause::Contact(body))
        } else if base.rpy[0].abs() > t.max_tilt || base.rpy[1].abs() > t.max_tilt {
            Some(FallCause::Tilt)
        } else if base_height < t.min_base_height {
            Some(FallCause::Height)
        } else if stalled {
            Some(FallCause::Stall)
        } else {
            None
        };
        let t = &mut self.tally;
        let terminated = t.fall.is_some();
        t.out_of_bounds = world.out_of_bounds(base.pos);
        let truncated = !terminated && (t.step >= t.time_limit || t.out_of_bounds);
        let mut reward = terms.total(&cfg.rewards, world.dt);
        if terminated {
            reward += cfg.rewards.termination;
        }
        let errors: [f64; 3] =
            std::array::from_fn(|i| (self.command[i] - base.yaw_frame_vel[i]).abs());
        self.tally.add(reward, &terms.values, world.dt, errors);

        self.steps_to_resample -= 1;
        if self.steps_to_resample == 0 {
            let drawn = commands::sample(&cfg.commands, &mut self.rng);
            self.command = self.pinned_command.unwrap_or(drawn);
            self.steps_to_resample = resample_steps(world);
        }
        self.write_observations(world, &base, rows, false);
        self.last_qd.copy_from_slice(&self.qd);
        if terminated || truncated {
            let end = if terminated {
                EpisodeEnd::Terminated
            } else {
                EpisodeEnd::TimeOut
            };
            self.finished = Some(self.episode_info(world, end));
        }
        StepFlags {
            reward: reward as f32,
            terminated,
            truncated,
            invalid: false,
        }
    }

    /// Reads the base, the joints, the contacts, the feet's forces and the base's height above
    /// the terrain from the current MuJoCo state, once per step.
    fn sense(&mut self, world: &World) -> BaseState {
        let idx = &world.index;
        sensing::joint_state(
            &self.data,
            idx,
            &self.drives.applied,
            &mut self.q,
            &mut self.qd,
            &mut self.tau,
        );
        sensing::contacts(
            &self.data,
            idx,
            &world.roles,
            world.cfg.termination.contact_force,
            &mut self.contacts,
        );
        let base = sensing::base_state(&self.data, idx);
        for (bw, f) in self.foot_force_bw.iter_mut().zip(&self.contacts.foot_force) {
            *bw = f / world.body_weight;
        }
        self.base_height = base.pos[2] - world.terrain.field().height_at(base.pos[0], base.pos[1]);
        base
    }

    fn maybe_push(&mut self, world: &World) {
        if self.draw.steps_to_push == usize::MAX {
            return;
        }
        self.draw.steps_to_push -= 1;
        if self.draw.steps_to_push > 0 {
            return;
        }
        let dr = &world.cfg.domain_rand;
        if dr.max_pushes > 0 && self.pushes >= dr.max_pushes {
            self.draw.steps_to_push = usize::MAX;
            return;
        }
        let a = world.index.base_qpos + 3;
        let [w, x, y, z] = [0, 1, 2, 3].map(|k| self.data.qpos()[a + k]);
        let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
        let p = domain_rand::push(dr, yaw, &mut self.rng);
        self.pushes += 1;
        let d = world.index.base_dof;
        let qvel = self.data.qvel_mut();
        qvel[d] += p[0];
        qvel[d + 1] += p[1];
        self.last_push = p;
        self.since_push = 0.0;
        self.draw.steps_to_push = domain_rand::push_interval(dr, world.dt, &mut self.rng);
    }

    fn unstable(&mut self) -> bool {
        let now = warning_counts(&self.data);
        let warned = now != self.warnings;
        self.warnings = now;
        let bad = |v: &[f64]| v.iter().any(|x| !x.is_finite() || x.abs() > 1e4);
        warned || bad(self.data.qpos()) || bad(self.data.qvel())
    }

    fn episode_info(&self, world: &World, end: EpisodeEnd) -> EpisodeInfo {
        self.tally.info(world, self.env_id, self.tile.0, end)
    }

    fn write_observations(&mut self, world: &World, base: &BaseState, rows: Rows<'_>, reset: bool) {
        let cfg = &world.cfg.observations;
        let n = cfg.noise_level;
        let rng = &mut self.rng;
        let mut noisy = |v: [f64; 3], amp: f64| v.map(|x| x + n * amp * uniform(rng, [-1.0, 1.0]));
        let ang_vel = noisy(base.ang_vel_body, cfg.noise_ang_vel);
        let gravity = noisy(base.gravity, cfg.noise_gravity);
        for i in 0..self.q.len() {
            self.dq[i] = self.q[i] - world.q_default[i]
                + n * cfg.noise_dof_pos * uniform(&mut self.rng, [-1.0, 1.0]);
        }
        for (dq, off) in self.dq.iter_mut().zip(&self.encoder_offset) {
            *dq += off;
        }
        // Noisy q̇ goes into its own buffer: the clean q̇ is needed for the next step's rewards.
        for i in 0..self.qd.len() {
            self.qd_noisy[i] =
                self.qd[i] + n * cfg.noise_dof_vel * uniform(&mut self.rng, [-1.0, 1.0]);
        }
        let avg = self.velocity_window.mean();
        observations::write_proprio(
            cfg,
            &ProprioInputs {
                ang_vel,
                gravity,
                command: self.command,
                dq: &self.dq,
                qd: &self.qd_noisy,
                action: &self.drives.action,
                avg_vel: avg,
                phase: self.gait.phase,
                swing_ratio: self.gait.params.swing_ratio,
                cycle_time: self.gait.effective_cycle_time(),
            },
            &mut self.frame,
        );
        rows.proprio.copy_from_slice(&self.frame);
        if reset {
            observations::fill_history(rows.history, &self.frame);
        } else {
            observations::push_history(rows.history, &self.frame);
        }

        world
            .grid
            .world_points(base.pos[0], base.pos[1], base.rpy[2], &mut self.scan_points);
        world
            .terrain
            .field()
            .heights_at(&self.scan_points, &mut self.scan_heights);
        observations::write_scan(cfg, base.pos[2], &self.scan_heights, rows.scan_clean);
        match &mut self.map_scan {
            Some(m) => {
                m.update(
                    &mut self.data,
                    world.terrain.field(),
                    [base.pos[0], base.pos[1]],
                    world.dt,
                );
                // Unknown ground reads as the level of the feet.
                let feet = (base.pos[2] - world.cfg.rewards.base_height_target) as f32;
                m.sample(&self.scan_points, feet, &mut self.scan_heights);
                observations::write_scan(cfg, base.pos[2], &self.scan_heights, rows.scan);
            }
            None => self.scan_noise.apply(
                &world.cfg.scan_noise,
                rows.scan_clean,
                rows.scan,
                &mut self.rng,
            ),
        }

        let variant = &world.variants[self.draw.variant];
        observations::write_privileged(
            cfg,
            &PrivilegedInputs {
                lin_vel: base.lin_vel_body,
                friction: variant.friction,
                added_mass: variant.added_mass,
                motor_strength: &self.draw.motor_strength,
                foot_force: &self.foot_force_bw,
                push: self.last_push,
                since_push: self.since_push,
                base_height: self.base_height,
            },
            rows.privileged,
        );
    }
}

/// Row widths of the five observation groups, in buffer order.
pub fn row_dims(layout: &ObsLayout) -> [usize; 5] {
    [
        layout.proprio(),
        layout.history(),
        layout.dots,
        layout.dots,
        layout.privileged(),
    ]
}

/// MuJoCo's count of each warning so far: a count that grows during a step means the
/// simulation went wrong (the step is then marked unstable).
fn warning_counts(data: &Data) -> [i32; mjtWarning::mjNWARNING as usize] {
    data.ffi().warning.each_ref().map(|w| w.number)
}

fn resample_steps(world: &World) -> usize {
    ((world.cfg.commands.resample_time_s / world.dt).round() as usize).max(1)
}

fn mean_angle(a: &[f64]) -> f64 {
    let (s, c) = a
        .iter()
        .fold((0.0, 0.0), |(s, c), x| (s + x.sin(), c + x.cos()));
    s.atan2(c)
}

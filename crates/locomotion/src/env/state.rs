//! One env: its simulation, its task and its sensors (one module each), the random stream they
//! all draw from, in a fixed order, and the step and reset that run them. Everything here
//! touches only this env, so envs step in parallel.

use std::sync::Arc;

use dppo_vecenv::{EpisodeEnd, EpisodeInfo};
use mujoco_rs::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::readout;
use super::sensors::Sensors;
use super::simulation::Simulation;
use super::task::Task;
use super::world::World;
use crate::domain_rand::EpisodeDraw;
use crate::gait::GaitClock;
use crate::observations::ObsLayout;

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
    /// World position of each foot's body (m).
    pub foot_pos: Vec<[f64; 3]>,
    /// Height of each foot's lowest point above the terrain under it (m; over a riser, the
    /// step it is about to hit).
    pub foot_clearance: Vec<f64>,
    /// Distance (m) from each foot along the base's heading to the riser of the next step up
    /// (terrain 3 cm above the foot's), `NaN` beyond 0.5 m.
    pub foot_riser_ahead: Vec<f64>,
    /// A body that `env.termination.penalise_only` excuses (a shank) touches the terrain: the
    /// strict rule would have ended the episode here.
    pub excused_touch: bool,
    /// Which of them, in the order of `env.termination.penalise_only`.
    pub excused_touching: Vec<bool>,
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
    sim: Simulation,
    task: Task,
    sensors: Sensors,
    /// The one random stream of this env; reset and step draw from it in a fixed order.
    rng: ChaCha8Rng,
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
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(env_id as u64 + 1);
        Self {
            sim: Simulation::new(world),
            task: Task::new(world),
            sensors: Sensors::new(world, env_id, seed),
            rng,
            finished: None,
            flags: StepFlags::default(),
            rate_taken: true,
            env_id,
        }
    }

    /// Re-seeds this env's random streams (stream = env index, as at construction), the
    /// perception's own one (the depth camera's noise) included.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.rng.set_stream(self.env_id as u64 + 1);
        self.sensors.reseed(self.env_id, seed);
    }

    /// The env's `MjData` (for viewers, tests and benchmarks).
    pub fn data(&self) -> &MjData<Arc<MjModel>> {
        &self.sim.data
    }

    /// Mutable access to the `MjData` (tests place the robot by hand).
    pub fn data_mut(&mut self) -> &mut MjData<Arc<MjModel>> {
        &mut self.sim.data
    }

    /// The current command.
    pub fn command(&self) -> [f64; 3] {
        self.task.command
    }

    /// Overrides the command (evaluation, play, tests); it stays until the next resample.
    pub fn set_command(&mut self, c: [f64; 3]) {
        self.task.command = c;
    }

    /// Makes `c` the command of every episode from the next reset on, in place of the config's
    /// draws (which are still made, so the env's random stream does not change); `None` undoes it.
    pub fn pin_command(&mut self, c: Option<[f64; 3]>) {
        self.task.pinned_command = c;
    }

    /// Makes `yaw` (rad, 0 faces +x, the level axis) the spawn heading from the next reset on;
    /// `None` goes back to random headings. The draw is still made, as for [`Self::pin_command`].
    pub fn pin_heading(&mut self, yaw: Option<f64>) {
        self.task.pinned_heading = yaw;
    }

    /// This episode's randomisation.
    pub fn draw(&self) -> &EpisodeDraw {
        &self.sim.draw
    }

    /// The gait clock.
    pub fn gait(&self) -> &GaitClock {
        &self.task.gait
    }

    /// Puts this episode's gait clock at `phase` (cycles, wrapped into `[0, 1)`), its rate and
    /// parameters unchanged: for a runtime that keeps its own clock, as the robot-side
    /// controller does from phase 0, so that the env's gait rewards and its decoding of the
    /// phase-rate action run on the clock the policy reads.
    pub fn set_gait_phase(&mut self, phase: f64) {
        self.task.gait.phase = phase.rem_euclid(1.0);
    }

    /// What a trajectory log records of this env now (after a step or a reset).
    pub fn probe(&self, world: &World) -> Probe {
        let base = readout::base_state(&self.sim.data, &world.index);
        let gait = &self.task.gait;
        let expected_stance = world
            .cfg
            .gait
            .leg_offsets
            .iter()
            .map(|&o| gait.expected_indicators(&world.vm, o).1)
            .collect();
        Probe {
            pos: base.pos,
            rpy: base.rpy,
            velocity: base.yaw_frame_vel,
            command: self.task.command,
            foot_force: self.sim.foot_force_bw.clone(),
            foot_pos: world
                .index
                .feet
                .iter()
                .map(|f| self.sim.data.xpos()[f.body])
                .collect(),
            foot_clearance: world
                .index
                .feet
                .iter()
                .map(|f| readout::foot_clearance(&self.sim.data, &f.geoms, world.terrain.field()))
                .collect(),
            foot_riser_ahead: world
                .index
                .feet
                .iter()
                .map(|f| {
                    let p = self.sim.data.xpos()[f.body];
                    readout::riser_ahead(
                        world.terrain.field(),
                        [p[0], p[1]],
                        base.rpy[2],
                        0.03,
                        0.5,
                    )
                })
                .collect(),
            excused_touch: self.sim.contacts.excused_touch,
            excused_touching: {
                let touching = readout::excused_touching(
                    &self.sim.data,
                    &world.index,
                    &world.roles,
                    world.cfg.termination.contact_force,
                );
                world
                    .cfg
                    .termination
                    .penalise_only
                    .iter()
                    .map(|name| touching.iter().any(|&b| world.body_names[b] == *name))
                    .collect()
            },
            expected_stance,
            phase: gait.phase,
            phase_rate: gait.rate,
            distance: self.task.tally.distance_walked,
            q: world
                .index
                .joints
                .iter()
                .map(|j| self.sim.data.qpos()[j.qpos])
                .collect(),
            target: self.sim.drives.target.clone(),
        }
    }

    /// Starts a new episode on tile `tile` and writes its first observations.
    pub fn reset(&mut self, world: &World, tile: (usize, usize), rows: Rows<'_>) {
        // The order of the draws is the env's random stream: changing it changes every run.
        let rng = &mut self.rng;
        self.sim.draw_episode(world, rng);
        let yaw = self.task.spawn(world, tile, rng);
        self.sim.place(world, self.task.spawn, yaw, rng);
        self.task.start(world, yaw, rng);
        self.sensors.reset(world, self.task.spawn, rng);
        self.sim.sense(world);
        self.sensors
            .write(world, &mut self.sim, &self.task, rows, true, rng);
    }

    /// Planar distance walked from the spawn point this episode (for the curriculum).
    pub fn walked(&self) -> f64 {
        self.task.tally.distance_walked
    }

    /// This episode's offset of each joint's position reading (rad, policy order; empty
    /// without `env.domain_rand.encoder_offset`).
    pub fn encoder_offset(&self) -> &[f64] {
        &self.sensors.encoder_offset
    }

    /// Env steps taken in the current episode (0 right after a reset): how a runtime that
    /// drives the env from outside, such as a robot-side controller, sees that an episode
    /// began (`finished` is taken by the vector env within the step that ends an episode).
    pub fn episode_steps(&self) -> usize {
        self.task.tally.step
    }

    /// Distance the commands asked for this episode (for the curriculum).
    pub fn commanded(&self) -> f64 {
        self.task.tally.commanded_distance
    }

    /// Curriculum tile `(level, column)` of this episode.
    pub fn tile(&self) -> (usize, usize) {
        self.task.tile
    }

    /// Lets the current episode time out after a uniformly drawn `1..=max_steps` steps instead of
    /// `max_steps` (drawn from the env's own generator).
    pub fn shorten_episode(&mut self, max_steps: usize) {
        self.task.tally.time_limit = self.rng.random_range(1..=max_steps.max(1));
    }

    /// Applies `action` (one row, policy order) for one env step.
    pub fn step(&mut self, world: &World, action: &[f32], rows: Rows<'_>) -> StepFlags {
        let rng = &mut self.rng;
        self.rate_taken = self.sim.take_action(world, action, &mut self.task.gait);
        if !self.sim.step(world, rng) {
            self.finished = Some(self.episode_info(world, EpisodeEnd::Unstable));
            return StepFlags {
                invalid: true,
                ..Default::default()
            };
        }
        self.sim.sense(world);
        self.sim.sense_feet(world);
        let outcome = self.task.score(world, &self.sim, rng);
        self.sensors
            .write(world, &mut self.sim, &self.task, rows, false, rng);
        if outcome.terminated || outcome.truncated {
            let end = if outcome.terminated {
                EpisodeEnd::Terminated
            } else {
                EpisodeEnd::TimeOut
            };
            self.finished = Some(self.episode_info(world, end));
        }
        StepFlags {
            reward: outcome.reward as f32,
            terminated: outcome.terminated,
            truncated: outcome.truncated,
            invalid: false,
        }
    }

    fn episode_info(&self, world: &World, end: EpisodeEnd) -> EpisodeInfo {
        self.task.episode_info(world, self.env_id, end)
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

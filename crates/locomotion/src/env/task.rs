//! The task one env poses its robot: where an episode starts (the curriculum tile, spawn and
//! heading), the velocity commands, the gait clock, the rewards, the terminations and the
//! episode's running sums. It reads the simulation; it never steps it.

use dppo_obs::velocity_window::VelocityWindow;
use dppo_vecenv::{EpisodeEnd, EpisodeInfo};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::episode_tally::EpisodeTally;
use super::readout;
use super::simulation::Simulation;
use super::world::World;
use crate::commands::{self, uniform};
use crate::config::{BaseHeightReference, TrackingVelocity};
use crate::gait::{GaitClock, GaitParams};
use crate::math::wrap_angle;
use crate::rewards::{self, RewardState};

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

/// How one step went for the task.
pub(super) struct Outcome {
    pub(super) reward: f64,
    pub(super) terminated: bool,
    pub(super) truncated: bool,
}

/// One env's task state.
pub(super) struct Task {
    /// Curriculum tile `(level, column)` of this episode.
    pub(super) tile: (usize, usize),
    pub(super) spawn: [f64; 2],
    /// The episode's running sums.
    pub(super) tally: EpisodeTally,
    pub(super) command: [f64; 3],
    /// A command that replaces every draw (evaluation, play).
    pub(super) pinned_command: Option<[f64; 3]>,
    /// A spawn heading (rad) that replaces every draw (play).
    pub(super) pinned_heading: Option<f64>,
    /// The heading the yaw-rate command steers to (`env.commands.heading`).
    heading_target: f64,
    /// The yaw-rate command follows [`Self::heading_target`] (heading commands, and neither a
    /// standing command nor a pinned yaw rate).
    steered: bool,
    steps_to_resample: usize,
    pub(super) gait: GaitClock,
    /// Base velocity over the last gait cycle.
    pub(super) velocity_window: VelocityWindow,
    /// Joint velocities of the previous step (for the joint-acceleration penalty).
    last_qd: Vec<f64>,
}

impl Task {
    /// A task with no episode begun.
    pub(super) fn new(world: &World) -> Self {
        Self {
            tile: (0, 0),
            spawn: [0.0; 2],
            tally: EpisodeTally::new(world.max_steps),
            command: [0.0; 3],
            pinned_command: None,
            pinned_heading: None,
            heading_target: 0.0,
            steered: false,
            steps_to_resample: 0,
            gait: GaitClock::new(GaitParams {
                cycle_time: 1.0,
                swing_ratio: 0.4,
            }),
            velocity_window: VelocityWindow::new(world.max_cycle_steps),
            last_qd: vec![0.0; world.index.joints.len()],
        }
    }

    /// Starts an episode on `tile`: draws the spawn point (within ±0.5 m of the tile's centre)
    /// and the heading, and returns the heading (the pinned one where set).
    pub(super) fn spawn(
        &mut self,
        world: &World,
        tile: (usize, usize),
        rng: &mut ChaCha8Rng,
    ) -> f64 {
        self.tile = tile;
        let center = world.terrain.tile_center(tile.0, tile.1);
        self.spawn = [
            center[0] + uniform(rng, [-0.5, 0.5]),
            center[1] + uniform(rng, [-0.5, 0.5]),
        ];
        let drawn = uniform(rng, [-std::f64::consts::PI, std::f64::consts::PI]);
        self.pinned_heading.unwrap_or(drawn)
    }

    /// Draws the episode's gait (cycle time, swing ratio, starting phase) and first command,
    /// and clears the running sums; after [`Self::spawn`] and the robot's placement at `yaw`.
    pub(super) fn start(&mut self, world: &World, yaw: f64, rng: &mut ChaCha8Rng) {
        let cfg = &world.cfg;
        let g = &cfg.gait;
        self.gait = GaitClock::new(GaitParams {
            cycle_time: uniform(rng, g.cycle_time),
            swing_ratio: uniform(rng, g.swing_ratio),
        });
        self.gait.phase = rng.random::<f64>();
        self.velocity_window
            .reset((self.gait.params.cycle_time / world.dt).round() as usize);
        self.draw_command(world, yaw, rng);
        self.steps_to_resample = resample_steps(world);
        self.last_qd.iter_mut().for_each(|a| *a = 0.0);
        self.tally = EpisodeTally::new(world.max_steps);
        self.tally.stall_origin = self.spawn;
    }

    /// Scores the step the simulation just took (its state read into `sim`):
    /// advances the gait clock, the running sums and the stall window, computes the reward
    /// terms and the terminations, and resamples the command when due.
    pub(super) fn score(
        &mut self,
        world: &World,
        sim: &Simulation,
        rng: &mut ChaCha8Rng,
    ) -> Outcome {
        let base = &sim.base;
        let cfg = &world.cfg;
        let idx = &world.index;
        if cfg.commands.heading && self.steered {
            self.steer(&cfg.commands, base.rpy[2]);
        }
        self.gait.advance(world.dt, &cfg.gait.leg_offsets);
        self.tally.step += 1;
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
        if sim.contacts.excused_touch && self.tally.max_distance_at_excused_touch.is_none() {
            self.tally.max_distance_at_excused_touch = Some(self.tally.max_distance);
        }

        let reward_base_height = match cfg.rewards.base_height_reference {
            BaseHeightReference::Terrain => sim.base_height,
            BaseHeightReference::Feet => {
                base.pos[2]
                    - readout::sole_level(
                        &sim.data,
                        &idx.feet,
                        &sim.foot_force_bw,
                        cfg.rewards.contact_threshold,
                    )
            }
        };
        let torso_yaw = match idx.torso_yaw {
            Some(j) => sim.q[j],
            None => wrap_angle(base.rpy[2] - mean_angle(&sim.foot_yaw)),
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
                action: &sim.drives.action,
                last_action: &sim.drives.last_action,
                q: &sim.q,
                qd: &sim.qd,
                last_qd: &self.last_qd,
                q_default: &world.q_default,
                soft_limits: &world.soft_limits,
                torques: &sim.tau,
                arm_joints: &idx.arm_joints,
                foot_force: &sim.foot_force_bw,
                foot_speed: &sim.foot_speed,
                foot_clearance: &sim.foot_clearance,
                foot_terrain_range: &sim.foot_terrain_range,
                collisions: sim.contacts.penalised,
                gait: &self.gait,
                leg_offsets: &cfg.gait.leg_offsets,
                swing_reference: &idx.swing_reference,
                dt: world.dt,
            },
        );
        let t = &cfg.termination;
        self.tally.fall = if let Some(body) = sim.contacts.terminating {
            Some(FallCause::Contact(body))
        } else if base.rpy[0].abs() > t.max_tilt || base.rpy[1].abs() > t.max_tilt {
            Some(FallCause::Tilt)
        } else if sim.base_height < t.min_base_height {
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
            self.draw_command(world, base.rpy[2], rng);
            self.steps_to_resample = resample_steps(world);
        }
        self.last_qd.copy_from_slice(&sim.qd);
        Outcome {
            reward,
            terminated,
            truncated,
        }
    }

    /// Draws the next command (the pinned one where set) and, under heading commands, its
    /// heading (`yaw`, the robot's, for a standing or pinned command); the yaw rate follows.
    fn draw_command(&mut self, world: &World, yaw: f64, rng: &mut ChaCha8Rng) {
        let cfg = &world.cfg.commands;
        let drawn = commands::sample(cfg, rng);
        self.command = self.pinned_command.unwrap_or(drawn);
        if cfg.heading {
            // Drawn only under heading commands: without them the random stream is unchanged.
            let heading = uniform(rng, [-std::f64::consts::PI, std::f64::consts::PI]);
            let steered = self
                .pinned_command
                .map_or(drawn != [0.0; 3], |c| c[2] == 0.0);
            self.heading_target = if self.pinned_command.is_none() && steered {
                heading
            } else {
                yaw
            };
            self.steered = steered;
            if steered {
                self.steer(cfg, yaw);
            }
        }
    }

    /// Sets the yaw-rate command from the heading error at `yaw` (heading commands).
    fn steer(&mut self, cfg: &crate::config::CommandConfig, yaw: f64) {
        let error = wrap_angle(self.heading_target - yaw);
        let [lo, hi] = cfg.ang_vel_yaw;
        self.command[2] = (cfg.heading_gain * error).clamp(lo.min(hi), hi.max(lo));
    }

    /// The record of the episode that ended with `end`.
    pub(super) fn episode_info(
        &self,
        world: &World,
        env_id: usize,
        end: EpisodeEnd,
    ) -> EpisodeInfo {
        self.tally.info(world, env_id, self.tile.0, end)
    }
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

//! The simulated robot of one env: its `MjData` over the episode's model variant, the drives
//! between the policy's action and MuJoCo's controls, the episode's randomisation and pushes,
//! and what is read back of MuJoCo's state after each step (joints, contacts, feet, the base's
//! height). It knows nothing of commands, rewards or observations.

use mujoco_rs::mujoco_c::mjtWarning;
use mujoco_rs::prelude::*;
use rand_chacha::ChaCha8Rng;

use super::drives::Drives;
use super::readout::{self, BaseState, ContactSummary, Data};
use super::world::World;
use crate::commands::uniform;
use crate::domain_rand::{self, EpisodeDraw};
use crate::gait::GaitClock;
use crate::math::yaw_quat;
use crate::rewards;
use crate::robot::config::FOOT_CLEARANCE;

/// One env's physics and what was last read of it.
pub(super) struct Simulation {
    pub(super) data: Data,
    model_variant: usize,
    /// This episode's randomisation.
    pub(super) draw: EpisodeDraw,
    /// Actions, PD targets and commanded torques.
    pub(super) drives: Drives,
    /// Joint positions, velocities and commanded torques, policy order (from the last `sense`).
    pub(super) q: Vec<f64>,
    pub(super) qd: Vec<f64>,
    pub(super) tau: Vec<f64>,
    pub(super) contacts: ContactSummary,
    /// The base (from the last `sense`).
    pub(super) base: BaseState,
    /// Contact force per foot in body weights (from the last `sense`).
    pub(super) foot_force_bw: Vec<f64>,
    /// Base height above the terrain under it (from the last `sense`).
    pub(super) base_height: f64,
    pub(super) foot_speed: Vec<f64>,
    pub(super) foot_yaw: Vec<f64>,
    /// Lowest point of each foot above the terrain under it; filled only when a reward reads it.
    pub(super) foot_clearance: Vec<f64>,
    /// Height range of the terrain under each foot, when the `feet_edge` term reads it.
    pub(super) foot_terrain_range: Vec<f64>,
    warnings: [i32; mjtWarning::mjNWARNING as usize],
    /// The last push's planar velocity change (m/s) and the seconds since it.
    pub(super) last_push: [f64; 2],
    pub(super) since_push: f64,
    /// Pushes this episode.
    pushes: usize,
}

impl Simulation {
    /// The robot over model variant 0, not yet placed.
    pub(super) fn new(world: &World) -> Self {
        let nj = world.index.joints.len();
        let nf = world.index.feet.len();
        Self {
            data: MjData::new(world.variants[0].model.clone()),
            model_variant: 0,
            draw: EpisodeDraw {
                variant: 0,
                motor_strength: vec![1.0; nj],
                latency_steps: 0,
                steps_to_push: usize::MAX,
            },
            drives: Drives::new(&world.q_default),
            q: vec![0.0; nj],
            qd: vec![0.0; nj],
            tau: vec![0.0; nj],
            contacts: ContactSummary {
                foot_force: vec![0.0; nf],
                ..Default::default()
            },
            base: BaseState::default(),
            foot_force_bw: vec![0.0; nf],
            base_height: 0.0,
            foot_speed: vec![0.0; nf],
            foot_yaw: vec![0.0; nf],
            foot_clearance: Vec::new(),
            foot_terrain_range: Vec::new(),
            warnings: [0; mjtWarning::mjNWARNING as usize],
            last_push: [0.0; 2],
            since_push: 1e3,
            pushes: 0,
        }
    }

    /// Draws the episode's randomisation and resets MuJoCo's state over its model variant.
    pub(super) fn draw_episode(&mut self, world: &World, rng: &mut ChaCha8Rng) {
        self.draw = domain_rand::draw(
            &world.cfg.domain_rand,
            world.variants.len(),
            world.index.joints.len(),
            world.dt,
            rng,
        );
        if self.draw.variant != self.model_variant {
            self.data
                .swap_model(world.variants[self.draw.variant].model.clone());
            self.model_variant = self.draw.variant;
        }
        self.data.reset();
    }

    /// Stands the robot at `spawn` facing `yaw`, in its default pose scaled by ±10 % (plus
    /// `env.domain_rand.init_joint_noise`), feet just above the ground, at rest, with controls
    /// that hold that pose.
    pub(super) fn place(&mut self, world: &World, spawn: [f64; 2], yaw: f64, rng: &mut ChaCha8Rng) {
        let cfg = &world.cfg;
        let ground = world.terrain.field().height_at(spawn[0], spawn[1]);
        {
            let idx = &world.index;
            let qpos = self.data.qpos_mut();
            let a = idx.base_qpos;
            qpos[a..a + 3].copy_from_slice(&[
                spawn[0],
                spawn[1],
                ground + world.base_init_height.unwrap_or(1.0),
            ]);
            qpos[a + 3..a + 7].copy_from_slice(&yaw_quat(yaw));
            let dr = &cfg.domain_rand;
            let extra = if dr.enabled { dr.init_joint_noise } else { 0.0 };
            for (i, j) in idx.joints.iter().enumerate() {
                let mut q = world.q_default[i] * uniform(rng, [0.9, 1.1]);
                if extra > 0.0 {
                    q += uniform(rng, [-extra, extra]);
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
        self.last_push = [0.0; 2];
        self.since_push = 1e3;
        self.pushes = 0;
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
            .map(|f| readout::foot_clearance(&self.data, &f.geoms, field))
            .fold(f64::INFINITY, f64::min);
        if clearance.is_finite() {
            let z = world.index.base_qpos + 2;
            self.data.qpos_mut()[z] += FOOT_CLEARANCE - clearance;
        }
    }

    /// Takes the policy's action row (joint targets, and the clock's rate into `clock`);
    /// returns whether the clock took a rate.
    pub(super) fn take_action(
        &mut self,
        world: &World,
        action: &[f32],
        clock: &mut GaitClock,
    ) -> bool {
        self.drives.set_action(action, &world.decoder, clock)
    }

    /// One policy step of physics: a push if one is due, then `decimation` PD-controlled MuJoCo
    /// steps. Returns false where the simulation went wrong (the transition is then dropped).
    pub(super) fn step(&mut self, world: &World, rng: &mut ChaCha8Rng) -> bool {
        self.maybe_push(world, rng);
        for sub in 0..world.cfg.decimation {
            self.drives.apply(
                &mut self.data,
                &world.index,
                sub,
                self.draw.latency_steps,
                world.cfg.decimation,
                &self.draw.motor_strength,
                &world.variants[self.draw.variant],
            );
            self.data.step();
        }
        if self.unstable() {
            return false;
        }
        self.since_push += world.dt;
        true
    }

    /// Reads the base, the joints, the contacts, the feet's forces and the base's height above
    /// the terrain from the current MuJoCo state, once per step.
    pub(super) fn sense(&mut self, world: &World) {
        let idx = &world.index;
        readout::joint_state(
            &self.data,
            idx,
            &self.drives.applied,
            &mut self.q,
            &mut self.qd,
            &mut self.tau,
        );
        readout::contacts(
            &self.data,
            idx,
            &world.roles,
            world.cfg.termination.contact_force,
            &mut self.contacts,
        );
        let base = readout::base_state(&self.data, idx);
        for (bw, f) in self.foot_force_bw.iter_mut().zip(&self.contacts.foot_force) {
            *bw = f / world.body_weight;
        }
        self.base_height = base.pos[2] - world.terrain.field().height_at(base.pos[0], base.pos[1]);
        self.base = base;
    }

    /// Reads the feet's speed and heading, and their clearance and the terrain's height range
    /// under them where a reward term reads those (they cost a heightfield query per geom).
    pub(super) fn sense_feet(&mut self, world: &World) {
        let idx = &world.index;
        readout::feet(&self.data, idx, &mut self.foot_speed, &mut self.foot_yaw);
        let rw = &world.cfg.rewards;
        if rewards::needs(rw, rewards::Needs::FootClearance) {
            let field = world.terrain.field();
            self.foot_clearance.clear();
            self.foot_clearance.extend(
                idx.feet
                    .iter()
                    .map(|f| readout::foot_clearance(&self.data, &f.geoms, field)),
            );
        }
        if rewards::needs(rw, rewards::Needs::FootTerrainRange) {
            let field = world.terrain.field();
            self.foot_terrain_range.clear();
            self.foot_terrain_range.extend(idx.feet.iter().map(|f| {
                readout::foot_terrain_range(&self.data, &f.geoms, field, rewards::EDGE_REACH)
            }));
        }
    }

    fn maybe_push(&mut self, world: &World, rng: &mut ChaCha8Rng) {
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
        let p = domain_rand::push(dr, yaw, rng);
        self.pushes += 1;
        let d = world.index.base_dof;
        let qvel = self.data.qvel_mut();
        qvel[d] += p[0];
        qvel[d + 1] += p[1];
        self.last_push = p;
        self.since_push = 0.0;
        self.draw.steps_to_push = domain_rand::push_interval(dr, world.dt, rng);
    }

    fn unstable(&mut self) -> bool {
        let now = warning_counts(&self.data);
        let warned = now != self.warnings;
        self.warnings = now;
        let bad = |v: &[f64]| v.iter().any(|x| !x.is_finite() || x.abs() > 1e4);
        warned || bad(self.data.qpos()) || bad(self.data.qvel())
    }
}

/// MuJoCo's count of each warning so far: a count that grows during a step means the
/// simulation went wrong (the step is then marked unstable).
fn warning_counts(data: &Data) -> [i32; mjtWarning::mjNWARNING as usize] {
    data.ffi().warning.each_ref().map(|w| w.number)
}

//! What one env's policy and critic are shown: the proprioceptive frame with its noise and the
//! episode's encoder offsets, the 50-frame history, the clean scan and the student's scan (from
//! a [`ScanSource`]), and the critic's privileged inputs — written into the env's rows of the
//! batch's observation buffers.

use rand_chacha::ChaCha8Rng;

use super::scan_source::{self, ScanInputs, ScanSource};
use super::simulation::Simulation;
use super::state::Rows;
use super::task::Task;
use super::world::World;
use crate::commands::uniform;
use crate::observations::{self, PrivilegedInputs, ProprioInputs};

/// One env's sensors.
pub(super) struct Sensors {
    /// This episode's offset of each joint's position reading (rad; empty without
    /// `env.domain_rand.encoder_offset`).
    pub(super) encoder_offset: Vec<f64>,
    scan: Box<dyn ScanSource>,
    scan_points: Vec<[f64; 2]>,
    scan_heights: Vec<f32>,
    frame: Vec<f32>,
    /// q − q_default as read (noise and encoder offset included).
    dq: Vec<f64>,
    /// q̇ as read; the clean q̇ stays in the simulation for the next step's rewards.
    qd_noisy: Vec<f64>,
}

impl Sensors {
    /// The sensors of env `env_id` of a batch seeded with `seed`.
    pub(super) fn new(world: &World, env_id: usize, seed: u64) -> Self {
        let nj = world.index.joints.len();
        let layout = world.layout;
        Self {
            encoder_offset: Vec::new(),
            scan: scan_source::for_env(world, env_id, seed),
            scan_points: vec![[0.0; 2]; layout.dots],
            scan_heights: vec![0.0; layout.dots],
            frame: vec![0.0; layout.proprio()],
            dq: vec![0.0; nj],
            qd_noisy: vec![0.0; nj],
        }
    }

    /// The env's random stream was re-seeded with `seed` (a restart): the scan source's own
    /// stream follows.
    pub(super) fn reseed(&mut self, env_id: usize, seed: u64) {
        self.scan.reseed(scan_source::stream_seed(seed, env_id));
    }

    /// A new episode with the robot at `spawn`: draws the encoder offsets and the scan
    /// source's episode state.
    pub(super) fn reset(&mut self, world: &World, spawn: [f64; 2], rng: &mut ChaCha8Rng) {
        let dr = &world.cfg.domain_rand;
        self.encoder_offset.clear();
        if dr.enabled && dr.encoder_offset > 0.0 {
            let e = dr.encoder_offset;
            let nj = world.index.joints.len();
            self.encoder_offset
                .extend((0..nj).map(|_| uniform(rng, [-e, e])));
        }
        self.scan.reset(world, spawn, rng);
    }

    /// Writes every observation row of this step (`first` at an episode's start, where the
    /// history is filled with the first frame).
    pub(super) fn write(
        &mut self,
        world: &World,
        sim: &mut Simulation,
        task: &Task,
        rows: Rows<'_>,
        first: bool,
        rng: &mut ChaCha8Rng,
    ) {
        let base = sim.base;
        let cfg = &world.cfg.observations;
        let n = cfg.noise_level;
        let mut noisy = |v: [f64; 3], amp: f64| v.map(|x| x + n * amp * uniform(rng, [-1.0, 1.0]));
        let ang_vel = noisy(base.ang_vel_body, cfg.noise_ang_vel);
        let gravity = noisy(base.gravity, cfg.noise_gravity);
        for i in 0..sim.q.len() {
            self.dq[i] =
                sim.q[i] - world.q_default[i] + n * cfg.noise_dof_pos * uniform(rng, [-1.0, 1.0]);
        }
        for (dq, off) in self.dq.iter_mut().zip(&self.encoder_offset) {
            *dq += off;
        }
        for i in 0..sim.qd.len() {
            self.qd_noisy[i] = sim.qd[i] + n * cfg.noise_dof_vel * uniform(rng, [-1.0, 1.0]);
        }
        let gait = &task.gait;
        observations::write_proprio(
            cfg,
            &ProprioInputs {
                ang_vel,
                gravity,
                command: task.command,
                dq: &self.dq,
                qd: &self.qd_noisy,
                action: &sim.drives.action,
                avg_vel: task.velocity_window.mean(),
                phase: gait.phase,
                swing_ratio: gait.params.swing_ratio,
                cycle_time: gait.effective_cycle_time(),
            },
            &mut self.frame,
        );
        rows.proprio.copy_from_slice(&self.frame);
        if first {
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
        self.scan.write(
            world,
            ScanInputs {
                data: &mut sim.data,
                base: &base,
                points: &self.scan_points,
                clean: rows.scan_clean,
                heights: &mut self.scan_heights,
            },
            rng,
            rows.scan,
        );

        let variant = &world.variants[sim.draw.variant];
        observations::write_privileged(
            cfg,
            &PrivilegedInputs {
                lin_vel: base.lin_vel_body,
                friction: variant.friction,
                added_mass: variant.added_mass,
                motor_strength: &sim.draw.motor_strength,
                foot_force: &sim.foot_force_bw,
                push: sim.last_push,
                since_push: sim.since_push,
                base_height: sim.base_height,
            },
            rows.privileged,
        );
    }
}

//! Where the student's `scan` row comes from (`env.perception.source`): the noise model over
//! the clean scan, or each robot's depth camera through an elevation map ([`MapScan`]). Both
//! are a [`ScanSource`], so the sensors that write the observation rows do not know which.

use dppo_perception::ScanNoise;
use rand_chacha::ChaCha8Rng;

use super::map_scan::MapScan;
use super::readout::{BaseState, Data};
use super::world::World;
use crate::config::ScanSource as SourceKind;

/// What a scan source reads at one step.
pub(super) struct ScanInputs<'a> {
    /// The env's MuJoCo state (a camera renders from it).
    pub(super) data: &'a mut Data,
    /// The base as read after the step.
    pub(super) base: &'a BaseState,
    /// The scan dots in the world frame, this step.
    pub(super) points: &'a [[f64; 2]],
    /// This step's `scan_clean` row.
    pub(super) clean: &'a [f32],
    /// Scratch of one height per dot.
    pub(super) heights: &'a mut [f32],
}

/// A way of producing the `scan` row.
pub(super) trait ScanSource: Send {
    /// A new episode begins with the robot at `spawn`; draws the episode's state, if any.
    fn reset(&mut self, world: &World, spawn: [f64; 2], rng: &mut ChaCha8Rng);

    /// Writes this step's `scan` row into `scan`.
    fn write(
        &mut self,
        world: &World,
        inputs: ScanInputs<'_>,
        rng: &mut ChaCha8Rng,
        scan: &mut [f32],
    );

    /// The env's random stream was re-seeded with `seed` (a restart): a source with a stream
    /// of its own re-seeds it from `seed` too, so that a restarted batch continues as one
    /// built afresh with that seed (an exact resume).
    fn reseed(&mut self, _seed: u64) {}
}

/// Seed of env `env_id`'s own perception stream in a batch seeded with `seed`.
pub(super) fn stream_seed(seed: u64, env_id: usize) -> u64 {
    seed ^ (env_id as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

/// The source `world`'s config asks for, for env `env_id` of a batch seeded with `seed`.
pub(super) fn for_env(world: &World, env_id: usize, seed: u64) -> Box<dyn ScanSource> {
    match world.cfg.perception.source {
        SourceKind::NoiseModel => Box::new(NoiseModel(ScanNoise::default())),
        SourceKind::ElevationMap => Box::new(
            MapScan::new(world, stream_seed(seed, env_id))
                .expect("LocomotionEnv::new checked the camera"),
        ),
    }
}

/// The clean scan through the noise model (`env.scan_noise`).
struct NoiseModel(ScanNoise);

impl ScanSource for NoiseModel {
    fn reset(&mut self, world: &World, _spawn: [f64; 2], rng: &mut ChaCha8Rng) {
        self.0.reset(&world.cfg.scan_noise, rng);
    }

    fn write(
        &mut self,
        world: &World,
        inputs: ScanInputs<'_>,
        rng: &mut ChaCha8Rng,
        scan: &mut [f32],
    ) {
        self.0.apply(&world.cfg.scan_noise, inputs.clean, scan, rng);
    }
}

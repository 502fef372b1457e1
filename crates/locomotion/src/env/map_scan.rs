//! The student's `scan` as the robot's perception stack gives it (`env.perception.source =
//! "elevation-map"`): every env carries its own depth camera and a robot-centred elevation map;
//! each camera frame's points (self-occluded pixels removed by forward kinematics) are fused
//! into the map, and the scan dots are read from the map. What the map does not know yet —
//! behind and under the robot at the start of an episode, the far side of a step — is filled
//! by the map's rule (the lowest known cell nearby, `env.perception.map.unknown_fill_cells`),
//! else with the height of the robot's feet.

use dppo_perception::{ElevationMap, ScanNoise};
use dppo_terrain::Heightfield;
use rand_chacha::ChaCha8Rng;

use super::readout::Data;
use super::scan_source::{ScanInputs, ScanSource};
use super::world::World;
use crate::config::PerceptionConfig;
use crate::depth::DepthCamera;
use crate::observations;

/// One env's camera and map.
pub(super) struct MapScan {
    cfg: PerceptionConfig,
    camera: DepthCamera,
    map: ElevationMap,
    variances: Vec<f32>,
    /// Policy steps since the last frame.
    since_frame: usize,
}

impl MapScan {
    /// The camera and an empty map of `world`'s perception config; the camera's noise draws
    /// from `seed`.
    pub(super) fn new(world: &World, seed: u64) -> Result<Self, String> {
        let cfg = world.cfg.perception.clone();
        let camera = DepthCamera::new(
            cfg.camera.clone(),
            &world.variants[0].model,
            &world.index,
            seed,
        )?;
        let map = ElevationMap::new(cfg.map.clone(), 0.0, 0.0)?;
        Ok(Self {
            cfg,
            camera,
            map,
            variances: Vec::new(),
            since_frame: 0,
        })
    }

    /// Forgets the map: a new episode starts with an empty one centred on `(x, y)`.
    fn forget(&mut self, x: f64, y: f64) {
        self.map = ElevationMap::new(self.cfg.map.clone(), x, y).expect("validated config");
        self.since_frame = 0;
    }

    /// One policy step: the map follows the robot and ages by `dt`; every
    /// `steps_per_frame` steps a frame is captured and fused.
    fn update(&mut self, data: &mut Data, terrain: &Heightfield, xy: [f64; 2], dt: f64) {
        self.map.move_to(xy[0], xy[1]);
        self.map.age(dt);
        if self.since_frame == 0 {
            let frame = self.camera.capture(data, terrain, true);
            let s = frame.sensor;
            self.map.integrate_from_sensor(
                &frame.points,
                [s[0] as f32, s[1] as f32, s[2] as f32],
                self.cfg.camera.alpha_d as f32,
                &mut self.variances,
            );
        }
        self.since_frame = (self.since_frame + 1) % self.cfg.camera.steps_per_frame.max(1);
    }

    /// Terrain heights at the world points `xy` as the map knows them (`fallback` where it
    /// knows nothing near).
    fn sample(&self, xy: &[[f64; 2]], fallback: f32, out: &mut [f32]) {
        self.map.sample(xy, fallback, out);
    }
}

impl ScanSource for MapScan {
    fn reset(&mut self, world: &World, spawn: [f64; 2], rng: &mut ChaCha8Rng) {
        // The noise model's episode draw is made and dropped, so that an env's random stream —
        // its spawns, commands, gaits — is the same under either source, and an evaluation
        // through the map meets the episodes the noise model's evaluation meets.
        ScanNoise::default().reset(&world.cfg.scan_noise, rng);
        self.forget(spawn[0], spawn[1]);
    }

    fn write(
        &mut self,
        world: &World,
        inputs: ScanInputs<'_>,
        _rng: &mut ChaCha8Rng,
        scan: &mut [f32],
    ) {
        let base = inputs.base;
        self.update(
            inputs.data,
            world.terrain.field(),
            [base.pos[0], base.pos[1]],
            world.dt,
        );
        // Unknown ground reads as the level of the feet.
        let feet = (base.pos[2] - world.cfg.rewards.base_height_target) as f32;
        self.sample(inputs.points, feet, inputs.heights);
        observations::write_scan(&world.cfg.observations, base.pos[2], inputs.heights, scan);
    }

    fn reseed(&mut self, seed: u64) {
        self.camera.reseed(seed);
    }
}

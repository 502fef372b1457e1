//! The robot's depth camera in simulation: the pinhole rays of [`dppo_perception::Pinhole`] cast
//! in the scene, the range noise and dropout of [`dppo_perception::depth_camera`], the
//! self-occlusion filter, and the resulting point cloud in the world frame, placed with the
//! robot's pose — optionally with a per-frame localisation error (`pose_position_std`,
//! `pose_yaw_std`), as a robot places it with its estimated pose.
//!
//! **Rays.** The robot's own links are hit with MuJoCo's `mj_multiRay` (static geoms left out)
//! when the self-occlusion filter is off (with it on, every pixel they could hit is masked); the
//! terrain with the heightfield's grid traversal ([`dppo_terrain::Heightfield::raycast`], the
//! same triangulated surface MuJoCo collides with). Measured on the default terrain (`dppo bench
//! perception`): MuJoCo's own heightfield ray test took 340 ms for a 64 × 48 frame, about 0.1 ms
//! per ray, because it does not walk the grid; the traversal costs microseconds per ray.
//!
//! **Self-occlusion** (paper, Sec. "Rewards on Humanoid Robots Perceptive Locomotion"): from the
//! joint angles, forward kinematics places every link; each link's bounding box (the union of
//! its geoms' boxes) is projected into the image and the pixels inside its 2-D extent are
//! dropped — what a robot can do with its kinematic model and no knowledge of what a ray hit.
//! Corners behind the camera are pulled onto its near plane, which can only enlarge a box. The
//! body the camera is mounted on is left out of the rays and of the filter: its part of the
//! image never changes, and a robot masks it once.

use dppo_perception::depth_camera::{DepthCameraConfig, Pinhole, noisy_range};
use mujoco_rs::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::Distribution;

use dppo_terrain::Heightfield;

use crate::env::Data;
use crate::robot::RobotIndex;

/// One depth frame.
#[derive(Clone, Debug, Default)]
pub struct DepthFrame {
    /// Camera position in the world (m), the `sensor` of the map's noise model.
    pub sensor: [f64; 3],
    /// Points kept (world frame, m).
    pub points: Vec<[f32; 3]>,
    /// The pixel (`v · width + u`) of each kept point.
    pub pixels: Vec<usize>,
    /// For each kept point, whether its ray hit one of the robot's own geoms (ground truth the
    /// robot does not have; for tests and statistics).
    pub from_robot: Vec<bool>,
    /// Pixels dropped by the self-occlusion filter.
    pub occluded: usize,
    /// Pixels with no return (nothing in range, or dropout).
    pub missing: usize,
}

/// A depth camera fixed to a body of the robot.
pub struct DepthCamera {
    cfg: DepthCameraConfig,
    pinhole: Pinhole,
    body: usize,
    /// Robot bodies (every body but the world) and their geoms.
    links: Vec<Vec<usize>>,
    rng: ChaCha8Rng,
    mask: Vec<bool>,
    rays: Vec<[f64; 3]>,
}

impl DepthCamera {
    /// The camera of `cfg` on `model` (its mount body by name, or the robot's base); noise and
    /// dropout draw from `seed`.
    pub fn new(
        cfg: DepthCameraConfig,
        model: &MjModel,
        index: &RobotIndex,
        seed: u64,
    ) -> Result<Self, String> {
        let pinhole = Pinhole::new(&cfg)?;
        let body = if cfg.mount_body.is_empty() {
            index.base_body
        } else {
            model
                .name_to_id(MjtObjBase::mjOBJ_BODY, &cfg.mount_body)
                .ok_or_else(|| format!("depth camera: no body named `{}`", cfg.mount_body))?
        };
        let nbody = model.ffi().nbody as usize;
        let mut links = vec![Vec::new(); nbody];
        for g in 0..model.ffi().ngeom as usize {
            let b = model.geom_bodyid()[g] as usize;
            if b != 0 {
                links[b].push(g);
            }
        }
        let n = pinhole.rays().len();
        Ok(Self {
            cfg,
            pinhole,
            body,
            links,
            rng: ChaCha8Rng::seed_from_u64(seed),
            mask: vec![false; n],
            rays: vec![[0.0; 3]; n],
        })
    }

    /// Restarts the noise and dropout draws from `seed`, as [`Self::new`] starts them.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }

    /// The config.
    pub fn config(&self) -> &DepthCameraConfig {
        &self.cfg
    }

    /// The pixels the last [`capture`](Self::capture) dropped as self-occluded (row-major).
    pub fn occlusion_mask(&self) -> &[bool] {
        &self.mask
    }

    /// Camera position and orientation (columns: the camera's x, y, z axes) in the world.
    pub fn pose(&self, data: &Data) -> ([f64; 3], [[f64; 3]; 3]) {
        let p = data.xpos()[self.body];
        let m = data.xmat()[self.body];
        let body = |v: [f64; 3]| {
            [
                m[0] * v[0] + m[1] * v[1] + m[2] * v[2],
                m[3] * v[0] + m[4] * v[1] + m[5] * v[2],
                m[6] * v[0] + m[7] * v[1] + m[8] * v[2],
            ]
        };
        let o = body(self.cfg.mount_pos);
        let (s, c) = self.cfg.mount_pitch.sin_cos();
        // Pitched down about the body's y axis: x → (cos, 0, −sin), z → (sin, 0, cos).
        let axes = [body([c, 0.0, -s]), body([0.0, 1.0, 0.0]), body([s, 0.0, c])];
        ([p[0] + o[0], p[1] + o[1], p[2] + o[2]], axes)
    }

    /// Casts one frame in the current MuJoCo state (kinematics must be current) over `terrain`
    /// and returns the points that survive range limits, noise, dropout and — with `filter` —
    /// self-occlusion.
    pub fn capture(&mut self, data: &mut Data, terrain: &Heightfield, filter: bool) -> DepthFrame {
        let (origin, axes) = self.pose(data);
        let to_world = |r: [f64; 3]| {
            [
                axes[0][0] * r[0] + axes[1][0] * r[1] + axes[2][0] * r[2],
                axes[0][1] * r[0] + axes[1][1] * r[1] + axes[2][1] * r[2],
                axes[0][2] * r[0] + axes[1][2] * r[1] + axes[2][2] * r[2],
            ]
        };
        for (w, r) in self.rays.iter_mut().zip(self.pinhole.rays()) {
            *w = to_world(*r);
        }
        self.mask.iter_mut().for_each(|m| *m = false);
        let mut occluded = 0;
        if filter {
            occluded = self.mark_links(data, origin, axes);
        }
        // A ray that hits a link ends inside the link's bounding box, so its pixel lies inside
        // the box's projection and is masked: with the filter on, the robot's own rays could
        // only find pixels already dropped (`tests/depth.rs`), and casting them took about a seventh
        // of an evaluation through the robot's camera (docs/BENCHMARKS.md, "Perception").
        let robot_hits = (!filter).then(|| {
            data.multi_ray(
                &origin,
                &self.rays,
                None,
                false,
                Some(self.body),
                self.cfg.max_range,
                None,
            )
        });
        let model = data.model();
        // The pose the robot believes it has: the true one with the localisation error.
        let (dp, dyaw) = self.pose_error();
        let (sy, cy) = dyaw.sin_cos();
        let place = |p: [f64; 3]| {
            let (x, y) = (p[0] - origin[0], p[1] - origin[1]);
            [
                origin[0] + cy * x - sy * y + dp[0],
                origin[1] + sy * x + cy * y + dp[1],
                p[2] + dp[2],
            ]
        };
        let mut frame = DepthFrame {
            sensor: place(origin),
            occluded,
            ..Default::default()
        };
        for i in 0..self.rays.len() {
            if self.mask[i] {
                continue;
            }
            let robot = robot_hits.as_ref().and_then(|(geoms, dist)| {
                geoms[i]
                    .filter(|&g| model.geom_bodyid()[g] != 0)
                    .map(|_| dist[i])
            });
            let ground = terrain.raycast(origin, self.rays[i], robot.unwrap_or(self.cfg.max_range));
            let (d, from_robot) = match (robot, ground) {
                (_, Some(t)) => (t, false),
                (Some(r), None) => (r, true),
                (None, None) => {
                    frame.missing += 1;
                    continue;
                }
            };
            let Some(r) = noisy_range(&self.cfg, d, &mut self.rng) else {
                frame.missing += 1;
                continue;
            };
            let w = self.rays[i];
            let p = place([
                origin[0] + r * w[0],
                origin[1] + r * w[1],
                origin[2] + r * w[2],
            ]);
            frame.points.push([p[0] as f32, p[1] as f32, p[2] as f32]);
            frame.pixels.push(i);
            frame.from_robot.push(from_robot);
        }
        frame
    }

    /// This frame's localisation error: a position offset (m) and a heading error (rad) about
    /// the sensor, drawn when the config asks for one.
    fn pose_error(&mut self) -> ([f64; 3], f64) {
        let (sp, sy) = (self.cfg.pose_position_std, self.cfg.pose_yaw_std);
        if sp == 0.0 && sy == 0.0 {
            return ([0.0; 3], 0.0);
        }
        let mut n = || -> f64 { rand_distr::StandardNormal.sample(&mut self.rng) };
        ([sp * n(), sp * n(), sp * n()], sy * n())
    }

    /// Marks the pixels inside every link's projected bounding box; returns how many.
    fn mark_links(&mut self, data: &Data, origin: [f64; 3], axes: [[f64; 3]; 3]) -> usize {
        let model = data.model();
        let (w, h) = (self.pinhole.width(), self.pinhole.height());
        let near = self.cfg.min_range.max(1e-3);
        for (b, geoms) in self.links.iter().enumerate() {
            if b == self.body {
                continue;
            }
            let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
            for &g in geoms {
                let aabb = model.geom_aabb()[g];
                let (gp, gm) = (data.geom_xpos()[g], data.geom_xmat()[g]);
                for corner in 0..8 {
                    let local = [0, 1, 2].map(|k| {
                        let sign = if corner >> k & 1 == 1 { 1.0 } else { -1.0 };
                        aabb[k] + sign * aabb[3 + k]
                    });
                    let world = [0, 1, 2].map(|r| {
                        gp[r]
                            + gm[3 * r] * local[0]
                            + gm[3 * r + 1] * local[1]
                            + gm[3 * r + 2] * local[2]
                    });
                    let d = [0, 1, 2].map(|k| world[k] - origin[k]);
                    let mut cam = axes.map(|a| a[0] * d[0] + a[1] * d[1] + a[2] * d[2]);
                    cam[0] = cam[0].max(near);
                    let (u, v) = self.pinhole.project(cam).expect("in front after clamping");
                    lo = [lo[0].min(u), lo[1].min(v)];
                    hi = [hi[0].max(u), hi[1].max(v)];
                }
            }
            if !lo[0].is_finite() {
                continue;
            }
            let u0 = lo[0].floor().max(0.0) as usize;
            let v0 = lo[1].floor().max(0.0) as usize;
            let u1 = (hi[0].ceil().max(0.0) as usize).min(w);
            let v1 = (hi[1].ceil().max(0.0) as usize).min(h);
            for v in v0..v1 {
                for u in u0..u1 {
                    self.mask[v * w + u] = true;
                }
            }
        }
        self.mask.iter().filter(|&&m| m).count()
    }
}

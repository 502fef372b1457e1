//! The geometry and noise of a pinhole depth camera: which ray each pixel casts, where a point
//! falls in the image, and how a measured range is perturbed. Casting the rays against a scene
//! is the simulator's job (MuJoCo in `dppo-locomotion`); a robot gets the ranges from its sensor.
//!
//! **Frames.** The camera frame is the robotics one: `x` along the optical axis, `y` to the
//! left, `z` up. Pixel `(u, v)` (column, row; `(0, 0)` top left) looks along
//! `(1, −(u + ½ − W/2)/f_x, −(v + ½ − H/2)/f_y)` with `f_x = (W/2) / tan(fov_x/2)`, likewise
//! `f_y`.
//!
//! **Noise.** A range `d` (the distance from the optical centre along the ray, the `d` of the
//! paper's `σ_p² = α_d · d²`) becomes `d + N(0, α_d · d²)`; a pixel drops out (no return) with
//! probability `dropout`; returns outside `[min_range, max_range]` are none.

use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// Resolution, field of view, range, mount and noise of a depth camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DepthCameraConfig {
    /// Image width (pixels).
    pub width: usize,
    /// Image height (pixels).
    pub height: usize,
    /// Horizontal field of view (degrees).
    pub fov_x_deg: f64,
    /// Vertical field of view (degrees).
    pub fov_y_deg: f64,
    /// Shortest range returned (m).
    pub min_range: f64,
    /// Longest range returned (m).
    pub max_range: f64,
    /// Body the camera is fixed to (empty: the robot's base body).
    pub mount_body: String,
    /// Camera position in the mount body's frame (m).
    pub mount_pos: [f64; 3],
    /// Camera pitch below the body's x axis (rad; positive looks down).
    pub mount_pitch: f64,
    /// Policy steps per depth frame.
    pub steps_per_frame: usize,
    /// `α_d` of the range noise `σ² = α_d · d²` (1/m·m² = dimensionless).
    pub alpha_d: f64,
    /// Probability that a pixel returns nothing.
    pub dropout: f64,
    /// Std of the error of the robot's estimated position (m, each axis, drawn per frame): the
    /// cloud is placed in the world with that pose, as a robot's localisation places it.
    pub pose_position_std: f64,
    /// Std of the error of the estimated heading (rad, drawn per frame).
    pub pose_yaw_std: f64,
}

impl Default for DepthCameraConfig {
    /// A RealSense-D435-like camera (87° × 58°) at 64 × 48 pixels on the upper chest (the
    /// default robot's `depth` camera: 0.5 m above the pelvis, 0.12 m ahead), pitched 45° down
    /// to see the ground from the feet to ~1.5 m ahead; 25 Hz at a 50 Hz policy; 1 % range
    /// noise at 1 m.
    fn default() -> Self {
        Self {
            width: 64,
            height: 48,
            fov_x_deg: 87.0,
            fov_y_deg: 58.0,
            min_range: 0.1,
            max_range: 3.0,
            mount_body: String::new(),
            mount_pos: [0.12, 0.0, 0.5],
            mount_pitch: 45f64.to_radians(),
            steps_per_frame: 2,
            alpha_d: 1e-4,
            dropout: 0.01,
            pose_position_std: 0.0,
            pose_yaw_std: 0.0,
        }
    }
}

impl DepthCameraConfig {
    /// Checks ranges; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        if self.width == 0 || self.height == 0 || self.width * self.height > 1 << 20 {
            return Err("depth camera: width × height must be 1 … 2²⁰ pixels".into());
        }
        for (name, fov) in [("fov_x_deg", self.fov_x_deg), ("fov_y_deg", self.fov_y_deg)] {
            if !(fov > 0.0 && fov < 179.0) {
                return Err(format!("depth camera: {name} must lie in (0, 179)"));
            }
        }
        if !(self.min_range >= 0.0 && self.max_range > self.min_range && self.max_range.is_finite())
        {
            return Err("depth camera: ranges must satisfy 0 ≤ min_range < max_range".into());
        }
        if self.steps_per_frame == 0 {
            return Err("depth camera: steps_per_frame must be ≥ 1".into());
        }
        if !(self.alpha_d >= 0.0 && self.alpha_d.is_finite()) {
            return Err("depth camera: alpha_d must be ≥ 0".into());
        }
        if !(0.0..=1.0).contains(&self.dropout) {
            return Err("depth camera: dropout must lie in [0, 1]".into());
        }
        let ok = |v: f64| v >= 0.0 && v.is_finite();
        if !(ok(self.pose_position_std) && ok(self.pose_yaw_std)) {
            return Err("depth camera: pose_position_std and pose_yaw_std must be ≥ 0".into());
        }
        if self.mount_pos.iter().any(|v| !v.is_finite()) || !self.mount_pitch.is_finite() {
            return Err("depth camera: mount_pos and mount_pitch must be finite".into());
        }
        Ok(())
    }
}

/// The pinhole model of a [`DepthCameraConfig`]: focal lengths and every pixel's ray.
#[derive(Clone, Debug)]
pub struct Pinhole {
    width: usize,
    height: usize,
    fx: f64,
    fy: f64,
    /// Unit ray of every pixel in the camera frame, row-major (`v · W + u`).
    rays: Vec<[f64; 3]>,
}

impl Pinhole {
    /// The camera of `cfg` (validated).
    pub fn new(cfg: &DepthCameraConfig) -> Result<Self, String> {
        cfg.validate()?;
        let (w, h) = (cfg.width, cfg.height);
        let fx = 0.5 * w as f64 / (0.5 * cfg.fov_x_deg.to_radians()).tan();
        let fy = 0.5 * h as f64 / (0.5 * cfg.fov_y_deg.to_radians()).tan();
        let mut rays = Vec::with_capacity(w * h);
        for v in 0..h {
            for u in 0..w {
                let d = [
                    1.0,
                    -(u as f64 + 0.5 - 0.5 * w as f64) / fx,
                    -(v as f64 + 0.5 - 0.5 * h as f64) / fy,
                ];
                let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                rays.push([d[0] / n, d[1] / n, d[2] / n]);
            }
        }
        Ok(Self {
            width: w,
            height: h,
            fx,
            fy,
            rays,
        })
    }

    /// Image width.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Image height.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Unit rays of the pixels (camera frame, row-major).
    pub fn rays(&self) -> &[[f64; 3]] {
        &self.rays
    }

    /// The continuous pixel coordinates `(u, v)` of a point in the camera frame, or `None`
    /// behind the camera.
    pub fn project(&self, p: [f64; 3]) -> Option<(f64, f64)> {
        if p[0] <= 1e-9 {
            return None;
        }
        Some((
            0.5 * self.width as f64 - self.fx * p[1] / p[0],
            0.5 * self.height as f64 - self.fy * p[2] / p[0],
        ))
    }
}

/// A measured range with the camera's noise and dropout applied; `None` is no return.
pub fn noisy_range(cfg: &DepthCameraConfig, d: f64, rng: &mut impl Rng) -> Option<f64> {
    if !d.is_finite() || d < cfg.min_range || d > cfg.max_range {
        return None;
    }
    if cfg.dropout > 0.0 && rng.random::<f64>() < cfg.dropout {
        return None;
    }
    let z: f64 = StandardNormal.sample(rng);
    Some(d + cfg.alpha_d.sqrt() * d * z)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn each_pixel_projects_back_onto_itself() {
        let cam = Pinhole::new(&DepthCameraConfig::default()).unwrap();
        for (i, r) in cam.rays().iter().enumerate() {
            let (u, v) = cam.project([2.0 * r[0], 2.0 * r[1], 2.0 * r[2]]).unwrap();
            let (pu, pv) = (i % cam.width(), i / cam.width());
            assert!((u - (pu as f64 + 0.5)).abs() < 1e-9 && (v - (pv as f64 + 0.5)).abs() < 1e-9);
        }
        // The corner rays span the field of view.
        let left = cam.rays()[0];
        let half_x = (left[1] / left[0]).atan().to_degrees();
        assert!(
            (half_x - (87.0 / 2.0 - 87.0 / 2.0 / 64.0)).abs() < 0.8,
            "{half_x}"
        );
        assert!(cam.project([-1.0, 0.0, 0.0]).is_none());
    }

    #[test]
    fn range_noise_grows_with_distance_and_ranges_are_limited() {
        let cfg = DepthCameraConfig {
            dropout: 0.0,
            ..Default::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for d in [0.5, 2.0] {
            let n = 20_000;
            let var = (0..n)
                .map(|_| (noisy_range(&cfg, d, &mut rng).unwrap() - d).powi(2))
                .sum::<f64>()
                / n as f64;
            let want = cfg.alpha_d * d * d;
            assert!((var / want - 1.0).abs() < 0.05, "d {d}: {var} vs {want}");
        }
        assert!(noisy_range(&cfg, 0.05, &mut rng).is_none());
        assert!(noisy_range(&cfg, 3.5, &mut rng).is_none());
        let all_drop = DepthCameraConfig {
            dropout: 1.0,
            ..Default::default()
        };
        assert!(noisy_range(&all_drop, 1.0, &mut rng).is_none());
    }

    #[test]
    fn bad_configs_are_named() {
        let c = DepthCameraConfig {
            fov_x_deg: 200.0,
            ..Default::default()
        };
        assert!(c.validate().unwrap_err().contains("fov_x_deg"));
        let c = DepthCameraConfig {
            steps_per_frame: 0,
            ..Default::default()
        };
        assert!(Pinhole::new(&c).unwrap_err().contains("steps_per_frame"));
    }
}

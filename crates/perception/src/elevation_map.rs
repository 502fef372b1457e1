//! A robot-centred 2.5-D elevation map fused from point clouds, as on the robot (paper, Sec.
//! "Rewards on Humanoid Robots Perceptive Locomotion"; ETH's `elevation_mapping`).
//!
//! **Grid.** A square of `n × n` cells of `resolution` metres, aligned with the world axes and
//! centred on the robot. It moves as a circular buffer: a world cell `(i, j)` (the integer
//! `floor(x / resolution)`, `floor(y / resolution)`) is stored at `(i mod n, j mod n)`, so moving
//! the map never copies cells; the rows and columns that leave the window are cleared and come
//! back, on the other side, as unknown (NaN) cells of the new area.
//!
//! **Fusion.** Each point `p` with variance `σ_p²` updates the cell under it with the 1-D Kalman
//! filter of the paper:
//!
//! ```text
//! h    ← (σ_p² · h + σ_m² · p_z) / (σ_m² + σ_p²)
//! σ_m² ← (σ_m² · σ_p²)          / (σ_m² + σ_p²)
//! ```
//!
//! An unknown cell takes the first measurement as it is (`h = p_z`, `σ_m² = σ_p²`). A
//! measurement whose Mahalanobis distance `|p_z − h| / √(σ_m² + σ_p²)` (the innovation's) exceeds
//! the gate is not fused — `elevation_mapping` divides by the cell's `σ_m` alone, which rejects
//! nearly every measurement once a cell is surer than the sensor; instead the cell's variance grows by `outlier_variance`, so a cell that
//! keeps disagreeing with new data (a moved object, an early outlier) gives way after a few
//! frames. Variances are kept in `[min_variance, max_variance]`, and every cell's variance grows
//! by `variance_growth_per_s` per second ([`ElevationMap::age`]): old data is trusted less.
//! Above the ceiling a cell keeps its height (terrain does not move by itself) at the ceiling's
//! variance, so the next measurement dominates it.
//!
//! **Sensor noise.** [`ElevationMap::integrate_from_sensor`] takes `σ_p² = α_d · d²` with `d`
//! the *range*, the Euclidean distance from the sensor's optical centre to the point (a depth
//! camera's error grows with the distance along the ray, which for a wide field of view is up
//! to 1.4 × the optical-axis depth).
//!
//! **Scan dots** ([`ElevationMap::sample`]) read the cell under each dot. For an unknown cell the
//! rule is: the lowest known height among its eight neighbours (or, with
//! [`ElevationMapConfig::unknown_fill_cells`] = r, of the nearest square ring of cells within r
//! that holds a known one), else the caller's fallback (the height of the robot's feet, say) —
//! the lowest, because a hole the camera cannot see into is more likely below than above its
//! rim. On stairs the strip of tread behind each nosing is never seen; wider than a cell, its
//! middle has no known neighbour and reads the fallback (docs/STUDENT.md).

use serde::{Deserialize, Serialize};

/// Size, resolution and filter constants of an [`ElevationMap`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ElevationMapConfig {
    /// Side of the square map (m).
    pub size: f64,
    /// Side of a cell (m).
    pub resolution: f64,
    /// Mahalanobis distance of the innovation beyond which a measurement is not fused (σ units).
    pub mahalanobis_gate: f64,
    /// Variance added to a cell for each measurement rejected by the gate (m²).
    pub outlier_variance: f64,
    /// Floor of a cell's variance (m²).
    pub min_variance: f64,
    /// Ceiling of a cell's variance (m²).
    pub max_variance: f64,
    /// Growth of every known cell's variance per second (m²/s).
    pub variance_growth_per_s: f64,
    /// How far (cells) a scan dot over an unknown cell looks for known ones before it reads the
    /// fallback: the lowest known cell of the nearest ring within this distance (1: the eight
    /// neighbours; 0: none).
    pub unknown_fill_cells: usize,
}

impl Default for ElevationMapConfig {
    /// 4 m × 4 m at 5 cm (the 2 m scan patch with 1 m to spare on every side); gate and floor
    /// as `elevation_mapping`'s defaults (2.5 σ, (3 mm)²), ceiling (9.5 cm)².
    fn default() -> Self {
        Self {
            size: 4.0,
            resolution: 0.05,
            mahalanobis_gate: 2.5,
            outlier_variance: 9e-6,
            min_variance: 9e-6,
            max_variance: 9e-3,
            variance_growth_per_s: 1e-4,
            unknown_fill_cells: 1,
        }
    }
}

impl ElevationMapConfig {
    /// Checks ranges; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        let positive = |x: f64| x.is_finite() && x > 0.0;
        if !positive(self.resolution) || !positive(self.size) || self.size < self.resolution {
            return Err(
                "elevation map: size and resolution must be > 0 with size ≥ resolution".into(),
            );
        }
        if self.size / self.resolution > 4096.0 {
            return Err("elevation map: more than 4096 cells per side".into());
        }
        if !positive(self.mahalanobis_gate) {
            return Err("elevation map: mahalanobis_gate must be > 0".into());
        }
        if !positive(self.min_variance)
            || self.max_variance.is_nan()
            || self.max_variance < self.min_variance
        {
            return Err(
                "elevation map: variances must satisfy 0 < min_variance ≤ max_variance".into(),
            );
        }
        for (name, v) in [
            ("outlier_variance", self.outlier_variance),
            ("variance_growth_per_s", self.variance_growth_per_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("elevation map: {name} must be ≥ 0"));
            }
        }
        Ok(())
    }
}

/// The map: heights and variances of an `n × n` window of world cells.
#[derive(Clone, Debug)]
pub struct ElevationMap {
    cfg: ElevationMapConfig,
    n: usize,
    /// World cell index of the window's lowest corner.
    origin: [i64; 2],
    height: Vec<f32>,
    variance: Vec<f32>,
}

impl ElevationMap {
    /// An empty map (every cell unknown) centred on `(x, y)`.
    pub fn new(cfg: ElevationMapConfig, x: f64, y: f64) -> Result<Self, String> {
        cfg.validate()?;
        let n = (cfg.size / cfg.resolution).round() as usize;
        let mut map = Self {
            n,
            origin: [0, 0],
            height: vec![f32::NAN; n * n],
            variance: vec![f32::NAN; n * n],
            cfg,
        };
        map.origin = map.origin_for(x, y);
        Ok(map)
    }

    /// The config.
    pub fn config(&self) -> &ElevationMapConfig {
        &self.cfg
    }

    /// Cells per side.
    pub fn cells_per_side(&self) -> usize {
        self.n
    }

    fn origin_for(&self, x: f64, y: f64) -> [i64; 2] {
        let half = (self.n / 2) as i64;
        [self.cell(x) - half, self.cell(y) - half]
    }

    fn cell(&self, v: f64) -> i64 {
        (v * (1.0 / self.cfg.resolution)).floor() as i64
    }

    /// Buffer index of world cell `(i, j)` if it lies in the window.
    fn slot(&self, i: i64, j: i64) -> Option<usize> {
        let (di, dj) = (i - self.origin[0], j - self.origin[1]);
        let n = self.n as i64;
        if di < 0 || dj < 0 || di >= n || dj >= n {
            return None;
        }
        Some(i.rem_euclid(n) as usize * self.n + j.rem_euclid(n) as usize)
    }

    /// Recentres the window on `(x, y)`. World-aligned cells that stay in it keep their data;
    /// those that leave are cleared, and so arrive unknown on the far side.
    pub fn move_to(&mut self, x: f64, y: f64) {
        let new = self.origin_for(x, y);
        let n = self.n as i64;
        let clear_rows = |map: &mut Self, axis: usize, from: i64, to: i64| {
            // World indices along `axis` in [from, to) leave the window: clear their stripes.
            if to - from >= n {
                map.height.fill(f32::NAN);
                map.variance.fill(f32::NAN);
                return;
            }
            for w in from..to {
                let k = w.rem_euclid(n) as usize;
                for other in 0..map.n {
                    let idx = if axis == 0 {
                        k * map.n + other
                    } else {
                        other * map.n + k
                    };
                    map.height[idx] = f32::NAN;
                    map.variance[idx] = f32::NAN;
                }
            }
        };
        for (axis, &now) in new.iter().enumerate() {
            let old = self.origin[axis];
            if now > old {
                clear_rows(self, axis, old, now.min(old + n));
            } else if now < old {
                clear_rows(self, axis, (now + n).max(old), old + n);
            }
        }
        self.origin = new;
    }

    /// Fuses `points` (world frame, m) with per-point variances `variances` (m²); points outside
    /// the window or not finite are skipped. Returns how many were fused (gated ones excluded).
    pub fn integrate(&mut self, points: &[[f32; 3]], variances: &[f32]) -> usize {
        debug_assert_eq!(points.len(), variances.len());
        // Cells in f64, as `height_at` computes them: a point and a query at the same place
        // always meet in the same cell.
        let inv_res = 1.0 / self.cfg.resolution;
        let gate2 = (self.cfg.mahalanobis_gate * self.cfg.mahalanobis_gate) as f32;
        let (vmin, vmax) = (self.cfg.min_variance as f32, self.cfg.max_variance as f32);
        let bump = self.cfg.outlier_variance as f32;
        let n = self.n as i64;
        let mut fused = 0;
        for (p, &sp2) in points.iter().zip(variances) {
            if !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite() && sp2 > 0.0) {
                continue;
            }
            let i = (p[0] as f64 * inv_res).floor() as i64;
            let j = (p[1] as f64 * inv_res).floor() as i64;
            let (di, dj) = (i - self.origin[0], j - self.origin[1]);
            if di < 0 || dj < 0 || di >= n || dj >= n {
                continue;
            }
            let idx = i.rem_euclid(n) as usize * self.n + j.rem_euclid(n) as usize;
            let (h, sm2) = (self.height[idx], self.variance[idx]);
            if h.is_nan() {
                self.height[idx] = p[2];
                self.variance[idx] = sp2.clamp(vmin, vmax);
                fused += 1;
                continue;
            }
            let d = p[2] - h;
            if d * d > gate2 * (sm2 + sp2) {
                self.variance[idx] = (sm2 + bump).min(vmax);
                continue;
            }
            let s = sm2 + sp2;
            self.height[idx] = (sp2 * h + sm2 * p[2]) / s;
            self.variance[idx] = (sm2 * sp2 / s).clamp(vmin, vmax);
            fused += 1;
        }
        fused
    }

    /// [`integrate`](Self::integrate) with the sensor model `σ_p² = α_d · d²`, `d` the range from
    /// `sensor` (world frame) to the point.
    pub fn integrate_from_sensor(
        &mut self,
        points: &[[f32; 3]],
        sensor: [f32; 3],
        alpha_d: f32,
        variances: &mut Vec<f32>,
    ) -> usize {
        variances.clear();
        variances.extend(points.iter().map(|p| {
            let d2 = (p[0] - sensor[0]).powi(2)
                + (p[1] - sensor[1]).powi(2)
                + (p[2] - sensor[2]).powi(2);
            alpha_d * d2
        }));
        self.integrate(points, variances)
    }

    /// Lets `dt` seconds pass: every known cell's variance grows by `variance_growth_per_s · dt`
    /// (up to the ceiling).
    pub fn age(&mut self, dt: f64) {
        let grow = (self.cfg.variance_growth_per_s * dt) as f32;
        let vmax = self.cfg.max_variance as f32;
        for v in &mut self.variance {
            if !v.is_nan() {
                *v = (*v + grow).min(vmax);
            }
        }
    }

    /// Height of the cell under `(x, y)` (NaN if unknown or outside the window).
    pub fn height_at(&self, x: f64, y: f64) -> f32 {
        self.slot(self.cell(x), self.cell(y))
            .map_or(f32::NAN, |k| self.height[k])
    }

    /// Variance of the cell under `(x, y)` (NaN if unknown or outside the window).
    pub fn variance_at(&self, x: f64, y: f64) -> f32 {
        self.slot(self.cell(x), self.cell(y))
            .map_or(f32::NAN, |k| self.variance[k])
    }

    /// Heights at the world points `xy` into `out`, by the module's rule for unknown cells: the
    /// lowest known cell of the nearest ring (within
    /// [`unknown_fill_cells`](ElevationMapConfig::unknown_fill_cells)) that holds one, else
    /// `fallback`.
    pub fn sample(&self, xy: &[[f64; 2]], fallback: f32, out: &mut [f32]) {
        debug_assert_eq!(xy.len(), out.len());
        for (p, o) in xy.iter().zip(out.iter_mut()) {
            let (i, j) = (self.cell(p[0]), self.cell(p[1]));
            let h = self.slot(i, j).map_or(f32::NAN, |k| self.height[k]);
            *o = if h.is_nan() {
                self.lowest_known_around(i, j).unwrap_or(fallback)
            } else {
                h
            };
        }
    }

    /// The lowest known height on the nearest square ring around cell `(i, j)`, at Chebyshev
    /// distance 1 to `unknown_fill_cells`, that holds a known cell.
    fn lowest_known_around(&self, i: i64, j: i64) -> Option<f32> {
        for r in 1..=self.cfg.unknown_fill_cells as i64 {
            let mut low = f32::INFINITY;
            for a in -r..=r {
                // The ring's cells: every column at the top and bottom rows, the two side
                // columns in between.
                let step = if a == -r || a == r { 1 } else { 2 * r as usize };
                for b in (-r..=r).step_by(step) {
                    if let Some(k) = self.slot(i + a, j + b) {
                        low = low.min(self.height[k]); // f32::min ignores NaN
                    }
                }
            }
            if low.is_finite() {
                return Some(low);
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    fn map() -> ElevationMap {
        ElevationMap::new(ElevationMapConfig::default(), 0.0, 0.0).unwrap()
    }

    #[test]
    fn a_cell_converges_with_variance_sigma2_over_n() {
        let mut m = map();
        let (truth, sigma) = (0.3f32, 0.02f32);
        let noise = Normal::new(0.0, sigma).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let n = 400;
        for _ in 0..n {
            let z = truth + noise.sample(&mut rng);
            m.integrate(&[[0.51, -0.22, z]], &[sigma * sigma]);
        }
        let h = m.height_at(0.51, -0.22);
        let v = m.variance_at(0.51, -0.22);
        let expected = sigma * sigma / n as f32;
        // The floor caps how much the average sharpens: within 5 σ of the floor's std.
        assert!((h - truth).abs() < 5.0 * 3e-3, "height {h}");
        // σ²/n = 1e-6 is below the floor (9e-6): the variance stays near the floor (the gate
        // rejects ~1 % of Gaussian measurements, each adding a floor's worth of doubt).
        assert!((9e-6..3e-5).contains(&v), "variance {v}");
        // With the floor out of the way the variance is σ²/n exactly.
        let cfg = ElevationMapConfig {
            min_variance: 1e-9,
            ..Default::default()
        };
        let mut m = ElevationMap::new(cfg, 0.0, 0.0).unwrap();
        for _ in 0..n {
            m.integrate(&[[0.1, 0.1, truth]], &[sigma * sigma]);
        }
        let v = m.variance_at(0.1, 0.1);
        assert!(
            (v / expected - 1.0).abs() < 1e-3,
            "variance {v} vs {expected}"
        );
    }

    #[test]
    fn an_outlier_beyond_the_gate_does_not_move_the_cell() {
        let mut m = map();
        for _ in 0..20 {
            m.integrate(&[[0.0, 0.0, 0.1]], &[1e-4]);
        }
        let (h, v) = (m.height_at(0.0, 0.0), m.variance_at(0.0, 0.0));
        // 0.4 m off, with σ_m, σ_p ≈ 1 cm: far beyond 2.5 σ of the innovation.
        assert_eq!(m.integrate(&[[0.02, 0.01, 0.5]], &[1e-4]), 0);
        assert_eq!(m.height_at(0.0, 0.0), h);
        assert!(
            m.variance_at(0.0, 0.0) > v,
            "a rejected measurement adds doubt"
        );
        // Within the gate it is fused.
        assert_eq!(m.integrate(&[[0.0, 0.0, h + 1e-3]], &[1e-4]), 1);
    }

    #[test]
    fn unknown_cells_stay_nan_until_measured() {
        let mut m = map();
        assert!(m.height_at(1.0, 1.0).is_nan());
        m.integrate(&[[1.0, 1.0, 0.2]], &[1e-4]);
        assert_eq!(m.height_at(1.0, 1.0), 0.2);
        assert!(
            m.height_at(1.1, 1.0).is_nan(),
            "its neighbour is still unknown"
        );
        // Outside the window nothing is stored.
        assert_eq!(m.integrate(&[[5.0, 0.0, 0.2]], &[1e-4]), 0);
        assert!(m.height_at(5.0, 0.0).is_nan());
    }

    #[test]
    fn moving_keeps_world_aligned_cells_and_clears_those_that_wrap() {
        let mut m = map();
        m.integrate(
            &[[0.5, 0.5, 0.1], [-1.9, 0.0, 0.2], [0.0, 1.9, 0.3]],
            &[1e-4; 3],
        );
        m.move_to(0.6, 0.0); // 12 cells towards +x
        assert_eq!(
            m.height_at(0.5, 0.5),
            0.1,
            "a cell in both windows keeps its height"
        );
        assert!(m.height_at(-1.9, 0.0).is_nan(), "left the window");
        // The stripe that wrapped around (where x = −1.9 was stored) is unknown, not old data.
        assert!(m.height_at(-1.9 + 4.0, 0.0).is_nan());
        assert_eq!(m.integrate(&[[2.52, 0.0, 0.4]], &[1e-4]), 1);
        assert_eq!(m.height_at(2.52, 0.0), 0.4);
        m.move_to(0.6, -0.3);
        assert!(m.height_at(0.0, 1.9).is_nan(), "left across y");
        assert_eq!(m.height_at(0.5, 0.5), 0.1);
        m.move_to(40.0, 40.0);
        assert!(m.height_at(0.5, 0.5).is_nan(), "a jump clears everything");
    }

    #[test]
    fn variance_grows_with_age_up_to_the_ceiling() {
        let mut m = map();
        m.integrate(&[[0.0, 0.0, 0.0]], &[1e-4]);
        m.age(1.0);
        assert!((m.variance_at(0.0, 0.0) - 2e-4).abs() < 1e-9);
        m.age(1e6);
        assert_eq!(m.variance_at(0.0, 0.0), 9e-3);
        assert_eq!(m.height_at(0.0, 0.0), 0.0, "an old cell keeps its height");
        assert!(m.variance_at(1.0, 0.0).is_nan(), "unknown cells do not age");
    }

    #[test]
    fn scan_dots_fill_unknown_cells_with_the_lowest_known_neighbour() {
        let mut m = map();
        m.integrate(&[[0.02, 0.07, 0.3], [0.07, 0.02, 0.1]], &[1e-4; 2]);
        let mut out = [0.0; 3];
        m.sample(&[[0.02, 0.07], [0.07, 0.07], [1.5, 1.5]], -0.5, &mut out);
        assert_eq!(out, [0.3, 0.1, -0.5]);
    }

    /// Farther out, the nearest ring with a known cell gives its lowest; beyond
    /// `unknown_fill_cells`, the fallback. The default (1) is the eight neighbours.
    #[test]
    fn wider_fills_take_the_lowest_known_cell_of_the_nearest_ring() {
        let cfg = |cells| ElevationMapConfig {
            unknown_fill_cells: cells,
            ..Default::default()
        };
        // Known: (0, 0) at 0.3, (3, 0) at 0.1, (0, -3) at 0.05 (cells of 5 cm).
        let points = [[0.02, 0.02, 0.3], [0.17, 0.02, 0.1], [0.02, -0.13, 0.05]];
        let dots = [[0.12, 0.02], [0.07, 0.12], [0.32, 0.32], [-0.08, 0.02]];
        let read = |cells| {
            let mut m = ElevationMap::new(cfg(cells), 0.0, 0.0).unwrap();
            m.integrate(&points, &[1e-4; 3]);
            let mut out = [0.0; 4];
            m.sample(&dots, -0.5, &mut out);
            out
        };
        // Dot cells: (2, 0) has (3, 0) on ring 1; (1, 2) has (0, 0) and (3, 0) both on ring 2,
        // the lower 0.1; (6, 6) has its nearest known cells, (0, 0) and (3, 0), on ring 6;
        // (−2, 0) has (0, 0) on ring 2, before (0, −3) on ring 3.
        assert_eq!(read(0), [-0.5, -0.5, -0.5, -0.5]);
        assert_eq!(read(1), [0.1, -0.5, -0.5, -0.5]);
        assert_eq!(read(2), [0.1, 0.1, -0.5, 0.3]);
        assert_eq!(read(3), [0.1, 0.1, -0.5, 0.3]);
        assert_eq!(read(6), [0.1, 0.1, 0.1, 0.3]);
        assert_eq!(cfg(1), ElevationMapConfig::default());
    }

    #[test]
    fn integrate_from_sensor_uses_the_range() {
        let mut m = map();
        let mut var = Vec::new();
        m.integrate_from_sensor(&[[0.0, 0.0, 0.0]], [0.0, 3.0, 4.0], 0.001, &mut var);
        assert!((var[0] - 0.025).abs() < 1e-7, "α_d · 5²");
        assert!(
            (m.variance_at(0.0, 0.0) - 0.009).abs() < 1e-9,
            "clamped to the ceiling"
        );
    }

    #[test]
    fn bad_configs_are_named() {
        let bad = ElevationMapConfig {
            resolution: 0.0,
            ..Default::default()
        };
        assert!(
            ElevationMap::new(bad, 0.0, 0.0)
                .unwrap_err()
                .contains("resolution")
        );
        let bad = ElevationMapConfig {
            min_variance: 1.0,
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().contains("min_variance"));
    }
}

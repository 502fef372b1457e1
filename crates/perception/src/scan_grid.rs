//! The scan-dot pattern: a square grid of points around the base, aligned with its heading.
//!
//! The paper's 441 scan dots are a 21 × 21 grid; its "one-metre intervals" would span 20 m, so we
//! read it as 0.1 m spacing (a 2 m × 2 m patch), centred on the base and optionally shifted
//! forward. Spacing, size and offset are config.

use serde::{Deserialize, Serialize};

/// Layout of the scan-dot grid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScanGridConfig {
    /// Dots along the heading (x).
    pub num_x: usize,
    /// Dots across the heading (y).
    pub num_y: usize,
    /// Distance between neighbouring dots (m).
    pub spacing: f64,
    /// Shift of the grid centre along the heading (m); positive looks ahead.
    pub forward_offset: f64,
}

impl Default for ScanGridConfig {
    fn default() -> Self {
        Self {
            num_x: 21,
            num_y: 21,
            spacing: 0.1,
            forward_offset: 0.0,
        }
    }
}

/// The dots in the base's yaw frame, row-major (: `index = iy * num_x + ix`).
#[derive(Clone, Debug)]
pub struct ScanGrid {
    local: Vec<[f64; 2]>,
}

impl ScanGrid {
    /// Lays out the grid; dot `(ix, iy)` is at `x = (ix − (nx−1)/2)·s + offset`,
    /// `y = (iy − (ny−1)/2)·s` in the yaw frame.
    pub fn new(cfg: &ScanGridConfig) -> Self {
        let cx = 0.5 * (cfg.num_x.saturating_sub(1)) as f64;
        let cy = 0.5 * (cfg.num_y.saturating_sub(1)) as f64;
        let mut local = Vec::with_capacity(cfg.num_x * cfg.num_y);
        for iy in 0..cfg.num_y {
            for ix in 0..cfg.num_x {
                local.push([
                    (ix as f64 - cx) * cfg.spacing + cfg.forward_offset,
                    (iy as f64 - cy) * cfg.spacing,
                ]);
            }
        }
        Self { local }
    }

    /// Number of dots.
    pub fn len(&self) -> usize {
        self.local.len()
    }

    /// True when the grid has no dots.
    pub fn is_empty(&self) -> bool {
        self.local.is_empty()
    }

    /// Dots in the yaw frame.
    pub fn local(&self) -> &[[f64; 2]] {
        &self.local
    }

    /// World xy of every dot for a base at `(x, y)` with heading `yaw`, written into `out`.
    pub fn world_points(&self, x: f64, y: f64, yaw: f64, out: &mut [[f64; 2]]) {
        let (s, c) = yaw.sin_cos();
        for (o, p) in out.iter_mut().zip(&self.local) {
            *o = [x + c * p[0] - s * p[1], y + s * p[0] + c * p[1]];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_grid_is_441_dots_two_metres_wide() {
        let g = ScanGrid::new(&ScanGridConfig::default());
        assert_eq!(g.len(), 441);
        let xs: Vec<f64> = g.local().iter().map(|p| p[0]).collect();
        let (lo, hi) = xs
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
        assert!((lo + 1.0).abs() < 1e-12 && (hi - 1.0).abs() < 1e-12);
        assert_eq!(g.local()[220], [0.0, 0.0]); // the centre dot
    }

    #[test]
    fn world_points_rotate_with_the_heading() {
        let g = ScanGrid::new(&ScanGridConfig {
            num_x: 3,
            num_y: 1,
            spacing: 1.0,
            forward_offset: 0.0,
        });
        let mut out = [[0.0; 2]; 3];
        g.world_points(10.0, 5.0, std::f64::consts::FRAC_PI_2, &mut out);
        // The dot ahead of the base (local +x) lies along world +y when facing +y.
        assert!((out[2][0] - 10.0).abs() < 1e-12 && (out[2][1] - 6.0).abs() < 1e-12);
    }
}

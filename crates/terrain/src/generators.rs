//! One generator per terrain shape, each writing one tile of the grid.
//!
//! Shapes are laid out around the tile centre, where robots spawn, using the square ("ring")
//! distance `max(|x|, |y|)`, so that a robot meets the same profile whichever way it walks out.
//! Ground away from a shape's features is at height 0, like the border; slopes and stairs are
//! shifted so that their outer edge is at 0 and neighbouring tiles join without cliffs. The spawn
//! platform is always flat, at whatever height the shape puts it (a pit's floor, a pyramid's top,
//! 0 otherwise).

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::config::{TerrainConfig, TileParams};

/// Slack for lengths compared at grid vertices, whose coordinates carry rounding error.
const EPS: f64 = 1e-9;

/// Placement attempts per obstacle before a tile settles for fewer boxes.
const TRIES_PER_OBSTACLE: usize = 50;

/// A tile's window of the height grid: vertices `origin + (i, j)`, `i < cells[0]`, `j < cells[1]`.
/// The vertex row and column on the far edges belong to the next tile or to the border.
pub(crate) struct Tile<'a> {
    pub(crate) heights: &'a mut [f32],
    pub(crate) nx: usize,
    pub(crate) origin: [usize; 2],
    pub(crate) cells: [usize; 2],
    pub(crate) scale: f64,
}

impl Tile<'_> {
    /// Half the tile's size (m).
    fn half(&self) -> [f64; 2] {
        self.cells.map(|c| c as f64 * self.scale / 2.0)
    }

    /// Sets every vertex to `f([x, y])`, with `[x, y]` relative to the tile centre (m).
    fn fill(&mut self, mut f: impl FnMut([f64; 2]) -> f64) {
        let half = self.half();
        for j in 0..self.cells[1] {
            let row = (self.origin[1] + j) * self.nx + self.origin[0];
            let y = j as f64 * self.scale - half[1];
            for i in 0..self.cells[0] {
                self.heights[row + i] = f([i as f64 * self.scale - half[0], y]) as f32;
            }
        }
    }

    /// Sets the vertices inside the rectangle `[lo, hi]` (relative to the tile centre, m) to `h`.
    fn fill_rect(&mut self, lo: [f64; 2], hi: [f64; 2], h: f64) {
        let half = self.half();
        let first = |k: usize| ((lo[k] + half[k]) / self.scale - EPS).ceil().max(0.0) as usize;
        let end = |k: usize| {
            (((hi[k] + half[k]) / self.scale + EPS).floor() as usize + 1).min(self.cells[k])
        };
        for j in first(1)..end(1) {
            let row = (self.origin[1] + j) * self.nx + self.origin[0];
            self.heights[row + first(0)..row + end(0)].fill(h as f32);
        }
    }
}

/// Square distance from the tile centre: the rings of every shape are its level sets.
fn ring_distance([x, y]: [f64; 2]) -> f64 {
    x.abs().max(y.abs())
}

/// Writes the tile's shape; `rng` is the tile's own stream.
pub(crate) fn generate(
    tile: &mut Tile,
    params: TileParams,
    config: &TerrainConfig,
    rng: &mut ChaCha8Rng,
) {
    let spawn = config.spawn_platform / 2.0;
    match params {
        TileParams::Flat => tile.fill(|_| 0.0),
        TileParams::Rough { amplitude } => rough(tile, amplitude, config.rough_lattice, spawn, rng),
        TileParams::Slope { grade } => pyramid(tile, spawn, |run| grade * run),
        TileParams::Stairs {
            step_height,
            step_width,
        } => stairs(tile, step_height, step_width, spawn),
        TileParams::Platform { height } => {
            ring(tile, config.ring_offset, config.platform_width, height)
        }
        TileParams::Gap { width, depth } => {
            let offsets: Vec<f64> = (0..config.gap_count)
                .map(|k| config.ring_offset + k as f64 * config.gap_spacing)
                .collect();
            rings(tile, &offsets, width, -depth)
        }
        TileParams::Obstacles { height } => {
            obstacles(
                tile,
                height,
                config.obstacle_size,
                config.obstacle_count,
                spawn,
                rng,
            );
        }
    }
}

/// Uniform noise in `±amplitude` on a `lattice`-spaced grid, bilinearly upsampled, so the
/// roughness has the same wavelength whatever the grid spacing; zero on the spawn platform.
fn rough(tile: &mut Tile, amplitude: f64, lattice: f64, spawn: f64, rng: &mut ChaCha8Rng) {
    let half = tile.half();
    let nodes = half.map(|h| (2.0 * h / lattice).ceil() as usize + 1);
    let noise: Vec<f64> = (0..nodes[0] * nodes[1])
        .map(|_| rng.random_range(-amplitude..=amplitude))
        .collect();
    let at = |a: usize, b: usize| noise[b * nodes[0] + a];
    tile.fill(|p| {
        if ring_distance(p) <= spawn + EPS {
            return 0.0;
        }
        let [(a, u), (b, v)] = [0, 1].map(|k| {
            let g = (p[k] + half[k]) / lattice;
            let i = (g as usize).min(nodes[k] - 2);
            (i, g - i as f64)
        });
        let bottom = at(a, b) * (1.0 - u) + at(a + 1, b) * u;
        let top = at(a, b + 1) * (1.0 - u) + at(a + 1, b + 1) * u;
        bottom * (1.0 - v) + top * v
    });
}

/// A square pyramid whose height, going outward from the spawn platform's edge, is
/// `profile(run)`; shifted so that the tile's edge (at the inscribed square) is at 0.
fn pyramid(tile: &mut Tile, spawn: f64, profile: impl Fn(f64) -> f64) {
    let edge = tile.half()[0].min(tile.half()[1]);
    let outer = profile(edge - spawn);
    tile.fill(|p| profile(ring_distance(p).clamp(spawn, edge) - spawn) - outer);
}

/// Pyramid stairs: ring `k` (from 1, outward from the spawn platform) is `k · rise` above the
/// platform and `width` wide; the outermost ring may be cut by the tile's edge.
fn stairs(tile: &mut Tile, rise: f64, width: f64, spawn: f64) {
    pyramid(tile, spawn, |run| {
        rise * (run / width - EPS).ceil().max(0.0)
    });
}

/// A square ring at height `h` whose inner edge is `offset` from the centre, `width` wide;
/// 0 elsewhere. A raised ring is the platform, a sunk one the gap.
fn ring(tile: &mut Tile, offset: f64, width: f64, h: f64) {
    rings(tile, &[offset], width, h)
}

/// Concentric [`ring`]s, one per inner-edge offset.
fn rings(tile: &mut Tile, offsets: &[f64], width: f64, h: f64) {
    tile.fill(|p| {
        let d = ring_distance(p);
        let inside = |offset: f64| d > offset + EPS && d <= offset + width + EPS;
        if offsets.iter().any(|&o| inside(o)) {
            h
        } else {
            0.0
        }
    });
}

/// `count` axis-aligned boxes, each `±height` (random sign) with sides drawn from `size`, placed
/// uniformly inside the tile but never touching the spawn platform. Later boxes overwrite earlier
/// ones, so every height stays in `{−height, 0, height}`.
fn obstacles(
    tile: &mut Tile,
    height: f64,
    size: [f64; 2],
    count: usize,
    spawn: f64,
    rng: &mut ChaCha8Rng,
) {
    tile.fill(|_| 0.0);
    let half = tile.half();
    let mut placed = 0;
    for _ in 0..count * TRIES_PER_OBSTACLE {
        if placed == count {
            break;
        }
        let side = [0, 1].map(|_| rng.random_range(size[0]..=size[1]));
        let centre = [0, 1].map(|k| {
            let room = half[k] - side[k] / 2.0;
            rng.random_range(-room..=room)
        });
        let h = if rng.random_bool(0.5) {
            height
        } else {
            -height
        };
        let touches_spawn = (0..2).all(|k| centre[k].abs() <= spawn + side[k] / 2.0 + EPS);
        if !touches_spawn {
            let lo = [0, 1].map(|k| centre[k] - side[k] / 2.0);
            let hi = [0, 1].map(|k| centre[k] + side[k] / 2.0);
            tile.fill_rect(lo, hi, h);
            placed += 1;
        }
    }
}

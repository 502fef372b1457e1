//! Ray casts against the triangulated surface, for the simulated depth camera.
//!
//! The ray walks the grid cell by cell in the order it crosses them (Amanatides & Woo, "A Fast
//! Voxel Traversal Algorithm", 1987), so the first hit found is the nearest and the cost grows
//! with the ray's length in cells, not with the grid's size. Inside a cell the ray crosses the
//! split diagonal at most once; on each side the gap between ray and triangle plane is linear in
//! the ray parameter, so its sign change gives the hit without a general ray–triangle test.
//!
//! Most of a camera ray's cells lie well below it: where the ray passes above the highest corner
//! of a whole block of cells ([`BLOCK`] × [`BLOCK`]), the walk leaves the block in one go, with
//! no test and no per-cell branch (camera rays over the default terrain take about a third of
//! the cell-by-cell time; docs/BENCHMARKS.md). It makes the same additions per axis as stepping
//! cell by cell, so the walk after the block and the hits are the same to the bit (a test below
//! holds that): training through the camera gives the same weights as before.

use crate::grid::{BLOCK, Cell, Heightfield};

/// A ray in grid units: xy divided by the grid spacing, z in metres, parameter `t` in metres.
struct Ray {
    origin: [f64; 3],
    dir: [f64; 3],
}

impl Ray {
    fn at(&self, t: f64) -> [f64; 3] {
        std::array::from_fn(|k| self.origin[k] + self.dir[k] * t)
    }
}

/// Where the cell-by-cell walk stands: the cell, and per axis the `t` of the next cell boundary
/// crossed and the `t` between boundaries (infinite for an axis the ray does not move along).
struct Walk {
    cell: [usize; 2],
    next: [f64; 2],
    delta: [f64; 2],
    /// Whether the ray moves towards higher cell indices, per axis.
    up: [bool; 2],
    /// Last cell index per axis.
    last: [usize; 2],
    /// Where the walk entered the cell.
    t: f64,
}

impl Walk {
    /// The walk from the ray's point at `t`, which lies over the grid's footprint.
    fn new(field: &Heightfield, ray: &Ray, t: f64) -> Self {
        let start = ray.at(t);
        let last = [field.nx() - 2, field.ny() - 2];
        let cell = std::array::from_fn(|k| (start[k].max(0.0) as usize).min(last[k]));
        let mut next = [f64::INFINITY; 2];
        let mut delta = [f64::INFINITY; 2];
        for k in 0..2 {
            let d = ray.dir[k];
            if d != 0.0 {
                let boundary = cell[k] as f64 + if d > 0.0 { 1.0 } else { 0.0 };
                next[k] = t + (boundary - start[k]) / d;
                delta[k] = 1.0 / d.abs();
            }
        }
        let up = [ray.dir[0] > 0.0, ray.dir[1] > 0.0];
        Self {
            cell,
            next,
            delta,
            up,
            last,
            t,
        }
    }

    /// Into the next cell, leaving the current one at `t_out`; `None` off the grid.
    fn step(&mut self, t_out: f64) -> Option<()> {
        let k = if self.next[0] < self.next[1] { 0 } else { 1 };
        let step = if self.up[k] {
            self.cell[k].checked_add(1)
        } else {
            self.cell[k].checked_sub(1)
        };
        self.cell[k] = step.filter(|&c| c <= self.last[k])?;
        self.next[k] += self.delta[k];
        self.t = t_out;
        Some(())
    }
}

/// What [`Heightfield::skip_block`] did.
enum Skip {
    /// The ray may hit a cell of the block: test them one by one.
    Enter,
    /// Walked out of the block into the next one, which is on the grid.
    Left,
    /// The ray ends above the block, or leaves the grid from it: no hit.
    Ended,
}

impl Heightfield {
    /// Distance along the ray `origin + t · dir` (world metres; `dir` a unit vector, so that `t`
    /// is a distance) to its first hit with the surface, for `t ∈ [0, max_dist]`; `None` if it
    /// hits nothing. Allocates nothing.
    ///
    /// Only the surface over the grid's footprint can be hit: unlike
    /// [`height_at`](Self::height_at), the edge heights do not extend outward. The grid is solid
    /// below its surface, as MuJoCo's heightfield is: a ray that starts below the surface hits at
    /// `t = 0`, and one that reaches the footprint's edge below the surface hits that side.
    pub fn raycast(&self, origin: [f64; 3], dir: [f64; 3], max_dist: f64) -> Option<f64> {
        let inv = 1.0 / self.horizontal_scale();
        let ray = Ray {
            origin: [origin[0] * inv, origin[1] * inv, origin[2]],
            dir: [dir[0] * inv, dir[1] * inv, dir[2]],
        };
        let (t, t_end) = self.clip(&ray, max_dist)?;
        let mut walk = Walk::new(self, &ray, t);
        let mut block = None;
        loop {
            let here = [walk.cell[0] / BLOCK, walk.cell[1] / BLOCK];
            if block != Some(here) {
                block = Some(here);
                match self.skip_block(&ray, &mut walk, here, t_end) {
                    Skip::Left => continue,
                    Skip::Ended => return None,
                    Skip::Enter => {}
                }
            }
            let t_out = walk.next[0].min(walk.next[1]).min(t_end);
            if let Some(hit) = self.hit_in_cell(&ray, walk.cell, walk.t, t_out) {
                return Some(hit);
            }
            if t_out >= t_end {
                return None;
            }
            walk.step(t_out)?;
        }
    }

    /// If the ray passes above every cell of `block` that the walk crosses, walks out of the
    /// block without testing them; the walk's state is then the one stepping cell by cell
    /// reaches (the same additions in the same order per axis: only the interleaving of the two
    /// axes is worked out at once, and it follows from comparing their boundary times).
    fn skip_block(&self, ray: &Ray, walk: &mut Walk, [bx, by]: [usize; 2], t_end: f64) -> Skip {
        // Per axis: how many boundary crossings it takes to leave the block, and the t of the
        // last of them (infinite for an axis the ray does not move along).
        let mut steps = [0; 2];
        let mut edge = [f64::INFINITY; 2];
        for (k, b) in [bx, by].into_iter().enumerate() {
            if walk.delta[k].is_finite() {
                steps[k] = if walk.up[k] {
                    (b + 1) * BLOCK - walk.cell[k]
                } else {
                    walk.cell[k] + 1 - b * BLOCK
                };
                edge[k] = walk.next[k];
                for _ in 1..steps[k] {
                    edge[k] += walk.delta[k];
                }
            }
        }
        // The walk steps along x while x's boundary comes strictly first.
        let out = if edge[0] < edge[1] { 0 } else { 1 };
        let exit = edge[out];
        // The ray's height is monotonic in t (in floating point too), so its lowest point over
        // these cells is where the walk enters them (rising) or where it stops (falling).
        let (oz, dz) = (ray.origin[2], ray.dir[2]);
        let lowest = oz + dz * if dz < 0.0 { exit.min(t_end) } else { walk.t };
        if lowest <= self.block_max(bx, by) {
            return Skip::Enter;
        }
        if exit >= t_end {
            return Skip::Ended;
        }
        // Crossings of the other axis before the exit: ties go to y, as in `Walk::step`.
        let other = 1 - out;
        let first = |t: f64| if other == 1 { t <= exit } else { t < exit };
        let (mut crossed, mut next) = (0, walk.next[other]);
        while crossed < steps[other] && first(next) {
            next += walk.delta[other];
            crossed += 1;
        }
        walk.next[other] = next;
        walk.next[out] = exit + walk.delta[out];
        for (k, n) in [(other, crossed), (out, steps[out])] {
            let cell = if walk.up[k] {
                walk.cell[k].checked_add(n)
            } else {
                walk.cell[k].checked_sub(n)
            };
            match cell.filter(|&c| c <= walk.last[k]) {
                Some(c) => walk.cell[k] = c,
                None => return Skip::Ended,
            }
        }
        walk.t = exit;
        Skip::Left
    }

    /// The part `[t_start, t_end]` of `[0, max_dist]` that can hold the first hit: over the
    /// footprint, and not yet above the highest point (rising) or below the lowest (falling:
    /// by then it has hit).
    fn clip(&self, ray: &Ray, max_dist: f64) -> Option<(f64, f64)> {
        let size = [(self.nx() - 1) as f64, (self.ny() - 1) as f64];
        let (mut t0, mut t1) = (0.0_f64, max_dist);
        for ((&o, &d), size) in ray.origin.iter().zip(&ray.dir).zip(size) {
            if d == 0.0 {
                if !(0.0..=size).contains(&o) {
                    return None;
                }
            } else {
                let (a, b) = (-o / d, (size - o) / d);
                t0 = t0.max(a.min(b));
                t1 = t1.min(a.max(b));
            }
        }
        let (oz, dz) = (ray.origin[2], ray.dir[2]);
        if dz < 0.0 {
            t1 = t1.min(((self.min_height() - oz) / dz).max(t0));
        } else {
            t1 = t1.min((self.max_height() - oz) / dz.abs());
        }
        (t0 <= t1).then_some((t0, t1))
    }

    /// First hit inside cell `[ix, iy]` for `t ∈ [t_in, t_out]`.
    fn hit_in_cell(&self, ray: &Ray, [ix, iy]: [usize; 2], t_in: f64, t_out: f64) -> Option<f64> {
        let cell = self.cell(ix, iy);
        let (a, b) = (ray.at(t_in), ray.at(t_out));
        if a[2].min(b[2]) > cell.max() {
            return None;
        }
        let local = |p: [f64; 3]| [p[0] - ix as f64, p[1] - iy as f64, p[2]];
        let (a, b) = (local(a), local(b));
        let (side_a, side_b) = (Cell::side(a[0], a[1]), Cell::side(b[0], b[1]));
        // Where the ray crosses the diagonal, if it does inside this cell.
        let t_split = if (side_a >= 0.0) != (side_b >= 0.0) {
            t_in + (t_out - t_in) * side_a / (side_a - side_b)
        } else {
            t_out
        };
        let gap = |plane: [f64; 3], t: f64| {
            let p = local(ray.at(t));
            p[2] - (plane[0] + plane[1] * p[0] + plane[2] * p[1])
        };
        for (t0, t1, first) in [
            (t_in, t_split, side_a >= 0.0),
            (t_split, t_out, side_b >= 0.0),
        ] {
            let plane = cell.plane(first);
            let (g0, g1) = (gap(plane, t0), gap(plane, t1));
            if g0 <= 0.0 {
                return Some(t0);
            }
            if g1 <= 0.0 {
                return Some(t0 + (t1 - t0) * g0 / (g0 - g1));
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The walk without the blocks: every cell crossed is tested.
    fn raycast_cell_by_cell(
        field: &Heightfield,
        origin: [f64; 3],
        dir: [f64; 3],
        max_dist: f64,
    ) -> Option<f64> {
        let inv = 1.0 / field.horizontal_scale();
        let ray = Ray {
            origin: [origin[0] * inv, origin[1] * inv, origin[2]],
            dir: [dir[0] * inv, dir[1] * inv, dir[2]],
        };
        let (t, t_end) = field.clip(&ray, max_dist)?;
        let mut walk = Walk::new(field, &ray, t);
        loop {
            let t_out = walk.next[0].min(walk.next[1]).min(t_end);
            if let Some(hit) = field.hit_in_cell(&ray, walk.cell, walk.t, t_out) {
                return Some(hit);
            }
            if t_out >= t_end {
                return None;
            }
            walk.step(t_out)?;
        }
    }

    #[test]
    fn skipping_blocks_finds_the_hits_of_the_cell_by_cell_walk_to_the_bit() {
        // Rough ground with steps and spikes, 5 cm cells, and camera-like rays from above it
        // (plus some level, rising and long ones) crossing many blocks.
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (nx, ny) = (203, 157);
        let heights = (0..nx * ny)
            .map(|i| {
                let (x, y) = ((i % nx) as f32, (i / nx) as f32);
                let steps = 0.15 * ((x / 13.0).floor() + (y / 29.0).floor());
                let spike = if rng.random::<f32>() < 0.002 {
                    0.6
                } else {
                    0.0
                };
                steps + 0.02 * rng.random::<f32>() + spike
            })
            .collect();
        let field = Heightfield::new(nx, ny, 0.05, heights).unwrap();
        let (mut hits, mut misses) = (0, 0);
        for i in 0..20_000 {
            let origin = [
                rng.random_range(-0.5..11.0),
                rng.random_range(-0.5..8.3),
                rng.random_range(-0.2..3.5),
            ];
            let mut dir: [f64; 3] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            match i % 10 {
                0 => dir[2] = 0.0,
                1 => dir[0] = 0.0,
                2 => dir = [0.0, 0.0, -1.0],
                _ => {}
            }
            let n = dir.iter().map(|d| d * d).sum::<f64>().sqrt();
            let dir = dir.map(|d| d / n);
            let max_dist = if i % 7 == 0 {
                f64::INFINITY
            } else {
                rng.random_range(0.1..6.0)
            };
            let want = raycast_cell_by_cell(&field, origin, dir, max_dist);
            let got = field.raycast(origin, dir, max_dist);
            assert_eq!(
                got.map(f64::to_bits),
                want.map(f64::to_bits),
                "ray {i} from {origin:?} along {dir:?} to {max_dist}: {got:?} vs {want:?}"
            );
            if want.is_some() {
                hits += 1
            } else {
                misses += 1
            }
        }
        assert!(
            hits > 5_000 && misses > 2_000,
            "{hits} hits, {misses} misses"
        );

        // Rays along a diagonal through vertices: both axes' boundaries come at the same t at
        // every step, and the walk breaks each tie towards y (exact with a power-of-two grid).
        let field = Heightfield::new(nx, ny, 0.0625, field.heights().to_vec()).unwrap();
        for i in 0..2_000 {
            let (ix, iy) = (rng.random_range(0..nx - 1), rng.random_range(0..ny - 1));
            let origin = [ix, iy].map(|c| 0.0625 * (c as f64 + 0.5));
            let origin = [origin[0], origin[1], rng.random_range(0.5..3.0)];
            let [sx, sy] = [0, 1].map(|_| if rng.random::<bool>() { 1.0 } else { -1.0 });
            let down = rng.random_range(0.1..1.0);
            let n = (2.0_f64 + down * down).sqrt();
            let dir = [sx / n, sy / n, -down / n];
            let want = raycast_cell_by_cell(&field, origin, dir, 6.0);
            let got = field.raycast(origin, dir, 6.0);
            assert_eq!(
                got.map(f64::to_bits),
                want.map(f64::to_bits),
                "diagonal ray {i}"
            );
        }
    }

    fn tilted() -> Heightfield {
        // z = 0.1·x over a 0.5 m grid.
        let (nx, ny) = (5, 4);
        let heights = (0..nx * ny)
            .map(|i| (0.1 * 0.5 * (i % nx) as f64) as f32)
            .collect();
        Heightfield::new(nx, ny, 0.5, heights).unwrap()
    }

    #[test]
    fn vertical_ray_hits_at_the_surface_height() {
        let field = tilted();
        let t = field
            .raycast([1.3, 0.7, 2.0], [0.0, 0.0, -1.0], 10.0)
            .unwrap();
        assert!((t - (2.0 - 0.13)).abs() < 1e-6, "{t}");
    }

    #[test]
    fn ray_hits_an_inclined_plane_analytically() {
        // Ray from (0, 1, 1) along (a, 0, −c) meets z = 0.1 x at 1 − c t = 0.1 a t.
        let field = tilted();
        let (a, c) = (0.8_f64, 0.6_f64);
        let t = field.raycast([0.0, 1.0, 1.0], [a, 0.0, -c], 10.0).unwrap();
        assert!((t - 1.0 / (c + 0.1 * a)).abs() < 1e-6, "{t}");
    }

    #[test]
    fn rays_that_miss_return_none() {
        let field = tilted();
        assert_eq!(field.raycast([1.0, 1.0, 1.0], [0.0, 0.6, 0.8], 10.0), None);
        assert_eq!(field.raycast([1.0, 1.0, 1.0], [0.0, 0.0, -1.0], 0.5), None);
        // Passes over the whole grid before it comes down.
        assert_eq!(
            field.raycast([-1.0, 1.0, 0.5], [0.9, 0.0, -0.05], 50.0),
            None
        );
        // Starts outside the footprint and never enters it.
        assert_eq!(field.raycast([-1.0, 1.0, 1.0], [0.0, 0.0, -1.0], 5.0), None);
    }

    #[test]
    fn ray_from_outside_enters_the_footprint() {
        let field = tilted();
        // Meets z = 0.1 x where 1 − 0.6 t = 0.1 (−1 + 0.8 t), at t = 1.1 / 0.68 (x ≈ 0.29).
        let t = field
            .raycast([-1.0, 0.8, 1.0], [0.8, 0.0, -0.6], 10.0)
            .unwrap();
        assert!((t - 1.1 / 0.68).abs() < 1e-9, "{t}");
        // Reaches the footprint's edge (t = 1.25) below the surface: hits the grid's side there.
        let t = field
            .raycast([-1.0, 0.8, 0.2], [0.8, 0.0, -0.6], 10.0)
            .unwrap();
        assert!((t - 1.25).abs() < 1e-9, "{t}");
    }

    #[test]
    fn unbounded_rays_end_at_the_grid_heights() {
        let field = tilted();
        let t = field
            .raycast([1.3, 0.7, 2.0], [0.0, 0.0, -1.0], f64::INFINITY)
            .unwrap();
        assert!((t - (2.0 - 0.13)).abs() < 1e-6, "{t}");
        assert_eq!(
            field.raycast([0.1, 0.1, 1.0], [1.0, 0.0, 0.0], f64::INFINITY),
            None
        );
        assert_eq!(
            field.raycast([0.1, 0.1, 1.0], [0.0, 0.0, 1.0], f64::INFINITY),
            None
        );
        // Level, at z = 0.1: over the surface until x = 1, where z = 0.1 x meets it.
        let t = field
            .raycast([0.2, 0.1, 0.1], [1.0, 0.0, -0.0], f64::INFINITY)
            .unwrap();
        assert!((t - 0.8).abs() < 1e-6, "{t}");
    }

    #[test]
    fn ray_starting_below_the_surface_hits_at_zero() {
        assert_eq!(
            tilted().raycast([1.0, 1.0, -0.5], [0.0, 0.6, 0.8], 10.0),
            Some(0.0)
        );
    }
}

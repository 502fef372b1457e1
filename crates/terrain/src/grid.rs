//! The height grid and the surface it stands for.
//!
//! The surface is the one MuJoCo collides with: each grid cell is split into two triangles
//! (MuJoCo's `mj_rayHfield` and heightfield collision use the diagonal from corner `(c, r)` to
//! `(c + 1, r + 1)`). Queries interpolate on those triangles rather than bilinearly, so that what
//! the policy's scan dots and the depth camera see is exactly what the feet touch.

use crate::error::{Result, TerrainError};

/// A regular grid of heights over the xy plane.
///
/// Vertex `(ix, iy)` sits at world `x = ix · horizontal_scale`, `y = iy · horizontal_scale`
/// (the world origin is the corner vertex `(0, 0)`) and its height is `heights[iy * nx + ix]`,
/// x fastest. That is MuJoCo's `hfield_data` order with `ncol = nx`, `nrow = ny`.
#[derive(Clone, PartialEq)]
pub struct Heightfield {
    heights: Vec<f32>,
    nx: usize,
    ny: usize,
    scale: f64,
    /// `1 / scale`: height queries run 441 times per env step, and a multiply is cheaper than
    /// a divide.
    inv_scale: f64,
    min_height: f64,
    max_height: f64,
    /// Highest corner of each block of [`BLOCK`] × [`BLOCK`] cells, x fastest: a ray cast skips
    /// the surface tests of every cell of a block it passes above.
    block_max: Vec<f64>,
    /// Blocks along x.
    blocks_x: usize,
}

/// Cells per side of the blocks whose highest corner [`Heightfield::block_max`] holds.
pub(crate) const BLOCK: usize = 8;

impl std::fmt::Debug for Heightfield {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Heightfield")
            .field("nx", &self.nx)
            .field("ny", &self.ny)
            .field("horizontal_scale", &self.scale)
            .field("min_height", &self.min_height)
            .field("max_height", &self.max_height)
            .finish_non_exhaustive()
    }
}

impl Heightfield {
    /// Wraps a grid of `nx × ny` finite heights (m) spaced `horizontal_scale` (m) apart.
    pub fn new(nx: usize, ny: usize, horizontal_scale: f64, heights: Vec<f32>) -> Result<Self> {
        let bad = |reason: String| Err(TerrainError::InvalidGrid(reason));
        if nx < 2 || ny < 2 {
            return bad(format!(
                "a grid needs at least 2 × 2 vertices, got {nx} × {ny}"
            ));
        }
        if heights.len() != nx * ny {
            return bad(format!(
                "{} heights given for {nx} × {ny} vertices",
                heights.len()
            ));
        }
        if !(horizontal_scale > 0.0 && horizontal_scale.is_finite()) {
            return bad(format!(
                "horizontal_scale = {horizontal_scale} must be positive"
            ));
        }
        if let Some(i) = heights.iter().position(|h| !h.is_finite()) {
            return bad(format!(
                "height {} at vertex ({}, {}) is not finite",
                heights[i],
                i % nx,
                i / nx
            ));
        }
        let (min, max) = heights
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &h| {
                (lo.min(h), hi.max(h))
            });
        let (block_max, blocks_x) = block_maxima(&heights, nx, ny);
        Ok(Self {
            heights,
            nx,
            ny,
            scale: horizontal_scale,
            inv_scale: 1.0 / horizontal_scale,
            min_height: f64::from(min),
            max_height: f64::from(max),
            block_max,
            blocks_x,
        })
    }

    /// Highest corner of any cell in block `[bx, by]` (cells `BLOCK · bx ..` along x, likewise
    /// y): no point of those cells' surface is higher.
    #[inline(always)]
    pub(crate) fn block_max(&self, bx: usize, by: usize) -> f64 {
        self.block_max[by * self.blocks_x + bx]
    }

    /// Heights (m), `heights[iy * nx + ix]`.
    pub fn heights(&self) -> &[f32] {
        &self.heights
    }

    /// Vertices along x.
    pub fn nx(&self) -> usize {
        self.nx
    }

    /// Vertices along y.
    pub fn ny(&self) -> usize {
        self.ny
    }

    /// Grid spacing (m).
    pub fn horizontal_scale(&self) -> f64 {
        self.scale
    }

    /// Size of the grid's footprint, `[(nx − 1) · scale, (ny − 1) · scale]` (m).
    pub fn extent(&self) -> [f64; 2] {
        [
            (self.nx - 1) as f64 * self.scale,
            (self.ny - 1) as f64 * self.scale,
        ]
    }

    /// Lowest height in the grid (m).
    pub fn min_height(&self) -> f64 {
        self.min_height
    }

    /// Highest height in the grid (m).
    pub fn max_height(&self) -> f64 {
        self.max_height
    }

    /// Height of vertex `(ix, iy)` (m).
    ///
    /// # Panics
    /// If the vertex is outside the grid.
    pub fn vertex(&self, ix: usize, iy: usize) -> f64 {
        assert!(
            ix < self.nx && iy < self.ny,
            "vertex ({ix}, {iy}) outside {} × {}",
            self.nx,
            self.ny
        );
        f64::from(self.heights[iy * self.nx + ix])
    }

    /// Surface height at world `(x, y)` (m), interpolated on the cell's triangles. Outside the
    /// footprint the point is clamped onto it, so the edge heights extend outward.
    #[inline]
    pub fn height_at(&self, x: f64, y: f64) -> f64 {
        let (ix, u) = self.locate(x, self.nx);
        let (iy, v) = self.locate(y, self.ny);
        self.cell(ix, iy).height(u, v)
    }

    /// [`height_at`](Self::height_at) for each `[x, y]` in `points`, written to `out`.
    ///
    /// # Panics
    /// If `out` is shorter than `points`.
    pub fn heights_at(&self, points: &[[f64; 2]], out: &mut [f32]) {
        assert!(
            out.len() >= points.len(),
            "{} outputs for {} points",
            out.len(),
            points.len()
        );
        for (&[x, y], h) in points.iter().zip(out) {
            *h = self.height_at(x, y) as f32;
        }
    }

    /// Cell index along one axis holding world coordinate `x` (clamped onto the grid), and the
    /// position inside that cell in `[0, 1]`.
    #[inline(always)]
    fn locate(&self, x: f64, n: usize) -> (usize, f64) {
        let g = (x * self.inv_scale).clamp(0.0, (n - 1) as f64);
        let i = (g as usize).min(n - 2);
        (i, g - i as f64)
    }

    /// The cell whose lower corner is vertex `(ix, iy)`.
    #[inline(always)]
    pub(crate) fn cell(&self, ix: usize, iy: usize) -> Cell {
        let row = iy * self.nx + ix;
        let h = |i: usize| f64::from(self.heights[i]);
        Cell {
            h00: h(row),
            h10: h(row + 1),
            h01: h(row + self.nx),
            h11: h(row + self.nx + 1),
        }
    }
}

/// The highest vertex of each block of `BLOCK × BLOCK` cells (the vertices on its edges
/// included, as its cells' corners), and the number of blocks along x.
fn block_maxima(heights: &[f32], nx: usize, ny: usize) -> (Vec<f64>, usize) {
    let blocks = |n: usize| (n - 1).div_ceil(BLOCK);
    let (bx_n, by_n) = (blocks(nx), blocks(ny));
    let mut out = vec![f64::NEG_INFINITY; bx_n * by_n];
    for by in 0..by_n {
        for bx in 0..bx_n {
            let mut hi = f32::NEG_INFINITY;
            for iy in by * BLOCK..=((by + 1) * BLOCK).min(ny - 1) {
                let row = &heights[iy * nx..(iy + 1) * nx];
                for &h in &row[bx * BLOCK..=((bx + 1) * BLOCK).min(nx - 1)] {
                    hi = hi.max(h);
                }
            }
            out[by * bx_n + bx] = f64::from(hi);
        }
    }
    (out, bx_n)
}

/// One grid cell's corner heights, `hUV` at cell coordinates `(u, v) ∈ {0, 1}²`.
///
/// This is the only code that knows how a cell is split into triangles: flipping the diagonal
/// means changing [`side`](Cell::side) and [`plane`](Cell::plane) together, here.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Cell {
    pub(crate) h00: f64,
    pub(crate) h10: f64,
    pub(crate) h01: f64,
    pub(crate) h11: f64,
}

impl Cell {
    /// Which triangle `(u, v)` is in: an affine function, ≥ 0 on the first triangle
    /// (`(0,0), (1,0), (1,1)`), < 0 on the second (`(0,0), (0,1), (1,1)`).
    #[inline(always)]
    pub(crate) fn side(u: f64, v: f64) -> f64 {
        u - v
    }

    /// Plane `[c, cu, cv]`, `z = c + cu·u + cv·v`, of the first or the second triangle.
    #[inline(always)]
    pub(crate) fn plane(&self, first: bool) -> [f64; 3] {
        if first {
            [self.h00, self.h10 - self.h00, self.h11 - self.h10]
        } else {
            [self.h00, self.h11 - self.h01, self.h01 - self.h00]
        }
    }

    /// Surface height at cell coordinates `(u, v)`.
    #[inline(always)]
    pub(crate) fn height(&self, u: f64, v: f64) -> f64 {
        let [c, cu, cv] = self.plane(Self::side(u, v) >= 0.0);
        c + cu * u + cv * v
    }

    /// Highest corner: no point of the cell's surface is higher.
    pub(crate) fn max(&self) -> f64 {
        self.h00.max(self.h10).max(self.h01).max(self.h11)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 3 × 2 vertices, 0.5 m apart:
    /// ```text
    /// y = 0.5:  0.4  1.0  0.0
    /// y = 0.0:  0.0  0.2  0.6
    /// ```
    fn small() -> Heightfield {
        Heightfield::new(3, 2, 0.5, vec![0.0, 0.2, 0.6, 0.4, 1.0, 0.0]).unwrap()
    }

    #[test]
    fn vertices_hold_the_stored_heights() {
        let field = small();
        for iy in 0..2 {
            for ix in 0..3 {
                let stored = f64::from(field.heights()[iy * 3 + ix]);
                assert_eq!(field.vertex(ix, iy), stored);
                assert_eq!(field.height_at(ix as f64 * 0.5, iy as f64 * 0.5), stored);
            }
        }
        assert_eq!(
            (field.min_height(), field.max_height()),
            (0.0, f64::from(1.0f32))
        );
        assert_eq!(field.extent(), [1.0, 0.5]);
    }

    #[test]
    fn inside_a_cell_the_height_lies_on_the_diagonal_split() {
        let field = small();
        let close = |a: f64, b: f64| assert!((a - b).abs() < 1e-6, "{a} vs {b}");
        // Cell (0,0): corners h00 = 0, h10 = 0.2, h01 = 0.4, h11 = 1.0.
        // Below the diagonal (u = 0.75, v = 0.25): triangle (0,0),(1,0),(1,1):
        // z = 0 + 0.2·0.75 + (1.0 − 0.2)·0.25 = 0.35 (bilinear would give 0.325).
        close(field.height_at(0.375, 0.125), 0.35);
        // Above it (u = 0.25, v = 0.75): triangle (0,0),(0,1),(1,1):
        // z = 0 + (1.0 − 0.4)·0.25 + 0.4·0.75 = 0.45.
        close(field.height_at(0.125, 0.375), 0.45);
        // On the diagonal both agree: the midpoint of h00 and h11.
        close(field.height_at(0.25, 0.25), 0.5);
        // Cell (1,0): h00 = 0.2, h10 = 0.6, h01 = 1.0, h11 = 0.0; u = 0.5, v = 0.1:
        // z = 0.2 + 0.4·0.5 + (0.0 − 0.6)·0.1 = 0.34.
        close(field.height_at(0.75, 0.05), 0.34);
    }

    #[test]
    fn outside_the_grid_heights_clamp_to_the_edge() {
        let field = small();
        assert_eq!(field.height_at(-3.0, -1.0), field.vertex(0, 0));
        assert_eq!(field.height_at(7.0, 9.0), field.vertex(2, 1));
        assert_eq!(field.height_at(0.5, -2.0), field.vertex(1, 0));
        assert!((field.height_at(0.25, 4.0) - 0.7).abs() < 1e-6);
    }

    #[test]
    fn batch_query_matches_single_queries() {
        let field = small();
        let points = [[0.1, 0.2], [0.9, 0.4], [-1.0, 0.3], [0.5, 0.25]];
        let mut out = [0.0f32; 4];
        field.heights_at(&points, &mut out);
        for (p, h) in points.iter().zip(out) {
            assert_eq!(h, field.height_at(p[0], p[1]) as f32);
        }
    }

    #[test]
    fn new_rejects_bad_grids() {
        assert!(Heightfield::new(1, 2, 0.1, vec![0.0; 2]).is_err());
        assert!(Heightfield::new(2, 2, 0.1, vec![0.0; 3]).is_err());
        assert!(Heightfield::new(2, 2, 0.0, vec![0.0; 4]).is_err());
        let err = Heightfield::new(2, 2, 0.1, vec![0.0, 0.0, f32::NAN, 0.0]).unwrap_err();
        assert!(err.to_string().contains("vertex (0, 1)"), "{err}");
    }
}

//! The generated world: a heightfield laid out as a grid of sub-terrain tiles.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::config::{TerrainConfig, TerrainType, TileParams};
use crate::error::Result;
use crate::generators::{self, Tile};
use crate::grid::Heightfield;

/// The tile grid: `num_levels` rows along x (level 0 nearest the origin), `num_columns` columns
/// along y (in [`TerrainConfig::types`] order), surrounded by a flat border.
///
/// Tile `(level, column)` covers `x ∈ border + level · tile_length + [0, tile_length]`,
/// `y ∈ border + column · tile_width + [0, tile_width]`; robots spawn at its centre.
#[derive(Clone, Debug)]
pub struct Terrain {
    config: TerrainConfig,
    field: Heightfield,
    border_cells: usize,
    tile_cells: [usize; 2],
}

impl Terrain {
    /// Generates the terrain. The same `config` and `seed` always give the same heights; each
    /// tile draws from its own ChaCha8 stream, so tiles do not depend on one another.
    pub fn generate(config: &TerrainConfig, seed: u64) -> Result<Self> {
        config.validate()?;
        let scale = config.horizontal_scale;
        let cells = |length: f64| (length / scale).round() as usize;
        let tile_cells = [cells(config.tile_length), cells(config.tile_width)];
        let border_cells = cells(config.border);
        let (levels, columns) = (config.num_levels, config.num_columns());
        let nx = 2 * border_cells + levels * tile_cells[0] + 1;
        let ny = 2 * border_cells + columns * tile_cells[1] + 1;

        let mut heights = vec![0.0_f32; nx * ny];
        for level in 0..levels {
            for column in 0..columns {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                rng.set_stream((level * columns + column) as u64);
                let mut tile = Tile {
                    heights: &mut heights,
                    nx,
                    origin: [
                        border_cells + level * tile_cells[0],
                        border_cells + column * tile_cells[1],
                    ],
                    cells: tile_cells,
                    scale,
                };
                let params = config.tile_params(config.column_type(column), level);
                generators::generate(&mut tile, params, config, &mut rng);
            }
        }
        Ok(Self {
            config: config.clone(),
            field: Heightfield::new(nx, ny, scale, heights)?,
            border_cells,
            tile_cells,
        })
    }

    /// The configuration it was generated from.
    pub fn config(&self) -> &TerrainConfig {
        &self.config
    }

    /// The height grid, for height queries, ray casts and building the physics heightfield.
    pub fn field(&self) -> &Heightfield {
        &self.field
    }

    /// Number of difficulty levels (tile rows along x).
    pub fn num_levels(&self) -> usize {
        self.config.num_levels
    }

    /// Number of tile columns along y.
    pub fn num_columns(&self) -> usize {
        self.config.num_columns()
    }

    /// Terrain type of a column.
    ///
    /// # Panics
    /// If `column >= num_columns()`.
    pub fn tile_type(&self, column: usize) -> TerrainType {
        self.config.column_type(column)
    }

    /// Shape parameters of tile `(level, column)`.
    ///
    /// # Panics
    /// If the tile is outside the grid.
    pub fn tile_params(&self, level: usize, column: usize) -> TileParams {
        self.check_tile(level, column);
        self.config.tile_params(self.tile_type(column), level)
    }

    /// Size of one tile, `[tile_length, tile_width]` (m).
    pub fn tile_size(&self) -> [f64; 2] {
        self.tile_cells
            .map(|c| c as f64 * self.field.horizontal_scale())
    }

    /// World xy of the centre of tile `(level, column)`, where its robots spawn.
    ///
    /// # Panics
    /// If the tile is outside the grid.
    pub fn tile_center(&self, level: usize, column: usize) -> [f64; 2] {
        self.check_tile(level, column);
        let border = self.border_cells as f64 * self.field.horizontal_scale();
        let size = self.tile_size();
        [
            border + (level as f64 + 0.5) * size[0],
            border + (column as f64 + 0.5) * size[1],
        ]
    }

    /// The tile `(level, column)` under world `(x, y)`, or `None` over the border.
    pub fn tile_at(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        let border = self.border_cells as f64 * self.field.horizontal_scale();
        let size = self.tile_size();
        let (gx, gy) = ((x - border) / size[0], (y - border) / size[1]);
        let inside = |g: f64, n: usize| g >= 0.0 && g < n as f64;
        (inside(gx, self.num_levels()) && inside(gy, self.num_columns()))
            .then_some((gx as usize, gy as usize))
    }

    fn check_tile(&self, level: usize, column: usize) {
        assert!(
            level < self.num_levels() && column < self.num_columns(),
            "tile ({level}, {column}) outside {} levels × {} columns",
            self.num_levels(),
            self.num_columns()
        );
    }
}

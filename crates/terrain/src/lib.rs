//! The world the robots walk on: a heightfield made of legged_gym-style sub-terrain tiles, the
//! curriculum that moves robots between difficulty levels, and the height queries and ray casts
//! that observations and the simulated depth camera read.
//!
//! - [`TerrainConfig`] says what to build; [`Terrain::generate`] builds it, deterministically
//!   from a seed. Tiles form a grid: rows along x are difficulty levels (level 0 nearest the
//!   origin), columns along y are terrain types.
//! - [`Heightfield`] is the bare grid (`heights[iy * nx + ix]`, vertex `(ix, iy)` at world
//!   `(ix, iy) · horizontal_scale`) with [`height_at`](Heightfield::height_at) and
//!   [`raycast`](Heightfield::raycast). Both read the surface MuJoCo builds from the same grid:
//!   two triangles per cell, split along the diagonal from `(ix, iy)` to `(ix + 1, iy + 1)`.
//! - [`Curriculum`] assigns each env a tile and updates its level after each episode.
//!
//! Nothing here knows of MuJoCo: the grid maps onto an `hfield` with `ncol = nx`, `nrow = ny`,
//! the same data order, and the geom centred over [`Heightfield::extent`].
#![warn(missing_docs)]

mod config;
mod curriculum;
mod error;
mod generators;
mod grid;
mod raycast;
mod terrain;

pub use config::{TerrainConfig, TerrainType, TileParams};
pub use curriculum::{Curriculum, CurriculumConfig};
pub use error::{Result, TerrainError};
pub use grid::Heightfield;
pub use terrain::Terrain;

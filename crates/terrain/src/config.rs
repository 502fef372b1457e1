//! What the terrain looks like: grid, tile layout, terrain types and how each gets harder.
//!
//! Every difficulty parameter is a `[min, max]` pair; the value on level `l` of `L` levels is
//! `min + (max − min) · l / (L − 1)`, so level 0 is the easiest and level `L − 1` the hardest.

use serde::{Deserialize, Serialize};

use crate::error::{Result, invalid};

/// Slack for comparing lengths that should be whole multiples of the grid spacing.
const MULTIPLE_TOLERANCE: f64 = 1e-6;

/// One kind of sub-terrain; each fills whole columns of the tile grid.
///
/// A robot spawns at the tile centre and walks outward in any direction: "up" and "down" are
/// what it meets on the way out.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TerrainType {
    /// Level ground.
    Flat,
    /// Uniform noise of ± `rough_amplitude` around the spawn platform.
    Rough,
    /// Inverted pyramid: the spawn platform is the lowest point, the ground rises outward.
    SlopeUp,
    /// Pyramid: the spawn platform is a flat top, the ground falls outward.
    SlopeDown,
    /// A square pit of stair rings, each one step higher going outward.
    StairsUp,
    /// A square pyramid of stair rings, each one step lower going outward.
    StairsDown,
    /// A raised square ring around the spawn platform: step up, then down.
    Platform,
    /// A square ditch around the spawn platform.
    Gap,
    /// Random axis-aligned boxes, raised or sunk, outside the spawn platform.
    Obstacles,
}

impl TerrainType {
    /// All types, in the default column order.
    pub const ALL: [TerrainType; 9] = [
        TerrainType::Flat,
        TerrainType::Rough,
        TerrainType::SlopeUp,
        TerrainType::SlopeDown,
        TerrainType::StairsUp,
        TerrainType::StairsDown,
        TerrainType::Platform,
        TerrainType::Gap,
        TerrainType::Obstacles,
    ];
}

/// The shape parameters of one tile, resolved for its type and level. Lengths in metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TileParams {
    /// Level ground.
    Flat,
    /// Noise uniform in `[-amplitude, amplitude]`.
    Rough {
        /// Noise bound (m).
        amplitude: f64,
    },
    /// Pyramid slope.
    Slope {
        /// Rise over run met walking outward: positive for `slope_up`, negative for `slope_down`.
        grade: f64,
    },
    /// Pyramid stairs.
    Stairs {
        /// Height change per ring walking outward: positive up, negative down (m).
        step_height: f64,
        /// Ring width, i.e. tread depth (m).
        step_width: f64,
    },
    /// Raised ring.
    Platform {
        /// Ring height above the ground (m).
        height: f64,
    },
    /// Ditch ring.
    Gap {
        /// Ditch width (m).
        width: f64,
        /// Ditch depth below the ground (m).
        depth: f64,
    },
    /// Random boxes.
    Obstacles {
        /// Each box is this much above or below the ground (m).
        height: f64,
    },
}

/// The terrain grid and its sub-terrains, legged_gym style: rows (along x) are difficulty levels,
/// columns (along y) are terrain types. Lengths in metres.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TerrainConfig {
    /// Grid spacing (m). MuJoCo interpolates between grid points, so a step edge becomes a ramp
    /// one cell wide: ≤ 0.05 keeps a 0.12 m step steeper than 65°.
    pub horizontal_scale: f64,
    /// Tile size along x, the level axis (m); a whole multiple of `horizontal_scale`.
    pub tile_length: f64,
    /// Tile size along y, the type axis (m); a whole multiple of `horizontal_scale`.
    pub tile_width: f64,
    /// Number of difficulty levels (tile rows along x); at least 2.
    pub num_levels: usize,
    /// Flat border around the whole tile grid (m), rounded to whole cells.
    pub border: f64,
    /// Side of the flat square at each tile centre where robots spawn (m).
    pub spawn_platform: f64,
    /// Terrain types in column order.
    pub types: Vec<TerrainType>,
    /// Adjacent columns given to each entry of `types`.
    pub columns_per_type: usize,
    /// Rough: noise bound per level, `[min, max]` (m).
    pub rough_amplitude: [f64; 2],
    /// Rough: spacing of the noise lattice, bilinearly upsampled to the grid (m).
    pub rough_lattice: f64,
    /// Slopes: rise over run per level, `[min, max]`.
    pub slope: [f64; 2],
    /// Stairs: step height per level, `[min, max]` (m).
    pub step_height: [f64; 2],
    /// Stairs: tread depth per level, `[easiest, hardest]` (m); narrower is harder, so the
    /// first value may be the larger.
    pub step_width: [f64; 2],
    /// Platform and gap: distance from the tile centre to the ring's inner edge (m); at least half
    /// the spawn platform.
    pub ring_offset: f64,
    /// Platform: ring height per level, `[min, max]` (m); 0.30 is about shin height.
    pub platform_height: [f64; 2],
    /// Platform: ring width (m).
    pub platform_width: f64,
    /// Gap: ditch width per level, `[min, max]` (m).
    pub gap_width: [f64; 2],
    /// Gap: ditch depth (m).
    pub gap_depth: f64,
    /// Gap: concentric ditches per tile, the first at `ring_offset`. One (legged_gym's gap)
    /// meets a robot walking out of the tile once per episode; more give it more ditches to
    /// learn from on the same tiles.
    pub gap_count: usize,
    /// Gap: distance between the inner edges of neighbouring ditches (m); more than the widest
    /// gap.
    pub gap_spacing: f64,
    /// Obstacles: box height (up or down, random sign) per level, `[min, max]` (m).
    pub obstacle_height: [f64; 2],
    /// Obstacles: range of each box side, drawn uniformly (m); the same on every level.
    pub obstacle_size: [f64; 2],
    /// Obstacles: boxes per tile (fewer only if random placement keeps landing on the spawn
    /// platform).
    pub obstacle_count: usize,
}

impl Default for TerrainConfig {
    fn default() -> Self {
        Self {
            horizontal_scale: 0.05,
            tile_length: 8.0,
            tile_width: 8.0,
            num_levels: 10,
            border: 3.0,
            spawn_platform: 2.0,
            types: TerrainType::ALL.to_vec(),
            columns_per_type: 1,
            rough_amplitude: [0.01, 0.05],
            rough_lattice: 0.1,
            slope: [0.0, 0.35],
            step_height: [0.04, 0.16],
            step_width: [0.35, 0.30],
            ring_offset: 1.0,
            platform_height: [0.05, 0.30],
            platform_width: 1.5,
            gap_width: [0.05, 0.30],
            gap_depth: 0.6,
            gap_count: 1,
            gap_spacing: 1.0,
            obstacle_height: [0.03, 0.15],
            obstacle_size: [0.3, 1.0],
            obstacle_count: 20,
        }
    }
}

impl TerrainConfig {
    /// Number of tile columns: `types.len() · columns_per_type`.
    pub fn num_columns(&self) -> usize {
        self.types.len() * self.columns_per_type
    }

    /// Terrain type of a column.
    ///
    /// # Panics
    /// If `column >= num_columns()`.
    pub fn column_type(&self, column: usize) -> TerrainType {
        self.types[column / self.columns_per_type]
    }

    /// Value of a `[min, max]` parameter on `level`: `min + (max − min) · level / (num_levels − 1)`.
    pub fn level_value(&self, range: [f64; 2], level: usize) -> f64 {
        range[0] + (range[1] - range[0]) * level as f64 / (self.num_levels - 1) as f64
    }

    /// Shape parameters of a tile of type `kind` on `level`.
    pub fn tile_params(&self, kind: TerrainType, level: usize) -> TileParams {
        let at = |range| self.level_value(range, level);
        match kind {
            TerrainType::Flat => TileParams::Flat,
            TerrainType::Rough => TileParams::Rough {
                amplitude: at(self.rough_amplitude),
            },
            TerrainType::SlopeUp => TileParams::Slope {
                grade: at(self.slope),
            },
            TerrainType::SlopeDown => TileParams::Slope {
                grade: -at(self.slope),
            },
            TerrainType::StairsUp | TerrainType::StairsDown => {
                let sign = if kind == TerrainType::StairsUp {
                    1.0
                } else {
                    -1.0
                };
                TileParams::Stairs {
                    step_height: sign * at(self.step_height),
                    step_width: at(self.step_width),
                }
            }
            TerrainType::Platform => TileParams::Platform {
                height: at(self.platform_height),
            },
            TerrainType::Gap => TileParams::Gap {
                width: at(self.gap_width),
                depth: self.gap_depth,
            },
            TerrainType::Obstacles => TileParams::Obstacles {
                height: at(self.obstacle_height),
            },
        }
    }

    /// Checks that the terrain can be generated; the error names the first bad field.
    pub fn validate(&self) -> Result<()> {
        positive("horizontal_scale", self.horizontal_scale)?;
        for (field, length) in [
            ("tile_length", self.tile_length),
            ("tile_width", self.tile_width),
        ] {
            positive(field, length)?;
            let cells = length / self.horizontal_scale;
            if (cells - cells.round()).abs() > MULTIPLE_TOLERANCE || cells.round() < 1.0 {
                return Err(invalid(
                    field,
                    format!("= {length} must be a whole multiple of horizontal_scale"),
                ));
            }
        }
        if self.num_levels < 2 {
            return Err(invalid(
                "num_levels",
                format!("= {} must be at least 2", self.num_levels),
            ));
        }
        non_negative("border", self.border)?;
        non_negative("spawn_platform", self.spawn_platform)?;
        if self.types.is_empty() {
            return Err(invalid("types", "must list at least one terrain type"));
        }
        if self.columns_per_type == 0 {
            return Err(invalid("columns_per_type", "must be at least 1"));
        }
        positive("rough_lattice", self.rough_lattice)?;
        for (field, range) in [
            ("rough_amplitude", self.rough_amplitude),
            ("slope", self.slope),
            ("step_height", self.step_height),
            ("platform_height", self.platform_height),
            ("gap_width", self.gap_width),
            ("obstacle_height", self.obstacle_height),
            ("obstacle_size", self.obstacle_size),
        ] {
            increasing(field, range)?;
        }
        positive("step_width", self.step_width[0].min(self.step_width[1]))?;
        positive("obstacle_size", self.obstacle_size[0])?;
        positive("platform_width", self.platform_width)?;
        non_negative("gap_depth", self.gap_depth)?;
        if self.gap_count == 0 {
            return Err(invalid("gap_count", "must be at least 1"));
        }
        // Ground between two ditches at least two cells wide, so the grid can hold it.
        let strip = self.gap_width[1] + 2.0 * self.horizontal_scale;
        let spaced = self.gap_spacing.is_finite() && self.gap_spacing >= strip - MULTIPLE_TOLERANCE;
        if self.gap_count > 1 && !spaced {
            return Err(invalid(
                "gap_spacing",
                format!(
                    "= {} must be at least the widest gap plus two cells ({strip} m)",
                    self.gap_spacing
                ),
            ));
        }
        self.validate_fit()
    }

    /// Checks that the spawn platform, rings and boxes fit inside a tile.
    fn validate_fit(&self) -> Result<()> {
        let tile = self.tile_length.min(self.tile_width);
        let fits = |field, extent: f64, what: &str| {
            if extent <= tile / 2.0 + MULTIPLE_TOLERANCE {
                Ok(())
            } else {
                Err(invalid(
                    field,
                    format!(
                        "is too large: {what} ({extent} m) exceeds half the tile ({} m)",
                        tile / 2.0
                    ),
                ))
            }
        };
        fits(
            "spawn_platform",
            self.spawn_platform / 2.0,
            "half the spawn platform",
        )?;
        if self.ring_offset < self.spawn_platform / 2.0 {
            return Err(invalid(
                "ring_offset",
                format!(
                    "= {} must be at least half the spawn platform ({} m)",
                    self.ring_offset,
                    self.spawn_platform / 2.0
                ),
            ));
        }
        fits(
            "platform_width",
            self.ring_offset + self.platform_width,
            "ring_offset + platform_width",
        )?;
        if self.gap_count == 1 {
            fits(
                "gap_width",
                self.ring_offset + self.gap_width[1],
                "ring_offset + the widest gap",
            )?;
        } else {
            fits(
                "gap_count",
                self.ring_offset
                    + (self.gap_count - 1) as f64 * self.gap_spacing
                    + self.gap_width[1],
                "ring_offset + (gap_count − 1) · gap_spacing + the widest gap",
            )?;
        }
        if self.obstacle_size[1] + self.spawn_platform > tile {
            return Err(invalid(
                "obstacle_size",
                format!(
                    "max {} m leaves no room for a box beside the spawn platform",
                    self.obstacle_size[1]
                ),
            ));
        }
        Ok(())
    }
}

fn positive(field: &'static str, value: f64) -> Result<()> {
    if value > 0.0 && value.is_finite() {
        Ok(())
    } else {
        Err(invalid(
            field,
            format!("= {value} must be a positive number"),
        ))
    }
}

fn non_negative(field: &'static str, value: f64) -> Result<()> {
    if value >= 0.0 && value.is_finite() {
        Ok(())
    } else {
        Err(invalid(
            field,
            format!("= {value} must be a non-negative number"),
        ))
    }
}

/// A `[min, max]` pair of non-negative numbers with `min ≤ max`.
fn increasing(field: &'static str, [min, max]: [f64; 2]) -> Result<()> {
    non_negative(field, min)?;
    non_negative(field, max)?;
    if min <= max {
        Ok(())
    } else {
        Err(invalid(
            field,
            format!("= [{min}, {max}] must be [min, max] with min ≤ max"),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::TerrainError;

    #[test]
    fn default_validates_and_round_trips_through_toml() {
        let config = TerrainConfig::default();
        config.validate().unwrap();
        let text = toml::to_string(&config).unwrap();
        assert_eq!(toml::from_str::<TerrainConfig>(&text).unwrap(), config);
        assert_eq!(toml::from_str::<TerrainConfig>("").unwrap(), config);
    }

    #[test]
    fn unknown_key_is_rejected_by_name() {
        let err =
            toml::from_str::<TerrainConfig>("horizontal_scale = 0.05\nstep_heigth = [0.1, 0.2]")
                .unwrap_err();
        assert!(err.to_string().contains("step_heigth"), "{err}");
    }

    #[test]
    fn types_parse_as_snake_case() {
        let config: TerrainConfig =
            toml::from_str(r#"types = ["stairs_up", "slope_down"]"#).unwrap();
        assert_eq!(
            config.types,
            [TerrainType::StairsUp, TerrainType::SlopeDown]
        );
    }

    #[test]
    fn level_value_interpolates_from_min_to_max() {
        let config = TerrainConfig::default();
        assert_eq!(config.level_value([0.04, 0.16], 0), 0.04);
        assert!((config.level_value([0.04, 0.16], 9) - 0.16).abs() < 1e-12);
        assert!((config.level_value([0.0, 0.9], 3) - 0.3).abs() < 1e-12);
    }

    #[test]
    fn tile_params_sign_follows_direction() {
        let config = TerrainConfig::default();
        let up = config.tile_params(TerrainType::StairsUp, 9);
        let down = config.tile_params(TerrainType::StairsDown, 9);
        assert!(matches!(up, TileParams::Stairs { step_height, .. } if step_height > 0.15));
        assert!(matches!(down, TileParams::Stairs { step_height, .. } if step_height < -0.15));
        assert!(matches!(
            config.tile_params(TerrainType::SlopeDown, 9),
            TileParams::Slope { grade } if (grade + 0.35).abs() < 1e-12
        ));
    }

    #[test]
    fn columns_repeat_each_type() {
        let config = TerrainConfig {
            types: vec![TerrainType::Flat, TerrainType::Gap],
            columns_per_type: 3,
            ..TerrainConfig::default()
        };
        assert_eq!(config.num_columns(), 6);
        assert_eq!(config.column_type(2), TerrainType::Flat);
        assert_eq!(config.column_type(3), TerrainType::Gap);
    }

    fn field_of(config: TerrainConfig) -> &'static str {
        match config.validate() {
            Err(TerrainError::InvalidConfig { field, .. }) => field,
            other => panic!("expected an invalid config, got {other:?}"),
        }
    }

    #[test]
    fn validate_names_the_bad_field() {
        let d = TerrainConfig::default;
        assert_eq!(
            field_of(TerrainConfig {
                horizontal_scale: 0.0,
                ..d()
            }),
            "horizontal_scale"
        );
        assert_eq!(
            field_of(TerrainConfig {
                horizontal_scale: 0.03,
                ..d()
            }),
            "tile_length"
        );
        assert_eq!(
            field_of(TerrainConfig {
                num_levels: 1,
                ..d()
            }),
            "num_levels"
        );
        assert_eq!(
            field_of(TerrainConfig {
                types: vec![],
                ..d()
            }),
            "types"
        );
        assert_eq!(
            field_of(TerrainConfig {
                columns_per_type: 0,
                ..d()
            }),
            "columns_per_type"
        );
        assert_eq!(
            field_of(TerrainConfig {
                step_height: [0.2, 0.1],
                ..d()
            }),
            "step_height"
        );
        assert_eq!(
            field_of(TerrainConfig {
                slope: [-0.1, 0.3],
                ..d()
            }),
            "slope"
        );
        assert_eq!(
            field_of(TerrainConfig {
                step_width: [0.3, 0.0],
                ..d()
            }),
            "step_width"
        );
        assert_eq!(
            field_of(TerrainConfig {
                border: f64::NAN,
                ..d()
            }),
            "border"
        );
        assert_eq!(
            field_of(TerrainConfig {
                ring_offset: 0.5,
                ..d()
            }),
            "ring_offset"
        );
        assert_eq!(
            field_of(TerrainConfig {
                platform_width: 3.5,
                ..d()
            }),
            "platform_width"
        );
        assert_eq!(
            field_of(TerrainConfig {
                gap_width: [0.1, 3.5],
                ..d()
            }),
            "gap_width"
        );
        assert_eq!(
            field_of(TerrainConfig {
                obstacle_size: [0.3, 7.0],
                ..d()
            }),
            "obstacle_size"
        );
        assert_eq!(
            field_of(TerrainConfig {
                spawn_platform: 9.0,
                ..d()
            }),
            "spawn_platform"
        );
        // Narrowing treads is the intended direction, so a decreasing step_width is fine.
        TerrainConfig {
            step_width: [0.30, 0.35],
            ..d()
        }
        .validate()
        .unwrap();
    }

    #[test]
    fn error_message_names_field_and_value() {
        let err = TerrainConfig {
            num_levels: 1,
            ..TerrainConfig::default()
        }
        .validate()
        .unwrap_err();
        assert_eq!(
            err.to_string(),
            "invalid terrain config: `num_levels` = 1 must be at least 2"
        );
    }
}

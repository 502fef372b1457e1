//! Each generator measured against its parameters, and the ray cast against a brute-force march.

use std::sync::OnceLock;

use dppo_terrain::{Heightfield, Terrain, TerrainConfig, TerrainType, TileParams};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SCALE: f64 = 0.05;
const CM: f64 = 0.01;

fn terrain() -> &'static Terrain {
    static TERRAIN: OnceLock<Terrain> = OnceLock::new();
    TERRAIN.get_or_init(|| Terrain::generate(&TerrainConfig::default(), 42).unwrap())
}

fn column(kind: TerrainType) -> usize {
    (0..terrain().num_columns())
        .find(|&c| terrain().tile_type(c) == kind)
        .unwrap()
}

/// Heights at the vertices walking from the tile centre along `dir` (a unit axis vector, or a
/// diagonal), one cell per sample, up to the tile's edge; index `k` is `k` cells out.
fn profile(level: usize, kind: TerrainType, dir: [f64; 2]) -> Vec<f64> {
    let [cx, cy] = terrain().tile_center(level, column(kind));
    let cells = (terrain().tile_size()[0] / 2.0 / SCALE) as usize;
    (0..cells)
        .map(|k| {
            let r = k as f64 * SCALE;
            terrain()
                .field()
                .height_at(cx + dir[0] * r, cy + dir[1] * r)
        })
        .collect()
}

const AXES: [[f64; 2]; 4] = [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]];

/// Every vertex of a tile as `(x, y, height)` relative to the tile centre.
fn tile_vertices(level: usize, column: usize) -> Vec<(f64, f64, f64)> {
    let field = terrain().field();
    let [cx, cy] = terrain().tile_center(level, column);
    let [lx, ly] = terrain().tile_size();
    let (i0, j0) = (
        ((cx - lx / 2.0) / SCALE).round() as usize,
        ((cy - ly / 2.0) / SCALE).round() as usize,
    );
    let (ni, nj) = ((lx / SCALE).round() as usize, (ly / SCALE).round() as usize);
    let mut out = Vec::with_capacity(ni * nj);
    for j in j0..j0 + nj {
        for i in i0..i0 + ni {
            out.push((
                i as f64 * SCALE - cx,
                j as f64 * SCALE - cy,
                field.vertex(i, j),
            ));
        }
    }
    out
}

/// Cell indices in a profile where the height changes by more than 1 mm.
fn edges(profile: &[f64]) -> Vec<usize> {
    (1..profile.len())
        .filter(|&k| (profile[k] - profile[k - 1]).abs() > 1e-3)
        .collect()
}

#[test]
fn default_grid_size() {
    let field = terrain().field();
    // 3 m border on each side, 10 levels × 8 m along x, 9 types × 8 m along y, 0.05 m cells.
    assert_eq!((field.nx(), field.ny()), (1721, 1561));
    assert_eq!(field.heights().len(), 1721 * 1561);
    assert_eq!(field.extent(), [86.0, 78.0]);
    assert_eq!(terrain().tile_center(0, 0), [7.0, 7.0]);
    assert_eq!(terrain().tile_center(9, 8), [79.0, 71.0]);
}

#[test]
fn tile_at_inverts_tile_center() {
    for level in 0..10 {
        for column in 0..9 {
            let [x, y] = terrain().tile_center(level, column);
            assert_eq!(terrain().tile_at(x, y), Some((level, column)));
            assert_eq!(terrain().tile_at(x + 3.9, y - 3.9), Some((level, column)));
        }
    }
    assert_eq!(terrain().tile_at(1.0, 20.0), None);
    assert_eq!(terrain().tile_at(20.0, 76.0), None);
}

#[test]
fn generation_is_deterministic_in_the_seed() {
    let config = TerrainConfig {
        num_levels: 3,
        ..TerrainConfig::default()
    };
    let a = Terrain::generate(&config, 5).unwrap();
    let b = Terrain::generate(&config, 5).unwrap();
    let c = Terrain::generate(&config, 6).unwrap();
    assert_eq!(a.field(), b.field());
    assert_ne!(a.field(), c.field());
}

#[test]
fn border_and_flat_tiles_are_flat() {
    let field = terrain().field();
    for i in 0..field.nx() {
        for j in (0..60).chain(field.ny() - 61..field.ny()) {
            assert_eq!(field.vertex(i, j), 0.0);
        }
    }
    let flat = column(TerrainType::Flat);
    for level in 0..10 {
        assert!(tile_vertices(level, flat).iter().all(|v| v.2 == 0.0));
    }
}

#[test]
fn every_spawn_platform_is_flat() {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for level in 0..10 {
        for column in 0..9 {
            let [cx, cy] = terrain().tile_center(level, column);
            let base = terrain().field().height_at(cx, cy);
            for &(x, y, h) in &tile_vertices(level, column) {
                if x.abs().max(y.abs()) <= 1.0 + 1e-9 {
                    assert_eq!(h, base, "tile ({level}, {column}) vertex ({x}, {y})");
                }
            }
            // Between vertices too: the surface, not only the samples.
            for _ in 0..100 {
                let (x, y) = (rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
                assert!((terrain().field().height_at(cx + x, cy + y) - base).abs() < 1e-9);
            }
        }
    }
}

#[test]
fn tile_edges_meet_the_border_at_zero() {
    for level in [0, 9] {
        for kind in [
            TerrainType::SlopeUp,
            TerrainType::SlopeDown,
            TerrainType::StairsUp,
            TerrainType::StairsDown,
        ] {
            let [cx, cy] = terrain().tile_center(level, column(kind));
            for [dx, dy] in AXES {
                assert!(
                    terrain()
                        .field()
                        .height_at(cx + 4.0 * dx, cy + 4.0 * dy)
                        .abs()
                        < 1e-6
                );
            }
        }
    }
}

#[test]
fn stairs_have_the_configured_rise_and_tread() {
    let config = TerrainConfig::default();
    for level in [0, 4, 9] {
        for (kind, sign) in [
            (TerrainType::StairsUp, 1.0),
            (TerrainType::StairsDown, -1.0),
        ] {
            let (rise, tread) = (
                config.level_value(config.step_height, level),
                config.level_value(config.step_width, level),
            );
            for dir in AXES {
                let p = profile(level, kind, dir);
                let e = edges(&p);
                // The first step starts at the spawn platform's edge, 1 m out.
                assert!(
                    (e[0] as f64 * SCALE - 1.0).abs() <= SCALE + 1e-9,
                    "first edge at {}",
                    e[0]
                );
                // Every ring is one tread wide, except the last one, which the tile edge may cut.
                for w in e.windows(2) {
                    let width = (w[1] - w[0]) as f64 * SCALE;
                    assert!(
                        (width - tread).abs() <= SCALE + 1e-9,
                        "{kind:?} level {level}: ring {width} m, tread {tread} m"
                    );
                }
                // Each ring (sampled just inside it) is one step above the one before.
                let samples: Vec<f64> = std::iter::once(0)
                    .chain(e.iter().copied())
                    .map(|k| p[k])
                    .collect();
                for pair in samples.windows(2) {
                    let step = pair[1] - pair[0];
                    assert!(
                        (step - sign * rise).abs() < CM,
                        "{kind:?} level {level}: step {step}, want {}",
                        sign * rise
                    );
                }
                // Full rings, plus the cut one if it reaches into the profile.
                let full = (3.0 / tread + 1e-9).floor() as usize;
                assert!(
                    e.len() == full || e.len() == full + 1,
                    "{} steps, {full} full rings",
                    e.len()
                );
            }
        }
    }
}

#[test]
fn slopes_have_the_configured_grade() {
    let config = TerrainConfig::default();
    for level in [3, 6, 9] {
        let grade = config.level_value(config.slope, level);
        for (kind, sign) in [(TerrainType::SlopeUp, 1.0), (TerrainType::SlopeDown, -1.0)] {
            for dir in AXES {
                let p = profile(level, kind, dir);
                // From 1.5 m to 3.5 m out: 40 cells, 2 m of run.
                let measured = (p[70] - p[30]) / 2.0;
                assert!(
                    (measured - sign * grade).abs() <= 0.02 * grade,
                    "{kind:?} level {level}: {measured}"
                );
            }
            // Walking out along a diagonal meets the same grade per metre of ring distance.
            let [cx, cy] = terrain().tile_center(level, column(kind));
            let h = |d: f64| terrain().field().height_at(cx + d, cy + d);
            assert!(
                ((h(3.0) - h(1.5)) / 1.5 - sign * grade).abs() <= 0.02 * grade,
                "{kind:?} diagonal"
            );
        }
    }
    // Level 0 has no slope at all.
    assert!(
        profile(0, TerrainType::SlopeUp, [1.0, 0.0])
            .iter()
            .all(|h| h.abs() < 1e-9)
    );
}

#[test]
fn platform_ring_has_the_configured_height_and_place() {
    let config = TerrainConfig::default();
    for level in [0, 5, 9] {
        let height = config.level_value(config.platform_height, level);
        for dir in AXES {
            let p = profile(level, TerrainType::Platform, dir);
            let e = edges(&p);
            assert_eq!(e.len(), 2, "one step up and one down");
            assert!(
                (e[0] as f64 * SCALE - 1.0).abs() <= SCALE + 1e-9,
                "inner edge at {}",
                e[0]
            );
            assert!(
                (e[1] as f64 * SCALE - 2.5).abs() <= SCALE + 1e-9,
                "outer edge at {}",
                e[1]
            );
            assert!((p[(e[0] + e[1]) / 2] - height).abs() < CM);
            assert_eq!((p[0], p[p.len() - 1]), (0.0, 0.0));
        }
    }
}

#[test]
fn gap_has_the_configured_width_and_depth() {
    let config = TerrainConfig::default();
    for level in [0, 3, 9] {
        let width = config.level_value(config.gap_width, level);
        for dir in AXES {
            let p = profile(level, TerrainType::Gap, dir);
            let sunk: Vec<usize> = (0..p.len())
                .filter(|&k| p[k] < -config.gap_depth / 2.0)
                .collect();
            assert!(
                (sunk[0] as f64 * SCALE - 1.0).abs() <= SCALE + 1e-9,
                "gap starts at {}",
                sunk[0]
            );
            assert!(
                (sunk.len() as f64 * SCALE - width).abs() <= SCALE + 1e-9,
                "level {level}: {} cells",
                sunk.len()
            );
            assert!(sunk.iter().all(|&k| (p[k] + config.gap_depth).abs() < CM));
            assert_eq!(
                sunk.len(),
                sunk[sunk.len() - 1] - sunk[0] + 1,
                "one contiguous ditch"
            );
        }
    }
}

#[test]
fn gap_count_lays_concentric_ditches_at_the_spacing() {
    let config = TerrainConfig {
        types: vec![TerrainType::Gap],
        gap_count: 3,
        gap_spacing: 0.9,
        ..TerrainConfig::default()
    };
    let terrain = Terrain::generate(&config, 42).unwrap();
    let level = 9;
    let width = config.level_value(config.gap_width, level);
    let [cx, cy] = terrain.tile_center(level, 0);
    let cells = (terrain.tile_size()[0] / 2.0 / SCALE) as usize;
    for dir in AXES {
        let sunk: Vec<f64> = (0..cells)
            .map(|k| k as f64 * SCALE)
            .filter(|r| {
                terrain.field().height_at(cx + dir[0] * r, cy + dir[1] * r)
                    < -config.gap_depth / 2.0
            })
            .collect();
        // Three runs of ⌈width / cell⌉ cells starting 1.0, 1.9 and 2.8 m out.
        let starts: Vec<f64> = sunk
            .iter()
            .enumerate()
            .filter(|&(i, r)| i == 0 || r - sunk[i - 1] > SCALE * 1.5)
            .map(|(_, &r)| r)
            .collect();
        assert_eq!(starts.len(), 3, "{starts:?}");
        for (k, start) in starts.iter().enumerate() {
            assert!(
                (start - (1.0 + 0.9 * k as f64)).abs() <= SCALE + 1e-9,
                "{starts:?}"
            );
        }
        assert!((sunk.len() as f64 * SCALE - 3.0 * width).abs() <= 3.0 * SCALE + 1e-9);
    }
    // Ditches with less than two cells of ground between them, past the tile's edge, or none,
    // are refused by name.
    for (count, spacing, field) in [
        (3, 0.35, "gap_spacing"),
        (3, f64::NAN, "gap_spacing"),
        (4, 1.0, "gap_count"),
        (0, 1.0, "gap_count"),
    ] {
        let bad = TerrainConfig {
            gap_count: count,
            gap_spacing: spacing,
            ..config.clone()
        };
        let err = Terrain::generate(&bad, 42).unwrap_err().to_string();
        assert!(err.contains(field), "{err}");
    }
}

#[test]
fn obstacles_stay_within_their_height_and_off_the_platform() {
    let config = TerrainConfig::default();
    let obstacles = column(TerrainType::Obstacles);
    for level in [0, 9] {
        let height = config.level_value(config.obstacle_height, level);
        let vertices = tile_vertices(level, obstacles);
        let h32 = height as f32 as f64;
        assert!(
            vertices
                .iter()
                .all(|v| v.2 == 0.0 || v.2 == h32 || v.2 == -h32)
        );
        let raised = vertices.iter().filter(|v| v.2 > 0.0).count() as f64;
        let sunk = vertices.iter().filter(|v| v.2 < 0.0).count() as f64;
        let total = vertices.len() as f64;
        // 20 boxes of about 0.65 m × 0.65 m on 64 m², overlapping: several percent each way.
        assert!(
            raised / total > 0.02 && sunk / total > 0.02,
            "raised {raised}, sunk {sunk}"
        );
        assert!(
            vertices
                .iter()
                .filter(|v| v.0.abs().max(v.1.abs()) <= 1.0)
                .all(|v| v.2 == 0.0)
        );
    }
}

#[test]
fn rough_noise_is_bounded_and_upsampled_from_the_lattice() {
    let config = TerrainConfig::default();
    let rough = column(TerrainType::Rough);
    for level in [0, 4, 9] {
        let amplitude = config.level_value(config.rough_amplitude, level);
        let vertices = tile_vertices(level, rough);
        let max = vertices.iter().map(|v| v.2.abs()).fold(0.0, f64::max);
        assert!(
            max <= amplitude + 1e-6 && max > 0.8 * amplitude,
            "level {level}: max {max}"
        );
    }
    // Lattice nodes are 2 cells apart: a vertex between two nodes of a lattice row is their mean.
    let field = terrain().field();
    let [cx, cy] = terrain().tile_center(9, rough);
    let (i0, j) = (
        ((cx + 1.5) / SCALE).round() as usize,
        ((cy + 2.0) / SCALE).round() as usize,
    );
    for i in (i0..i0 + 40).step_by(2) {
        let mean = (field.vertex(i, j) + field.vertex(i + 2, j)) / 2.0;
        assert!((field.vertex(i + 1, j) - mean).abs() < 1e-6);
    }
    assert!((i0..i0 + 40).any(|i| field.vertex(i, j) != field.vertex(i + 1, j)));
}

#[test]
fn difficulty_grows_with_level() {
    for column in 0..terrain().num_columns() {
        let kind = terrain().tile_type(column);
        let measure = |level: usize| {
            let v = tile_vertices(level, column);
            let (lo, hi) = v
                .iter()
                .fold((0.0_f64, 0.0_f64), |(lo, hi), v| (lo.min(v.2), hi.max(v.2)));
            match kind {
                // The ditch deepens nowhere; it widens.
                TerrainType::Gap => v.iter().filter(|v| v.2 < 0.0).count() as f64,
                _ => hi - lo,
            }
        };
        let measures: Vec<f64> = (0..10).map(measure).collect();
        if kind == TerrainType::Flat {
            assert!(measures.iter().all(|&m| m == 0.0));
            continue;
        }
        assert!(
            measures.windows(2).all(|w| w[1] >= w[0] - 1e-6),
            "{kind:?}: {measures:?}"
        );
        assert!(measures[9] > measures[0], "{kind:?}: {measures:?}");
    }
    // The parameters themselves, for every type.
    for column in 0..terrain().num_columns() {
        let key = |p: TileParams| match p {
            TileParams::Flat => 0.0,
            TileParams::Rough { amplitude } => amplitude,
            TileParams::Slope { grade } => grade.abs(),
            TileParams::Stairs {
                step_height,
                step_width,
            } => step_height.abs() / step_width,
            TileParams::Platform { height } => height,
            TileParams::Gap { width, .. } => width,
            TileParams::Obstacles { height } => height,
        };
        let keys: Vec<f64> = (0..10)
            .map(|l| key(terrain().tile_params(l, column)))
            .collect();
        assert!(
            keys.windows(2).all(|w| w[1] >= w[0]),
            "{:?}: {keys:?}",
            terrain().tile_type(column)
        );
    }
}

/// First `t` where the ray is at or below `height_at`, marching in `STEP` increments and then
/// bisecting the bracket.
fn brute_force(field: &Heightfield, o: [f64; 3], d: [f64; 3], max_dist: f64) -> Option<f64> {
    const STEP: f64 = 1e-4;
    let below = |t: f64| o[2] + d[2] * t <= field.height_at(o[0] + d[0] * t, o[1] + d[1] * t);
    if below(0.0) {
        return Some(0.0);
    }
    let mut t = 0.0;
    while t < max_dist {
        let next = (t + STEP).min(max_dist);
        if below(next) {
            let (mut lo, mut hi) = (t, next);
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if below(mid) { hi = mid } else { lo = mid }
            }
            return Some(hi);
        }
        t = next;
    }
    None
}

fn random_rays_agree(level: usize, kind: TerrainType, dz: std::ops::Range<f64>, seed: u64) {
    let field = terrain().field();
    let [cx, cy] = terrain().tile_center(level, column(kind));
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut hits = 0;
    for _ in 0..150 {
        let origin = [
            cx + rng.random_range(-3.0..3.0),
            cy + rng.random_range(-3.0..3.0),
            field.height_at(cx, cy) + rng.random_range(0.3..1.5),
        ];
        let yaw: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let z: f64 = rng.random_range(dz.clone());
        let r = (1.0 - z * z).sqrt();
        let dir = [r * yaw.cos(), r * yaw.sin(), z];
        let max_dist = 4.0;
        let fast = field.raycast(origin, dir, max_dist);
        let slow = brute_force(field, origin, dir, max_dist);
        match (fast, slow) {
            (Some(a), Some(b)) => {
                assert!(
                    (a - b).abs() <= 1e-6 * b.max(1.0),
                    "{kind:?}: ray {origin:?} {dir:?}: {a} vs {b}"
                );
                hits += 1;
            }
            (None, None) => {}
            other => panic!("{kind:?}: ray {origin:?} {dir:?}: {other:?}"),
        }
    }
    assert!(hits > 50, "{kind:?}: only {hits} hits");
}

#[test]
fn raycast_matches_brute_force_on_rough_terrain() {
    random_rays_agree(9, TerrainType::Rough, -0.95..-0.1, 1);
}

#[test]
fn raycast_matches_brute_force_on_stairs() {
    // Shallow rays hit the risers as well as the treads.
    random_rays_agree(9, TerrainType::StairsUp, -0.6..-0.05, 2);
    // Going down, the treads fall away from shallow rays.
    random_rays_agree(9, TerrainType::StairsDown, -0.9..-0.2, 3);
    random_rays_agree(9, TerrainType::Obstacles, -0.6..-0.05, 4);
}

#[test]
fn raycast_misses_when_rising_or_too_short() {
    let field = terrain().field();
    let [cx, cy] = terrain().tile_center(5, column(TerrainType::StairsDown));
    let top = field.height_at(cx, cy);
    assert_eq!(
        field.raycast([cx, cy, top + 1.0], [0.6, 0.0, 0.8], 20.0),
        None
    );
    assert_eq!(
        field.raycast([cx, cy, top + 1.0], [0.0, 0.0, -1.0], 0.99),
        None
    );
    let t = field
        .raycast([cx, cy, top + 1.0], [0.0, 0.0, -1.0], 1.01)
        .unwrap();
    assert!((t - 1.0).abs() < 1e-6);
}

#[test]
fn vertical_rays_read_height_at() {
    let field = terrain().field();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let [w, l] = field.extent();
    for _ in 0..2000 {
        let (x, y) = (rng.random_range(0.0..w), rng.random_range(0.0..l));
        let t = field.raycast([x, y, 5.0], [0.0, 0.0, -1.0], 10.0).unwrap();
        assert!((5.0 - t - field.height_at(x, y)).abs() < 1e-9);
    }
}

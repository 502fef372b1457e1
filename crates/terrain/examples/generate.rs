//! Generates the default terrain and reports its size and how fast it builds and answers queries.
//!
//! `cargo run -p dppo-terrain --example generate`

use std::time::Instant;

use dppo_terrain::{Terrain, TerrainConfig};

fn main() {
    let start = Instant::now();
    let terrain = Terrain::generate(&TerrainConfig::default(), 0).expect("default config is valid");
    let generated = start.elapsed();
    let field = terrain.field();
    println!(
        "grid {} × {} vertices ({:.1} MB), extent {:?} m, heights {:.2} … {:.2} m, generated in {:.1} ms",
        field.nx(),
        field.ny(),
        size_of_val(field.heights()) as f64 / 1e6,
        field.extent(),
        field.min_height(),
        field.max_height(),
        generated.as_secs_f64() * 1e3,
    );

    // A 64 × 48 depth frame from 1.2 m above a stairs tile, looking 30° down, 4 m range.
    let [cx, cy] = terrain.tile_center(9, 4);
    let origin = [cx, cy, field.height_at(cx, cy) + 1.2];
    let rays: Vec<[f64; 3]> = (0..64 * 48)
        .map(|i| {
            let yaw = ((i % 64) as f64 / 63.0 - 0.5) * 87f64.to_radians();
            let pitch = -30f64.to_radians() + ((i / 64) as f64 / 47.0 - 0.5) * 58f64.to_radians();
            [
                pitch.cos() * yaw.cos(),
                pitch.cos() * yaw.sin(),
                pitch.sin(),
            ]
        })
        .collect();
    let frames = 200;
    let start = Instant::now();
    let mut hits = 0;
    for _ in 0..frames {
        hits += rays
            .iter()
            .filter_map(|&dir| field.raycast(origin, dir, 4.0))
            .count();
    }
    let per_frame = start.elapsed().as_secs_f64() / frames as f64;
    println!(
        "depth frame 64 × 48: {:.2} ms per frame, {:.1} M rays/s, {:.0} % hit",
        per_frame * 1e3,
        rays.len() as f64 / per_frame / 1e6,
        100.0 * hits as f64 / (frames * rays.len()) as f64,
    );
}

//! Speed of the perception pipeline (`dppo bench perception`).

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::elevation_map::{ElevationMap, ElevationMapConfig};

/// What [`map_benchmark`] measured.
#[derive(Clone, Debug, Serialize)]
pub struct MapBenchResult {
    /// Points fused per second on the calling thread (median over rounds).
    pub map_points_per_s: f64,
    /// Points per round.
    pub points_per_round: usize,
    /// Timed rounds.
    pub rounds: usize,
    /// Cells per side of the map.
    pub cells_per_side: usize,
}

/// Fuses `rounds` frames of `points` points each into a default map on one thread and reports
/// the median rate. The frames are what a depth camera on a walking robot sends: points spread
/// over the 2 m ahead of the robot, heights of a rough floor plus sensor noise, variances from
/// the range (`σ_p² = α_d · d²`), the map moving 2 cm between frames.
pub fn map_benchmark(points: usize, rounds: usize, seed: u64) -> MapBenchResult {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut map =
        ElevationMap::new(ElevationMapConfig::default(), 0.0, 0.0).expect("valid default");
    let sensor = [0.1f32, 0.0, 1.2];
    let mut frames: Vec<Vec<[f32; 3]>> = (0..4)
        .map(|_| {
            (0..points)
                .map(|_| {
                    let x: f32 = rng.random_range(0.2..2.0);
                    let y: f32 = rng.random_range(-1.0..1.0);
                    let floor = 0.05 * (3.0 * x).sin() * (2.0 * y).cos();
                    [x, y, floor + rng.random_range(-0.01..0.01)]
                })
                .collect()
        })
        .collect();
    let mut variances = Vec::with_capacity(points);
    let mut rates = Vec::with_capacity(rounds);
    for round in 0..=rounds {
        let frame = &mut frames[round % 4];
        let t0 = Instant::now();
        map.move_to(0.02 * round as f64, 0.0);
        map.integrate_from_sensor(frame, sensor, 1e-3, &mut variances);
        let dt = t0.elapsed().as_secs_f64();
        if round > 0 {
            rates.push(points as f64 / dt);
        }
        for p in frame.iter_mut() {
            p[0] += 0.02;
        }
    }
    rates.sort_by(f64::total_cmp);
    MapBenchResult {
        map_points_per_s: rates[rates.len() / 2],
        points_per_round: points,
        rounds,
        cells_per_side: map.cells_per_side(),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_benchmark_fuses_every_round() {
        let r = super::map_benchmark(1000, 3, 1);
        assert!(r.map_points_per_s > 0.0 && r.map_points_per_s.is_finite());
        assert_eq!(r.cells_per_side, 80);
    }
}

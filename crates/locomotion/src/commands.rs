//! Velocity commands `(vx, vy, ωz)` in the base's yaw frame, drawn uniformly from the config's
//! ranges, with a share of standing commands and legged_gym's small-command deadband.

use rand::Rng;

use crate::config::CommandConfig;

/// Draws one command.
pub fn sample<R: Rng>(cfg: &CommandConfig, rng: &mut R) -> [f64; 3] {
    let mut c = [
        uniform(rng, cfg.lin_vel_x),
        uniform(rng, cfg.lin_vel_y),
        uniform(rng, cfg.ang_vel_yaw),
    ];
    if rng.random::<f64>() < cfg.standing_fraction {
        return [0.0; 3];
    }
    if c[0].hypot(c[1]) < cfg.deadband {
        c[0] = 0.0;
        c[1] = 0.0;
    }
    c
}

/// Uniform draw from `[lo, hi]` (exactly `lo` when the range is a point).
pub fn uniform<R: Rng>(rng: &mut R, [lo, hi]: [f64; 2]) -> f64 {
    if hi > lo {
        rng.random_range(lo..=hi)
    } else {
        lo
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn commands_stay_in_range_and_respect_the_deadband() {
        let cfg = CommandConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut standing = 0;
        for _ in 0..10_000 {
            let c = sample(&cfg, &mut rng);
            assert!((cfg.lin_vel_x[0]..=cfg.lin_vel_x[1]).contains(&c[0]));
            assert!((cfg.lin_vel_y[0]..=cfg.lin_vel_y[1]).contains(&c[1]));
            assert!((cfg.ang_vel_yaw[0]..=cfg.ang_vel_yaw[1]).contains(&c[2]));
            let planar = c[0].hypot(c[1]);
            assert!(planar == 0.0 || planar >= cfg.deadband);
            standing += (c == [0.0; 3]) as usize;
        }
        let share = standing as f64 / 10_000.0;
        assert!((share - cfg.standing_fraction).abs() < 0.02, "{share}");
    }
}

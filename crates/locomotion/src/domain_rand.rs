//! Domain randomisation.
//!
//! Friction and base mass are parameters of the MuJoCo *model*, which all envs share, so they are
//! randomised over a fixed set of model variants (legged_gym's "friction buckets"): each variant
//! is a copy of the model with its own friction and added mass, and an env switches to a randomly
//! drawn variant at every reset. Motor strength, pushes and action latency are per-env state.

use std::sync::Arc;

use mujoco_rs::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::commands::uniform;
use crate::config::DomainRandConfig;
use crate::error::Result;

/// One physics variant of the model.
pub struct Variant {
    /// The model (shared by the envs that drew it).
    pub model: Arc<MjModel>,
    /// Ground friction coefficient of every contact.
    pub friction: f64,
    /// Mass added to the base (kg).
    pub added_mass: f64,
}

/// Builds the variants. Without randomisation there is one, the model as it is.
pub fn build_variants(
    base: MjModel,
    base_body: usize,
    cfg: &DomainRandConfig,
    seed: u64,
) -> Result<Vec<Variant>> {
    if !cfg.enabled {
        return Ok(vec![Variant {
            model: Arc::new(base),
            friction: 1.0,
            added_mass: 0.0,
        }]);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_d0a1);
    let mut out = Vec::with_capacity(cfg.num_variants);
    for _ in 0..cfg.num_variants {
        let mut m = base.clone();
        let friction = uniform(&mut rng, cfg.friction);
        let added_mass = uniform(&mut rng, cfg.added_mass);
        // A contact's friction is the larger of its two geoms'; setting all makes it exact.
        for f in m.geom_friction_mut() {
            f[0] = friction;
        }
        m.body_mass_mut()[base_body] += added_mass;
        out.push(Variant {
            model: Arc::new(m),
            friction,
            added_mass,
        });
    }
    Ok(out)
}

/// Per-episode draws of one env.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeDraw {
    /// Index of the model variant.
    pub variant: usize,
    /// Scale of every PD torque, per joint.
    pub motor_strength: Vec<f64>,
    /// Physics steps by which a new action is delayed.
    pub latency_steps: usize,
    /// Env steps until the next push.
    pub steps_to_push: usize,
}

/// Draws an episode's randomisation.
pub fn draw<R: Rng>(
    cfg: &DomainRandConfig,
    num_variants: usize,
    num_joints: usize,
    step_dt: f64,
    rng: &mut R,
) -> EpisodeDraw {
    if !cfg.enabled {
        return EpisodeDraw {
            variant: 0,
            motor_strength: vec![1.0; num_joints],
            latency_steps: 0,
            steps_to_push: usize::MAX,
        };
    }
    EpisodeDraw {
        variant: rng.random_range(0..num_variants),
        motor_strength: (0..num_joints)
            .map(|_| uniform(rng, cfg.motor_strength))
            .collect(),
        latency_steps: rng.random_range(cfg.action_latency_steps[0]..=cfg.action_latency_steps[1]),
        steps_to_push: push_interval(cfg, step_dt, rng),
    }
}

/// Env steps until the next push.
pub fn push_interval<R: Rng>(cfg: &DomainRandConfig, step_dt: f64, rng: &mut R) -> usize {
    ((uniform(rng, cfg.push_interval_s) / step_dt).round() as usize).max(1)
}

/// A push: a random planar velocity change of the base (m/s).
pub fn push<R: Rng>(cfg: &DomainRandConfig, rng: &mut R) -> [f64; 2] {
    [
        uniform(rng, [-cfg.push_vel_xy, cfg.push_vel_xy]),
        uniform(rng, [-cfg.push_vel_xy, cfg.push_vel_xy]),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_stay_in_range() {
        let cfg = DomainRandConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for _ in 0..2000 {
            let d = draw(&cfg, 8, 18, 0.02, &mut rng);
            assert!(d.variant < 8);
            assert!(
                d.motor_strength
                    .iter()
                    .all(|s| (cfg.motor_strength[0]..=cfg.motor_strength[1]).contains(s))
            );
            assert!(
                (cfg.action_latency_steps[0]..=cfg.action_latency_steps[1])
                    .contains(&d.latency_steps)
            );
            let secs = d.steps_to_push as f64 * 0.02;
            assert!(secs >= cfg.push_interval_s[0] - 0.01 && secs <= cfg.push_interval_s[1] + 0.01);
            let p = push(&cfg, &mut rng);
            assert!(p.iter().all(|v| v.abs() <= cfg.push_vel_xy));
        }
    }

    #[test]
    fn disabled_randomisation_is_nominal() {
        let cfg = DomainRandConfig {
            enabled: false,
            ..Default::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let d = draw(&cfg, 1, 3, 0.02, &mut rng);
        assert_eq!(
            d,
            EpisodeDraw {
                variant: 0,
                motor_strength: vec![1.0; 3],
                latency_steps: 0,
                steps_to_push: usize::MAX
            }
        );
    }
}

//! Domain randomisation.
//!
//! Friction, base mass, the base's centre of mass and the PD gains are parameters of the MuJoCo
//! *model*, which all envs share, so they are randomised over a fixed set of model variants
//! (legged_gym's "friction buckets"): each variant is a copy of the model with its own values,
//! and an env switches to a randomly drawn variant at every reset. Motor strength, pushes and
//! action latency are per-env state.

use std::sync::Arc;

use mujoco_rs::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::commands::uniform;
use crate::config::{DomainRandConfig, PushDirection};
use crate::error::Result;
use crate::robot::{Drive, RobotIndex};

/// One physics variant of the model.
pub struct Variant {
    /// The model (shared by the envs that drew it).
    pub model: Arc<MjModel>,
    /// Ground friction coefficient of every contact.
    pub friction: f64,
    /// Mass added to the base (kg).
    pub added_mass: f64,
    /// Offset of the base's centre of mass in its body frame (m).
    pub com_offset: [f64; 3],
    /// Scale of every joint's PD gains. Position actuators carry it in the model; for motors
    /// and applied torques the env's PD law multiplies its stiffness by it
    /// ([`Variant::stiffness_scale`]), the damping is in the model.
    pub pd_gain_scale: f64,
}

impl Variant {
    /// The factor the env's own PD law applies to a joint's stiffness under this variant (the
    /// model's gains already carry it for a position actuator).
    pub fn stiffness_scale(&self, drive: Drive) -> f64 {
        match drive {
            Drive::Position { .. } => 1.0,
            Drive::Motor { .. } | Drive::Applied => self.pd_gain_scale,
        }
    }
}

/// Builds the variants. Without randomisation there is one, the model as it is.
pub fn build_variants(
    base: MjModel,
    index: &RobotIndex,
    cfg: &DomainRandConfig,
    seed: u64,
) -> Result<Vec<Variant>> {
    if !cfg.enabled {
        return Ok(vec![Variant {
            model: Arc::new(base),
            friction: 1.0,
            added_mass: 0.0,
            com_offset: [0.0; 3],
            pd_gain_scale: 1.0,
        }]);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_d0a1);
    // The centre of mass and the gains came later: their own stream, so that the friction and
    // mass of every variant are what they were before them.
    let mut later = ChaCha8Rng::seed_from_u64(seed ^ 0xc0ff_5ca1);
    let mut out = Vec::with_capacity(cfg.num_variants);
    for _ in 0..cfg.num_variants {
        let mut m = base.clone();
        let friction = uniform(&mut rng, cfg.friction);
        let added_mass = uniform(&mut rng, cfg.added_mass);
        let com_offset = cfg.com_offset.map(|r| uniform(&mut later, r));
        let pd_gain_scale = uniform(&mut later, cfg.pd_gain_scale);
        // A contact's friction is the larger of its two geoms'; setting all makes it exact.
        for f in m.geom_friction_mut() {
            f[0] = friction;
        }
        let b = index.base_body;
        m.body_mass_mut()[b] += added_mass;
        for (p, o) in m.body_ipos_mut()[b].iter_mut().zip(com_offset) {
            *p += o;
        }
        if pd_gain_scale != 1.0 {
            scale_gains(&mut m, index, pd_gain_scale);
        }
        randomise_joints(&mut m, index, cfg, &mut later);
        if cfg.link_mass_scale != [1.0, 1.0] {
            let n = m.body_mass().len();
            for b in 1..n {
                let s = uniform(&mut later, cfg.link_mass_scale);
                m.body_mass_mut()[b] *= s;
                for i in &mut m.body_inertia_mut()[b] {
                    *i *= s;
                }
            }
        }
        out.push(Variant {
            model: Arc::new(m),
            friction,
            added_mass,
            com_offset,
            pd_gain_scale,
        });
    }
    Ok(out)
}

/// Joint friction loss, damping and armature of every driven joint, each drawn per joint
/// (ranges of one value draw nothing).
fn randomise_joints<R: Rng>(
    m: &mut MjModel,
    index: &RobotIndex,
    cfg: &DomainRandConfig,
    rng: &mut R,
) {
    for j in &index.joints {
        m.dof_frictionloss_mut()[j.dof] += uniform(rng, cfg.joint_friction_loss);
        m.dof_damping_mut()[j.dof] += uniform(rng, cfg.joint_damping);
        m.dof_armature_mut()[j.dof] *= uniform(rng, cfg.armature_scale);
    }
}

/// Scales the stiffness and damping the model holds for the driven joints: a position
/// actuator's gain and bias, a motor's or applied torque's joint damping.
fn scale_gains(m: &mut MjModel, index: &RobotIndex, s: f64) {
    for j in &index.joints {
        match j.drive {
            Drive::Position { actuator: a } => {
                // SAFETY: plain numeric parameters of an existing actuator; no sizes change.
                unsafe {
                    m.actuator_gainprm_mut()[a][0] *= s;
                }
                let b = &mut m.actuator_biasprm_mut()[a];
                b[1] *= s;
                b[2] *= s;
            }
            Drive::Motor { .. } | Drive::Applied => m.dof_damping_mut()[j.dof] *= s,
        }
    }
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
    // A range of one value draws nothing (as `uniform`), so that a fixed perturbation leaves
    // the env's stream, and with it spawn points, headings and commands, as without it.
    let [lo, hi] = cfg.action_latency_steps;
    EpisodeDraw {
        variant: if num_variants > 1 {
            rng.random_range(0..num_variants)
        } else {
            0
        },
        motor_strength: (0..num_joints)
            .map(|_| uniform(rng, cfg.motor_strength))
            .collect(),
        latency_steps: if hi > lo {
            rng.random_range(lo..=hi)
        } else {
            lo
        },
        steps_to_push: push_interval(cfg, step_dt, rng),
    }
}

/// Env steps until the next push.
pub fn push_interval<R: Rng>(cfg: &DomainRandConfig, step_dt: f64, rng: &mut R) -> usize {
    ((uniform(rng, cfg.push_interval_s) / step_dt).round() as usize).max(1)
}

/// A push: a planar velocity change of the base (m/s, world frame) for a robot heading `yaw`.
pub fn push<R: Rng>(cfg: &DomainRandConfig, yaw: f64, rng: &mut R) -> [f64; 2] {
    let v = cfg.push_vel_xy;
    let (s, c) = yaw.sin_cos();
    match cfg.push_direction {
        PushDirection::Random => [uniform(rng, [-v, v]), uniform(rng, [-v, v])],
        PushDirection::Forward => [v * c, v * s],
        PushDirection::Sideways => [-v * s, v * c],
    }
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
            let p = push(&cfg, 0.3, &mut rng);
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

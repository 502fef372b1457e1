//! Observation scales, clipping and noise amplitudes (`env.observations` of a run's config).

use serde::{Deserialize, Serialize};

/// A `[lo, hi]` range.
pub type Range = [f64; 2];

/// Scales (legged_gym's `obs_scales`), clipping and additive uniform noise of observations.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObservationConfig {
    /// Scale of the base linear velocity (privileged).
    pub lin_vel_scale: f64,
    /// Scale of the base angular velocity.
    pub ang_vel_scale: f64,
    /// Scale of joint positions.
    pub dof_pos_scale: f64,
    /// Scale of joint velocities.
    pub dof_vel_scale: f64,
    /// Scale of scan heights.
    pub height_scale: f64,
    /// Every observation is clipped to ±this after scaling.
    pub clip: f64,
    /// Scan readings are clipped to `[lo, hi]` metres before scaling.
    pub height_clip: Range,
    /// Multiplies every noise amplitude below; 0 turns proprioceptive noise off.
    pub noise_level: f64,
    /// Uniform noise amplitude on the angular velocity (rad/s).
    pub noise_ang_vel: f64,
    /// … on projected gravity.
    pub noise_gravity: f64,
    /// … on joint positions (rad).
    pub noise_dof_pos: f64,
    /// … on joint velocities (rad/s).
    pub noise_dof_vel: f64,
}

impl Default for ObservationConfig {
    fn default() -> Self {
        Self {
            lin_vel_scale: 2.0,
            ang_vel_scale: 0.25,
            dof_pos_scale: 1.0,
            dof_vel_scale: 0.05,
            height_scale: 1.0,
            clip: 100.0,
            height_clip: [-1.0, 2.0],
            noise_level: 1.0,
            noise_ang_vel: 0.2,
            noise_gravity: 0.05,
            noise_dof_pos: 0.01,
            noise_dof_vel: 1.5,
        }
    }
}

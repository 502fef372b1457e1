//! The joint drives of one env: actions become PD targets, and the targets become MuJoCo
//! controls (or applied torques) at every physics sub-step, with the episode's latency and
//! motor strengths.

use std::sync::Arc;

use mujoco_rs::prelude::*;

use crate::robot::{Drive, JointIndex, RobotIndex};

/// Actions, targets and the torques commanded for the actuated joints (policy order).
#[derive(Clone, Debug)]
pub struct Drives {
    /// This step's action (clipped, non-finite values zeroed).
    pub action: Vec<f64>,
    /// The previous step's action.
    pub last_action: Vec<f64>,
    /// PD targets of this step's action.
    pub target: Vec<f64>,
    /// PD targets of the previous action (what a delayed sub-step still tracks).
    pub prev_target: Vec<f64>,
    /// Torque the last sub-step commanded per joint (0 for MuJoCo position actuators, whose
    /// force MuJoCo computes).
    pub applied: Vec<f64>,
}

impl Drives {
    /// Drives at rest at the default pose `q_default`.
    pub fn new(q_default: &[f64]) -> Self {
        let n = q_default.len();
        Self {
            action: vec![0.0; n],
            last_action: vec![0.0; n],
            target: q_default.to_vec(),
            prev_target: q_default.to_vec(),
            applied: vec![0.0; n],
        }
    }

    /// Back to rest at the default pose (a reset).
    pub fn reset(&mut self, q_default: &[f64]) {
        self.target.copy_from_slice(q_default);
        self.prev_target.copy_from_slice(q_default);
        self.action.iter_mut().for_each(|a| *a = 0.0);
        self.last_action.iter_mut().for_each(|a| *a = 0.0);
        self.applied.iter_mut().for_each(|a| *a = 0.0);
    }

    /// Takes a new action: `q_target = q_default + scale · clip(action)`, the old action and
    /// targets kept as the previous ones.
    pub fn set_action(&mut self, action: &[f32], clip: f64, q_default: &[f64], scale: f64) {
        std::mem::swap(&mut self.last_action, &mut self.action);
        std::mem::swap(&mut self.prev_target, &mut self.target);
        debug_assert_eq!(action.len(), self.action.len());
        for (i, (&raw, a)) in action.iter().zip(self.action.iter_mut()).enumerate() {
            let clipped = (raw as f64).clamp(-clip, clip);
            *a = if clipped.is_finite() { clipped } else { 0.0 };
            self.target[i] = q_default[i] + scale * *a;
        }
    }

    /// PD control of every driven joint for one physics sub-step: `delayed` sub-steps (the
    /// episode's latency) still track the previous targets; held joints track their defaults.
    pub fn apply(
        &mut self,
        data: &mut MjData<Arc<MjModel>>,
        index: &RobotIndex,
        delayed: bool,
        motor_strength: &[f64],
    ) {
        for (i, j) in index.joints.iter().enumerate() {
            let target = if delayed {
                self.prev_target[i]
            } else {
                self.target[i]
            };
            self.applied[i] = drive(data, j, target, motor_strength[i]);
        }
        for j in &index.held {
            drive(data, j, j.default, 1.0);
        }
    }
}

/// Drives joint `j` towards `target` with the motor's `strength`; the torque it commanded.
fn drive(data: &mut MjData<Arc<MjModel>>, j: &JointIndex, target: f64, strength: f64) -> f64 {
    let q = data.qpos()[j.qpos];
    match j.drive {
        Drive::Position { actuator } => {
            // MuJoCo's position actuator applies kp·(ctrl − q) − kd·q̇; scaling the error by the
            // motor strength scales the P term as a weaker motor would.
            data.ctrl_mut()[actuator] = q + strength * (target - q);
            0.0
        }
        // The damping half of PD is MuJoCo joint damping (see `robot::model`), integrated implicitly.
        Drive::Motor { actuator, gear } => {
            let tau = (strength * j.kp * (target - q)).clamp(-j.torque_limit, j.torque_limit);
            data.ctrl_mut()[actuator] = tau / gear;
            tau
        }
        Drive::Applied => {
            let tau = (strength * j.kp * (target - q)).clamp(-j.torque_limit, j.torque_limit);
            data.qfrc_applied_mut()[j.dof] = tau;
            tau
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actions_become_clipped_targets_and_keep_the_previous_ones() {
        let q0 = [0.1, -0.5];
        let mut d = Drives::new(&q0);
        d.set_action(&[2.0, f32::NAN], 1.5, &q0, 0.25);
        assert_eq!(d.action, vec![1.5, 0.0]);
        assert_eq!(d.target, vec![0.1 + 0.375, -0.5]);
        d.set_action(&[-1.0, 0.4], 1.5, &q0, 0.25);
        assert_eq!(d.last_action, vec![1.5, 0.0]);
        assert_eq!(d.prev_target, vec![0.1 + 0.375, -0.5]);
        assert!((d.target[1] - (-0.5 + 0.1)).abs() < 1e-6);
        d.reset(&q0);
        assert_eq!(
            (d.action.clone(), d.target.clone()),
            (vec![0.0; 2], q0.to_vec())
        );
    }
}

//! The joint drives of one env: actions become PD targets, and the targets become MuJoCo
//! controls (or applied torques) at every physics sub-step, with the episode's latency and
//! motor strengths.

use std::sync::Arc;

use mujoco_rs::prelude::*;

use dppo_obs::action::ActionDecoder;
use dppo_obs::gait::GaitClock;

use crate::config::MAX_LATENCY_POLICY_STEPS;
use crate::domain_rand::Variant;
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
    /// PD targets of the previous actions, newest first (`earlier[0]` is the last step's):
    /// what a sub-step still tracks while a new action is delayed.
    earlier: Vec<Vec<f64>>,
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
            earlier: vec![q_default.to_vec(); MAX_LATENCY_POLICY_STEPS],
            applied: vec![0.0; n],
        }
    }

    /// Back to rest at the default pose (a reset).
    pub fn reset(&mut self, q_default: &[f64]) {
        self.target.copy_from_slice(q_default);
        for t in &mut self.earlier {
            t.copy_from_slice(q_default);
        }
        self.action.iter_mut().for_each(|a| *a = 0.0);
        self.last_action.iter_mut().for_each(|a| *a = 0.0);
        self.applied.iter_mut().for_each(|a| *a = 0.0);
    }

    /// Takes a new action row, decoded by `decoder` (the joints' clipped actions and PD
    /// targets, the clock's rate into `clock`), the old action and targets kept as the
    /// previous ones. Returns whether the clock took a rate.
    pub fn set_action(
        &mut self,
        raw: &[f32],
        decoder: &ActionDecoder,
        clock: &mut GaitClock,
    ) -> bool {
        std::mem::swap(&mut self.last_action, &mut self.action);
        // The oldest buffered targets become this step's buffer; this step's become the newest
        // earlier ones.
        self.earlier.rotate_right(1);
        std::mem::swap(&mut self.earlier[0], &mut self.target);
        decoder.decode(raw, &mut self.action, &mut self.target, clock)
    }

    /// The targets that physics sub-step `sub` of this policy step tracks when a new action
    /// reaches the motors `latency` physics steps after it was given (`decimation` sub-steps
    /// per policy step): the newest action that has arrived by then ([`Self::apply`]'s rule).
    #[cfg(test)]
    fn target_at(&self, sub: usize, latency: usize, decimation: usize) -> &[f64] {
        arrived(&self.target, &self.earlier, sub, latency, decimation)
    }

    /// PD control of every driven joint for physics sub-step `sub` of a policy step of
    /// `decimation`: each tracks [`Self::target_at`] under the episode's `latency`, with its
    /// motor's strength and the model variant's stiffness scale; held joints track their
    /// defaults.
    #[allow(clippy::too_many_arguments)]
    pub fn apply(
        &mut self,
        data: &mut MjData<Arc<MjModel>>,
        index: &RobotIndex,
        sub: usize,
        latency: usize,
        decimation: usize,
        motor_strength: &[f64],
        variant: &Variant,
    ) {
        let targets = arrived(&self.target, &self.earlier, sub, latency, decimation);
        for (i, j) in index.joints.iter().enumerate() {
            let strength = motor_strength[i] * variant.stiffness_scale(j.drive);
            self.applied[i] = drive(data, j, targets[i], strength);
        }
        for j in &index.held {
            drive(data, j, j.default, 1.0);
        }
    }
}

/// The targets of the newest action that has reached the motors by sub-step `sub` under
/// `latency` physics steps (the newest action `a_t` arrives at physics step
/// `t · decimation + latency`): `target`, or the one of `earlier` that many actions back.
fn arrived<'a>(
    target: &'a [f64],
    earlier: &'a [Vec<f64>],
    sub: usize,
    latency: usize,
    decimation: usize,
) -> &'a [f64] {
    match latency.saturating_sub(sub).div_ceil(decimation.max(1)) {
        0 => target,
        k => &earlier[(k - 1).min(earlier.len() - 1)],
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

    use dppo_obs::gait::GaitParams;

    pub(super) fn decoder(q0: &[f64], clip: f64, scale: f64) -> ActionDecoder {
        ActionDecoder {
            q_default: q0.to_vec(),
            action_scale: scale,
            action_clip: clip,
            phase_rate_action: None,
            phase_rate_per_swing: false,
        }
    }

    pub(super) fn clock() -> GaitClock {
        GaitClock::new(GaitParams {
            cycle_time: 0.8,
            swing_ratio: 0.4,
        })
    }

    #[test]
    fn actions_become_clipped_targets_and_keep_the_previous_ones() {
        let q0 = [0.1, -0.5];
        let mut d = Drives::new(&q0);
        let dec = decoder(&q0, 1.5, 0.25);
        d.set_action(&[2.0, f32::NAN], &dec, &mut clock());
        assert_eq!(d.action, vec![1.5, 0.0]);
        assert_eq!(d.target, vec![0.1 + 0.375, -0.5]);
        d.set_action(&[-1.0, 0.4], &dec, &mut clock());
        assert_eq!(d.last_action, vec![1.5, 0.0]);
        assert_eq!(d.earlier[0], vec![0.1 + 0.375, -0.5]);
        assert!((d.target[1] - (-0.5 + 0.1)).abs() < 1e-6);
        d.reset(&q0);
        assert_eq!(
            (d.action.clone(), d.target.clone()),
            (vec![0.0; 2], q0.to_vec())
        );
    }
}

#[cfg(test)]
mod latency_tests {
    use super::*;

    /// A sub-step tracks the newest action that has reached the motors: with 4 sub-steps a
    /// policy step, a latency of 2 physics steps delays the first two sub-steps by one action,
    /// a latency of 8 (two policy steps) every sub-step by two, 6 the first two by two and the
    /// last two by one.
    #[test]
    fn a_delayed_sub_step_tracks_the_action_that_has_arrived() {
        let q0 = [0.0];
        let mut d = Drives::new(&q0);
        let dec = super::tests::decoder(&q0, 10.0, 1.0);
        for a in [1.0, 2.0, 3.0] {
            d.set_action(&[a], &dec, &mut super::tests::clock());
        }
        let at = |d: &Drives, sub, latency| d.target_at(sub, latency, 4)[0];
        assert_eq!((0..4).map(|s| at(&d, s, 0)).collect::<Vec<_>>(), [3.0; 4]);
        assert_eq!(
            (0..4).map(|s| at(&d, s, 2)).collect::<Vec<_>>(),
            [2.0, 2.0, 3.0, 3.0]
        );
        assert_eq!((0..4).map(|s| at(&d, s, 4)).collect::<Vec<_>>(), [2.0; 4]);
        assert_eq!(
            (0..4).map(|s| at(&d, s, 6)).collect::<Vec<_>>(),
            [1.0, 1.0, 2.0, 2.0]
        );
        assert_eq!((0..4).map(|s| at(&d, s, 8)).collect::<Vec<_>>(), [1.0; 4]);
        // Before any action arrived, the default pose.
        assert_eq!(at(&d, 0, 16), 0.0);
        d.reset(&q0);
        assert_eq!(at(&d, 0, 8), 0.0);
    }
}

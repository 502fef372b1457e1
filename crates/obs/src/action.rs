//! What a policy's action row means: the joints' position targets and, for a policy with the
//! gait's phase-rate action, the clock's rate. The simulated env and the robot-side controller
//! both decode with [`ActionDecoder`], so a runtime cannot read an action differently from
//! training; an action space that grows grows here.

use crate::gait::GaitClock;

/// The layout of an action row and how it becomes PD targets and a clock rate.
#[derive(Clone, Debug, PartialEq)]
pub struct ActionDecoder {
    /// Default joint pose (rad, policy order): the target of a zero action.
    pub q_default: Vec<f64>,
    /// `q_target = q_default + action_scale · clip(a)`.
    pub action_scale: f64,
    /// Joint actions are clipped to ±this.
    pub action_clip: f64,
    /// The range `[lo, hi]` the clock's rate `1 + a` is clamped to, where the row's last entry
    /// is the phase-rate action.
    pub phase_rate_action: Option<[f64; 2]>,
    /// The rate is taken only at the first step after a leg began its swing.
    pub phase_rate_per_swing: bool,
}

impl ActionDecoder {
    /// Joints driven.
    pub fn joints(&self) -> usize {
        self.q_default.len()
    }

    /// Entries of one action row: the joints', then the phase-rate action if any.
    pub fn width(&self) -> usize {
        self.joints() + self.phase_rate_action.is_some() as usize
    }

    /// Decodes one row (`raw`, [`Self::width`] values): the clipped joint actions (a
    /// non-finite one becomes 0) into `action`, their PD targets into `targets`, and the
    /// clock's rate set from the phase-rate action under the per-swing rule. Returns whether
    /// the clock took a rate (`false` without the action, or between swings).
    pub fn decode(
        &self,
        raw: &[f32],
        action: &mut [f64],
        targets: &mut [f64],
        clock: &mut GaitClock,
    ) -> bool {
        debug_assert_eq!(raw.len(), self.width());
        let (joints, rest) = raw.split_at(self.joints());
        for (i, &r) in joints.iter().enumerate() {
            let a = (r as f64).clamp(-self.action_clip, self.action_clip);
            action[i] = if a.is_finite() { a } else { 0.0 };
            targets[i] = self.q_default[i] + self.action_scale * action[i];
        }
        match (self.phase_rate_action, rest.first()) {
            (Some(range), Some(&a)) => clock.set_rate(a as f64, range, self.phase_rate_per_swing),
            _ => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gait::GaitParams;

    fn clock() -> GaitClock {
        GaitClock::new(GaitParams {
            cycle_time: 0.8,
            swing_ratio: 0.4,
        })
    }

    #[test]
    fn joints_become_clipped_targets_and_the_last_entry_sets_the_rate() {
        let d = ActionDecoder {
            q_default: vec![0.1, -0.5],
            action_scale: 0.25,
            action_clip: 1.5,
            phase_rate_action: Some([0.5, 1.5]),
            phase_rate_per_swing: true,
        };
        assert_eq!(d.width(), 3);
        let (mut a, mut t, mut c) = ([0.0; 2], [0.0; 2], clock());
        assert!(d.decode(&[2.0, f32::NAN, -0.25], &mut a, &mut t, &mut c));
        assert_eq!(a, [1.5, 0.0]);
        assert_eq!(t, [0.1 + 0.375, -0.5]);
        assert_eq!(c.rate, 0.75);
        // Between swings the rate holds.
        assert!(!d.decode(&[0.0, 0.0, 0.4], &mut a, &mut t, &mut c));
        assert_eq!(c.rate, 0.75);
    }

    #[test]
    fn without_the_phase_rate_action_the_row_is_the_joints() {
        let d = ActionDecoder {
            q_default: vec![0.0],
            action_scale: 1.0,
            action_clip: 10.0,
            phase_rate_action: None,
            phase_rate_per_swing: false,
        };
        assert_eq!(d.width(), 1);
        let (mut a, mut t, mut c) = ([0.0], [0.0], clock());
        assert!(!d.decode(&[0.5], &mut a, &mut t, &mut c));
        assert_eq!((a, t, c.rate), ([0.5], [0.5], 1.0));
    }
}

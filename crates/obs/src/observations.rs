//! Observation groups and their exact layouts — the one place that says what each value is.
//!
//! With `J` actuated joints and `F` feet (defaults: J = 18, F = 2):
//!
//! | group | dim | contents, in order (scale from [`ObservationConfig`]) |
//! | --- | --- | --- |
//! | `proprio` | 16 + 3J | base angular velocity, body frame (3, `ang_vel_scale`); projected gravity (3); command vx, vy (`lin_vel_scale`), ωz (`ang_vel_scale`) (3); q − q_default (J, `dof_pos_scale`); q̇ (J, `dof_vel_scale`); last action (J); velocity vx, vy, ωz averaged over the last gait cycle, yaw frame (3, as the command); sin 2πφ, cos 2πφ (2); swing ratio ρ (1); cycle time in s (1) |
//! | `history` | 50 · proprio | the last 50 `proprio` frames, oldest first, newest (this step's) last; at reset every frame is the first frame |
//! | `scan_clean` | 441 | base height minus terrain height at each scan dot (m, clipped to `height_clip`, `height_scale`), dots row-major (`iy · nx + ix`, x along the heading) |
//! | `scan` | 441 | `scan_clean` as the student perceives it (the scan noise model) |
//! | `privileged` | 9 + J + F | base linear velocity, body frame (3, `lin_vel_scale`); ground friction (1); added base mass in kg (1); motor strength per joint (J); contact force per foot in body weights (F); last push velocity x, y (2, m/s); seconds since that push / 10 (1); base height above the terrain, m (1) |
//!
//! Proprioceptive noise (uniform, `noise_level ·` the per-quantity amplitude) is applied to
//! angular velocity, gravity, q and q̇ before they enter `proprio` (and so `history`). Every value
//! is finally clipped to ±`clip`.

use crate::config::ObservationConfig;

pub use crate::layout::{GROUPS, HISTORY_LEN, ObsLayout, group};

/// Inputs of one `proprio` frame (already noisy where noise applies).
pub struct ProprioInputs<'a> {
    /// Body-frame angular velocity.
    pub ang_vel: [f64; 3],
    /// Gravity direction in the body frame.
    pub gravity: [f64; 3],
    /// Command.
    pub command: [f64; 3],
    /// q − q_default.
    pub dq: &'a [f64],
    /// q̇.
    pub qd: &'a [f64],
    /// Last action.
    pub action: &'a [f64],
    /// Gait-cycle average velocity (yaw frame).
    pub avg_vel: [f64; 3],
    /// Gait phase φ.
    pub phase: f64,
    /// Swing ratio ρ.
    pub swing_ratio: f64,
    /// Cycle time (s).
    pub cycle_time: f64,
}

/// Writes one `proprio` frame into `out` (length [`ObsLayout::proprio`]).
pub fn write_proprio(cfg: &ObservationConfig, p: &ProprioInputs<'_>, out: &mut [f32]) {
    let mut w = Writer {
        out,
        at: 0,
        clip: cfg.clip,
    };
    w.put3(p.ang_vel, cfg.ang_vel_scale);
    w.put3(p.gravity, 1.0);
    w.put3s(
        p.command,
        [cfg.lin_vel_scale, cfg.lin_vel_scale, cfg.ang_vel_scale],
    );
    w.put(p.dq, cfg.dof_pos_scale);
    w.put(p.qd, cfg.dof_vel_scale);
    w.put(p.action, 1.0);
    w.put3s(
        p.avg_vel,
        [cfg.lin_vel_scale, cfg.lin_vel_scale, cfg.ang_vel_scale],
    );
    let (s, c) = (2.0 * std::f64::consts::PI * p.phase).sin_cos();
    w.put(&[s, c, p.swing_ratio, p.cycle_time], 1.0);
    debug_assert_eq!(w.at, w.out.len());
}

/// Inputs of the `privileged` group.
pub struct PrivilegedInputs<'a> {
    /// Body-frame linear velocity.
    pub lin_vel: [f64; 3],
    /// Ground friction.
    pub friction: f64,
    /// Added base mass (kg).
    pub added_mass: f64,
    /// Motor strength per joint.
    pub motor_strength: &'a [f64],
    /// Contact force per foot (body weights).
    pub foot_force: &'a [f64],
    /// Last push (m/s).
    pub push: [f64; 2],
    /// Seconds since that push.
    pub since_push: f64,
    /// Base height above the terrain (m).
    pub base_height: f64,
}

/// Writes the `privileged` group into `out`.
pub fn write_privileged(cfg: &ObservationConfig, p: &PrivilegedInputs<'_>, out: &mut [f32]) {
    let mut w = Writer {
        out,
        at: 0,
        clip: cfg.clip,
    };
    w.put3(p.lin_vel, cfg.lin_vel_scale);
    w.put(&[p.friction, p.added_mass], 1.0);
    w.put(p.motor_strength, 1.0);
    w.put(p.foot_force, 1.0);
    w.put(
        &[
            p.push[0],
            p.push[1],
            (p.since_push / 10.0).min(1.0),
            p.base_height,
        ],
        1.0,
    );
    debug_assert_eq!(w.at, w.out.len());
}

/// Shifts the history one frame towards the past and appends `frame` as the newest.
pub fn push_history(history: &mut [f32], frame: &[f32]) {
    let d = frame.len();
    history.copy_within(d.., 0);
    let n = history.len();
    history[n - d..].copy_from_slice(frame);
}

/// Fills every history frame with `frame` (at reset).
pub fn fill_history(history: &mut [f32], frame: &[f32]) {
    for chunk in history.chunks_exact_mut(frame.len()) {
        chunk.copy_from_slice(frame);
    }
}

/// Turns terrain heights at the dots into scan readings: `base_z − h`, clipped, scaled.
pub fn write_scan(cfg: &ObservationConfig, base_z: f64, terrain: &[f32], out: &mut [f32]) {
    let [lo, hi] = cfg.height_clip;
    for (o, &h) in out.iter_mut().zip(terrain) {
        *o = ((base_z - h as f64).clamp(lo, hi) * cfg.height_scale) as f32;
    }
}

struct Writer<'a> {
    out: &'a mut [f32],
    at: usize,
    clip: f64,
}

impl Writer<'_> {
    fn put(&mut self, v: &[f64], scale: f64) {
        for (o, x) in self.out[self.at..self.at + v.len()].iter_mut().zip(v) {
            *o = (x * scale).clamp(-self.clip, self.clip) as f32;
        }
        self.at += v.len();
    }
    fn put3(&mut self, v: [f64; 3], scale: f64) {
        self.put(&v, scale);
    }
    fn put3s(&mut self, v: [f64; 3], s: [f64; 3]) {
        self.put(&[v[0] * s[0], v[1] * s[1], v[2] * s[2]], 1.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_layout_matches_the_design() {
        let l = ObsLayout {
            joints: 18,
            feet: 2,
            dots: 441,
        };
        assert_eq!(l.proprio(), 70);
        assert_eq!(l.history(), 3500);
        let names: Vec<_> = l.groups().into_iter().map(|g| (g.name, g.dim)).collect();
        assert_eq!(names[2], ("scan_clean".to_string(), 441));
    }

    #[test]
    fn history_is_oldest_first() {
        let mut h = vec![0.0f32; 6];
        fill_history(&mut h, &[1.0, 1.0]);
        push_history(&mut h, &[2.0, 2.0]);
        push_history(&mut h, &[3.0, 3.0]);
        assert_eq!(h, vec![1.0, 1.0, 2.0, 2.0, 3.0, 3.0]);
    }

    #[test]
    fn proprio_frame_is_filled_exactly() {
        let cfg = ObservationConfig::default();
        let z = [0.0; 2];
        let p = ProprioInputs {
            ang_vel: [4.0, 0.0, 0.0],
            gravity: [0.0, 0.0, -1.0],
            command: [1.0, 0.0, 0.0],
            dq: &z,
            qd: &z,
            action: &[500.0, 0.0],
            avg_vel: [0.0; 3],
            phase: 0.25,
            swing_ratio: 0.4,
            cycle_time: 0.8,
        };
        let mut out = vec![f32::NAN; 16 + 6];
        write_proprio(&cfg, &p, &mut out);
        assert_eq!(out[0], 1.0); // 4 rad/s × 0.25
        assert_eq!(out[5], -1.0);
        assert_eq!(out[6], 2.0); // 1 m/s × 2
        assert_eq!(out[13], 100.0); // clipped action
        assert!((out[18] - 1.0).abs() < 1e-6 && out[19].abs() < 1e-6); // sin, cos of 2π·0.25
        assert_eq!(&out[20..], &[0.4, 0.8]);
    }
}

//! Reward terms: pure functions of a [`RewardState`], so each can be tested on constructed
//! states without a simulator.
//!
//! The total is `Σ terms · dt` (legged_gym's convention: weights are per second), optionally
//! clipped at zero, plus the termination reward on a failing step.
//! Periodic reward: the paper's text pairs the force term with stance and the speed term with
//! swing; the physically meaningful pairing, used here, is the opposite — a swinging foot should
//! carry no force, a standing foot should not move (Siekmann et al.).

use crate::config::{RewardConfig, Term};
use crate::gait::{GaitClock, VonMisesCdf};

/// How far around a foot's contact geoms the terrain is read for [`feet_on_edges`] (m): half
/// the default foot's width, so the samples cover the sole.
pub const EDGE_REACH: f64 = 0.05;

/// What a reward term reads that the env measures only when a term of nonzero weight asks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Needs {
    /// Only what every step measures.
    Nothing,
    /// Each foot's height above the terrain under it ([`RewardState::foot_clearance`]).
    FootClearance,
    /// The height range of the terrain under each foot ([`RewardState::foot_terrain_range`]).
    FootTerrainRange,
}

/// One reward term: legged_gym's `_reward_NAME` with its scale, registered by name.
pub struct RewardTerm {
    /// Its name: the log column `rew_NAME` (and `Episode/rew_NAME`).
    pub name: &'static str,
    /// Its weight in the config; a term of weight 0 is not computed.
    pub weight: fn(&RewardConfig) -> f64,
    /// Its weighted value for one step (before the `dt` factor).
    pub value: fn(&RewardConfig, &VonMisesCdf, &RewardState<'_>) -> f64,
    /// What it reads that the env measures only on request.
    pub needs: Needs,
}

impl std::fmt::Debug for RewardTerm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RewardTerm")
            .field("name", &self.name)
            .field("needs", &self.needs)
            .finish()
    }
}

const fn term(
    name: &'static str,
    weight: fn(&RewardConfig) -> f64,
    value: fn(&RewardConfig, &VonMisesCdf, &RewardState<'_>) -> f64,
) -> RewardTerm {
    RewardTerm {
        name,
        weight,
        value,
        needs: Needs::Nothing,
    }
}

/// A term of the form `Term::eval(x)` over one raw quantity of the state.
macro_rules! shaped {
    ($name:literal, $field:ident, |$cfg:ident, $s:ident| $x:expr) => {
        term(
            $name,
            |c| c.$field.weight,
            |$cfg, _, $s| $cfg.$field.eval($x),
        )
    };
}

/// Every reward term, in the order of [`RewardTerms::values`] and of the log columns.
pub const TERMS: [RewardTerm; 21] = [
    term(
        "tracking_x",
        |c| c.tracking_weights[0],
        |c, _, s| tracking_of(c, s, 0),
    ),
    term(
        "tracking_y",
        |c| c.tracking_weights[1],
        |c, _, s| tracking_of(c, s, 1),
    ),
    term(
        "tracking_yaw",
        |c| c.tracking_weights[2],
        |c, _, s| tracking_of(c, s, 2),
    ),
    term(
        "periodic_swing_force",
        |c| c.swing_force_weight,
        |c, vm, s| periodic(c, vm, s).0,
    ),
    term(
        "periodic_stance_speed",
        |c| c.stance_speed_weight,
        |c, vm, s| periodic(c, vm, s).1,
    ),
    shaped!("action_rate", action_rate, |c, s| norm_diff(
        s.action,
        s.last_action
    )),
    shaped!("dof_limits", dof_limits, |c, s| limit_violation(
        s.q,
        s.soft_limits
    )),
    shaped!("dof_vel", dof_vel, |c, s| sq_norm(s.qd)),
    shaped!("dof_acc", dof_acc, |c, s| dof_acc_sq(s.qd, s.last_qd, s.dt)),
    shaped!("arm_dof", arm_dof, |c, s| s
        .arm_joints
        .iter()
        .map(|&j| (s.q[j] - s.q_default[j]).abs())
        .sum()),
    shaped!("orientation", orientation, |c, s| s.roll_pitch[0].powi(2)
        + s.roll_pitch[1].powi(2)),
    shaped!("torso_yaw", torso_yaw, |c, s| s.torso_yaw.abs()),
    shaped!("torques", torques, |c, s| sq_norm(s.torques).sqrt()),
    shaped!("lin_vel_z", lin_vel_z, |c, s| s.lin_vel_z.powi(2)),
    shaped!("ang_vel_xy", ang_vel_xy, |c, s| s.ang_vel_xy[0].powi(2)
        + s.ang_vel_xy[1].powi(2)),
    shaped!("base_height", base_height, |c, s| (s.base_height
        - c.base_height_target)
        .powi(2)),
    shaped!("collision", collision, |c, s| s.collisions as f64),
    term(
        "contact_schedule",
        |c| c.contact_schedule,
        |c, vm, s| c.contact_schedule * contact_schedule(c, vm, s),
    ),
    shaped!("swing_reference", swing_reference, |c, s| {
        swing_reference_error(c, s)
    }),
    RewardTerm {
        needs: Needs::FootClearance,
        ..shaped!("swing_clearance", swing_clearance, |c, s| {
            swing_clearance_deficit(c, s)
        })
    },
    RewardTerm {
        needs: Needs::FootTerrainRange,
        ..shaped!("feet_edge", feet_edge, |c, s| feet_on_edges(c, s) as f64)
    },
];

/// Number of reward terms.
pub const NUM_TERMS: usize = TERMS.len();

/// Names of the reward terms, in the order of [`RewardTerms::values`] (from [`TERMS`]).
pub const TERM_NAMES: [&str; NUM_TERMS] = {
    let mut names = [""; NUM_TERMS];
    let mut i = 0;
    while i < NUM_TERMS {
        names[i] = TERMS[i].name;
        i += 1;
    }
    names
};

/// Whether a term of nonzero weight in `cfg` reads what `what` names (so the env measures it).
pub fn needs(cfg: &RewardConfig, what: Needs) -> bool {
    TERMS
        .iter()
        .any(|t| t.needs == what && (t.weight)(cfg) != 0.0)
}

/// What the reward needs to know about one env after a step. Slices are in policy joint order
/// or foot order.
#[derive(Clone, Debug)]
pub struct RewardState<'a> {
    /// Commanded `(vx, vy, ωz)` in the yaw frame.
    pub command: [f64; 3],
    /// Measured `(vx, vy, ωz)` in the yaw frame.
    pub velocity: [f64; 3],
    /// Base linear velocity z (world, m/s).
    pub lin_vel_z: f64,
    /// Base angular velocity x, y (body frame, rad/s).
    pub ang_vel_xy: [f64; 2],
    /// Base roll and pitch (rad).
    pub roll_pitch: [f64; 2],
    /// Torso yaw relative to the legs (rad).
    pub torso_yaw: f64,
    /// Base height (m) above what `base_height_reference` names.
    pub base_height: f64,
    /// The action of this step (policy order, clipped).
    pub action: &'a [f64],
    /// Previous action.
    pub last_action: &'a [f64],
    /// Joint positions.
    pub q: &'a [f64],
    /// Joint velocities.
    pub qd: &'a [f64],
    /// Joint velocities one policy step before.
    pub last_qd: &'a [f64],
    /// Default pose.
    pub q_default: &'a [f64],
    /// Soft joint limits `[lo, hi]`.
    pub soft_limits: &'a [[f64; 2]],
    /// Joint torques (N·m).
    pub torques: &'a [f64],
    /// Policy indices of the arm joints.
    pub arm_joints: &'a [usize],
    /// Contact force magnitude of each foot, in body weights.
    pub foot_force: &'a [f64],
    /// Speed of each foot (m/s).
    pub foot_speed: &'a [f64],
    /// Height of each foot's lowest point above the terrain under it (m); empty when no term
    /// reads it.
    pub foot_clearance: &'a [f64],
    /// Height range of the terrain under each foot (m); empty when no term reads it.
    pub foot_terrain_range: &'a [f64],
    /// Penalised bodies in contact.
    pub collisions: usize,
    /// The gait clock.
    pub gait: &'a GaitClock,
    /// Phase offset of each foot.
    pub leg_offsets: &'a [f64],
    /// Swing reference of the robot: `(joint, foot, scale, stride)`.
    pub swing_reference: &'a [(usize, usize, f64, f64)],
    /// Policy period (s).
    pub dt: f64,
}

/// Weighted value of each term for one step (before the `dt` factor).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RewardTerms {
    /// Values in [`TERM_NAMES`] order.
    pub values: [f64; NUM_TERMS],
}

impl RewardTerms {
    /// Sum of all terms times `dt`, clipped at zero if `only_positive`.
    pub fn total(&self, cfg: &RewardConfig, dt: f64) -> f64 {
        let sum: f64 = self.values.iter().sum::<f64>() * dt;
        if cfg.only_positive { sum.max(0.0) } else { sum }
    }
}

impl Term {
    /// Weighted value of the term for the raw quantity `x`: `weight · exp(−k·x)` (bounded) when
    /// `k > 0`, else `weight · x` (a plain penalty).
    pub fn eval(&self, x: f64) -> f64 {
        if self.k > 0.0 {
            self.weight * (-self.k * x).exp()
        } else {
            self.weight * x
        }
    }
}

/// Computes every term of nonzero weight for one env (the others are 0).
pub fn compute(cfg: &RewardConfig, vm: &VonMisesCdf, s: &RewardState<'_>) -> RewardTerms {
    let mut v = [0.0; NUM_TERMS];
    for (out, t) in v.iter_mut().zip(&TERMS) {
        if (t.weight)(cfg) != 0.0 {
            *out = (t.value)(cfg, vm, s);
        }
    }
    RewardTerms { values: v }
}

/// Tracking of command component `i` (x, y, yaw).
fn tracking_of(cfg: &RewardConfig, s: &RewardState<'_>, i: usize) -> f64 {
    tracking(
        cfg.tracking_weights[i],
        cfg.tracking_sharpness[i],
        s.command[i],
        s.velocity[i],
    )
}

/// `λ · exp(−ω |v_des − v|)`.
pub fn tracking(weight: f64, sharpness: f64, desired: f64, actual: f64) -> f64 {
    weight * (-sharpness * (desired - actual).abs()).exp()
}

/// Periodic reward summed over feet: `(swing term, stance term)`.
pub fn periodic(cfg: &RewardConfig, vm: &VonMisesCdf, s: &RewardState<'_>) -> (f64, f64) {
    let (mut swing, mut stance) = (0.0, 0.0);
    for (f, &offset) in s.leg_offsets.iter().enumerate() {
        let (e_swing, e_stance) = s.gait.expected_indicators(vm, offset);
        swing += cfg.swing_force_weight
            * e_swing
            * (-cfg.swing_force_lambda * s.foot_force[f].powi(2)).exp();
        stance += cfg.stance_speed_weight
            * e_stance
            * (-cfg.stance_speed_lambda * s.foot_speed[f].powi(2)).exp();
    }
    (swing, stance)
}

/// Whether each foot's contact matches the gait, in `[−1, 1]` averaged over feet: a foot on the
/// ground scores `2·E[I_stance] − 1`, a foot in the air `1 − 2·E[I_stance]` (humanoid-gym's
/// `feet_contact_number` with the smooth indicators). Unlike the force term, unloading a foot
/// pays in full the moment it leaves the ground, which is what a robot that stands must find.
pub fn contact_schedule(cfg: &RewardConfig, vm: &VonMisesCdf, s: &RewardState<'_>) -> f64 {
    let n = s.leg_offsets.len().max(1) as f64;
    s.leg_offsets
        .iter()
        .zip(s.foot_force)
        .map(|(&offset, &force)| {
            let (_, e_stance) = s.gait.expected_indicators(vm, offset);
            let contact = if force > cfg.contact_threshold {
                1.0
            } else {
                0.0
            };
            1.0 - 2.0 * (contact - e_stance).abs()
        })
        .sum::<f64>()
        / n
}

/// `‖q − q_ref‖₂` over the swing-reference joints, where `q_ref` folds a leg by
/// `scale · A · sin(π · φ_leg / ρ)` while it swings and is the default pose while it stands
/// (humanoid-gym's reference gait, a dense hint of *which* joints make a step). With a stride
/// `S` (rad per m/s of commanded vx) a joint with a `stride` share also swings the leg: from
/// behind to in front during the swing (`−cos(π φ/ρ)`), back linearly during the stance, by
/// `stride · S · vx` — a reference that stepping in place does not satisfy.
pub fn swing_reference_error(cfg: &RewardConfig, s: &RewardState<'_>) -> f64 {
    let rho = s.gait.params.swing_ratio;
    let pi = std::f64::consts::PI;
    s.swing_reference
        .iter()
        .map(|&(j, foot, scale, stride)| {
            let p = s.gait.leg_phase(s.leg_offsets[foot]);
            let (lift, forward) = if p < rho {
                ((pi * p / rho).sin(), -(pi * p / rho).cos())
            } else {
                (0.0, 1.0 - 2.0 * (p - rho) / (1.0 - rho))
            };
            let target = s.q_default[j]
                + scale * cfg.swing_reference_amplitude * lift
                + stride * cfg.swing_reference_stride * s.command[0] * forward;
            (s.q[j] - target).powi(2)
        })
        .sum::<f64>()
        .sqrt()
}

/// How far the swinging feet stay below a clearance profile, summed over feet (m): a foot in
/// swing should be at least `h · sin(π · φ_leg / ρ)` above the terrain under it (`h` =
/// `swing_clearance_height`, highest at mid-swing); a foot in stance, or above the profile,
/// adds nothing. One-sided, as Walk-These-Ways' foot-height term is not: a step onto a stair
/// needs a foot that lifts *at least* this far, and a higher one is no fault.
pub fn swing_clearance_deficit(cfg: &RewardConfig, s: &RewardState<'_>) -> f64 {
    let rho = s.gait.params.swing_ratio;
    s.leg_offsets
        .iter()
        .zip(s.foot_clearance)
        .map(|(&offset, &clearance)| {
            let p = s.gait.leg_phase(offset);
            if p >= rho {
                return 0.0;
            }
            let target = cfg.swing_clearance_height * (std::f64::consts::PI * p / rho).sin();
            (target - clearance).max(0.0)
        })
        .sum()
}

/// Feet in contact (force above `contact_threshold`) whose terrain spans more than
/// `feet_edge_height`: standing on a rim, half over a ditch or a step.
pub fn feet_on_edges(cfg: &RewardConfig, s: &RewardState<'_>) -> usize {
    s.foot_force
        .iter()
        .zip(s.foot_terrain_range)
        .filter(|&(&force, &range)| force > cfg.contact_threshold && range > cfg.feet_edge_height)
        .count()
}

/// Total distance of joint positions outside their soft limits (rad).
pub fn limit_violation(q: &[f64], soft: &[[f64; 2]]) -> f64 {
    q.iter()
        .zip(soft)
        .map(|(&q, &[lo, hi])| (lo - q).max(0.0) + (q - hi).max(0.0))
        .sum()
}

/// `‖q̈‖²` from two velocity samples one policy step apart.
pub fn dof_acc_sq(qd: &[f64], last_qd: &[f64], dt: f64) -> f64 {
    qd.iter()
        .zip(last_qd)
        .map(|(a, b)| ((a - b) / dt).powi(2))
        .sum()
}

fn sq_norm(x: &[f64]) -> f64 {
    x.iter().map(|v| v * v).sum()
}

fn norm_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::term;
    use crate::gait::GaitParams;

    struct Fixture {
        q: Vec<f64>,
        zeros: Vec<f64>,
        limits: Vec<[f64; 2]>,
        gait: GaitClock,
        force: Vec<f64>,
        speed: Vec<f64>,
        clearance: Vec<f64>,
        terrain_range: Vec<f64>,
        action: Vec<f64>,
    }

    impl Fixture {
        fn new() -> Self {
            Self {
                q: vec![0.0; 4],
                zeros: vec![0.0; 4],
                limits: vec![[-1.0, 1.0]; 4],
                gait: GaitClock {
                    params: GaitParams {
                        cycle_time: 0.8,
                        swing_ratio: 0.4,
                    },
                    phase: 0.2,
                    rate: 1.0,
                    swing_began: false,
                },
                force: vec![0.0, 1.0],
                speed: vec![0.0, 0.0],
                clearance: vec![0.0, 0.0],
                terrain_range: vec![0.0, 0.0],
                action: vec![0.0; 4],
            }
        }
        fn state(&self) -> RewardState<'_> {
            RewardState {
                command: [0.5, 0.0, 0.0],
                velocity: [0.5, 0.0, 0.0],
                lin_vel_z: 0.0,
                ang_vel_xy: [0.0, 0.0],
                roll_pitch: [0.0, 0.0],
                torso_yaw: 0.0,
                base_height: 0.89,
                action: &self.action,
                last_action: &self.zeros,
                q: &self.q,
                qd: &self.zeros,
                last_qd: &self.zeros,
                q_default: &self.zeros,
                soft_limits: &self.limits,
                torques: &self.zeros,
                arm_joints: &[2, 3],
                foot_force: &self.force,
                foot_speed: &self.speed,
                foot_clearance: &self.clearance,
                foot_terrain_range: &self.terrain_range,
                collisions: 0,
                gait: &self.gait,
                leg_offsets: &[0.0, 0.5],
                swing_reference: &[(0, 0, -1.0, -1.0), (1, 0, 2.0, 0.0)],
                dt: 0.02,
            }
        }
    }

    fn terms(f: &Fixture) -> RewardTerms {
        compute(
            &RewardConfig::default(),
            &VonMisesCdf::new(50.0),
            &f.state(),
        )
    }

    fn idx(name: &str) -> usize {
        TERM_NAMES.iter().position(|n| *n == name).unwrap()
    }

    /// Terms are registered once each by name; a term of weight 0 is not computed (its
    /// value is exactly 0 even where its raw quantity is not), and the env measures what a
    /// term needs only while the term has weight.
    #[test]
    fn terms_are_registered_by_name_and_zero_weights_are_skipped() {
        let mut names = TERM_NAMES.to_vec();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), NUM_TERMS);
        let mut f = Fixture::new();
        f.q[0] = 3.0; // far outside its soft limit
        let vm = VonMisesCdf::new(50.0);
        let mut cfg = RewardConfig {
            dof_limits: term(-5.0, 0.0),
            ..Default::default()
        };
        assert!(compute(&cfg, &vm, &f.state()).values[idx("dof_limits")] < 0.0);
        cfg.dof_limits = term(0.0, 0.0);
        assert_eq!(
            compute(&cfg, &vm, &f.state()).values[idx("dof_limits")],
            0.0
        );
        cfg.swing_clearance = term(0.0, 0.0);
        assert!(!needs(&cfg, Needs::FootClearance));
        cfg.swing_clearance = term(-10.0, 0.0);
        assert!(needs(&cfg, Needs::FootClearance));
        assert_eq!(
            needs(&cfg, Needs::FootTerrainRange),
            cfg.feet_edge.weight != 0.0
        );
    }

    #[test]
    fn tracking_peaks_at_the_command() {
        assert_eq!(tracking(1.0, 4.0, 0.5, 0.5), 1.0);
        assert!(tracking(1.0, 4.0, 0.5, 0.3) < tracking(1.0, 4.0, 0.5, 0.4));
        assert!((tracking(2.0, 1.0, 1.0, 0.0) - 2.0 * (-1.0f64).exp()).abs() < 1e-12);
    }

    #[test]
    fn a_swinging_foot_that_pushes_scores_lower() {
        // Phase 0.2: left foot (offset 0) swings, right (offset 0.5) stands.
        let mut f = Fixture::new();
        let clean = terms(&f).values[idx("periodic_swing_force")];
        f.force[0] = 1.0; // the swinging left foot now carries body weight
        let pushing = terms(&f).values[idx("periodic_swing_force")];
        assert!(pushing < 0.5 * clean, "{pushing} vs {clean}");
    }

    #[test]
    fn a_standing_foot_that_slides_scores_lower() {
        let mut f = Fixture::new();
        let still = terms(&f).values[idx("periodic_stance_speed")];
        f.speed[1] = 0.5; // the standing right foot slides
        let sliding = terms(&f).values[idx("periodic_stance_speed")];
        assert!(sliding < 0.5 * still, "{sliding} vs {still}");
        // The swinging foot's speed does not matter to the stance term.
        let mut g = Fixture::new();
        g.speed[0] = 2.0;
        assert!((terms(&g).values[idx("periodic_stance_speed")] - still).abs() < 1e-6);
    }

    #[test]
    fn regularisers_prefer_calm_states() {
        let f = Fixture::new();
        let base = terms(&f);
        let mut g = Fixture::new();
        g.action = vec![0.5; 4];
        assert!(terms(&g).values[idx("action_rate")] < base.values[idx("action_rate")]);
        let mut h = Fixture::new();
        h.q = vec![0.0, 0.0, 0.8, 0.0]; // an arm joint away from its default
        assert!(terms(&h).values[idx("arm_dof")] < base.values[idx("arm_dof")]);
        h.q = vec![1.5, 0.0, 0.0, 0.0]; // past the soft limit
        assert!(terms(&h).values[idx("dof_limits")] < 0.0);
        assert_eq!(base.values[idx("dof_limits")], 0.0);
    }

    /// Each regulariser scores a calm state above a restless one (exp terms are bounded by their
    /// weight; linear penalties are ≤ 0 and zero when calm).
    #[test]
    fn every_regulariser_prefers_the_calm_state() {
        type Mutate = fn(&mut RewardState<'_>);
        let restless: [(&str, Mutate); 10] = [
            ("dof_vel", |s| s.qd = &[3.0, 0.0, 0.0, 0.0]),
            ("dof_acc", |s| s.qd = &[1.0, 0.0, 0.0, 0.0]),
            ("orientation", |s| s.roll_pitch = [0.2, -0.1]),
            ("torso_yaw", |s| s.torso_yaw = -0.3),
            ("torques", |s| s.torques = &[50.0, 20.0, 0.0, 0.0]),
            ("lin_vel_z", |s| s.lin_vel_z = 0.5),
            ("ang_vel_xy", |s| s.ang_vel_xy = [1.0, 0.5]),
            ("base_height", |s| s.base_height = 0.7),
            ("collision", |s| s.collisions = 2),
            ("tracking_yaw", |s| s.velocity[2] = 0.8),
        ];
        let cfg = RewardConfig::default();
        let vm = VonMisesCdf::new(50.0);
        let f = Fixture::new();
        let calm = compute(&cfg, &vm, &f.state());
        for (name, mutate) in restless {
            let mut s = f.state();
            mutate(&mut s);
            let i = idx(name);
            let v = compute(&cfg, &vm, &s).values[i];
            assert!(
                v < calm.values[i],
                "{name}: restless {v} vs calm {}",
                calm.values[i]
            );
            // No other term moved, except dof_acc which also sees q̇.
            for (j, (a, b)) in compute(&cfg, &vm, &s)
                .values
                .iter()
                .zip(&calm.values)
                .enumerate()
            {
                if j != i
                    && !(name == "dof_vel" && TERM_NAMES[j] == "dof_acc")
                    && !(name == "dof_acc" && TERM_NAMES[j] == "dof_vel")
                {
                    assert_eq!(a, b, "{name} changed {}", TERM_NAMES[j]);
                }
            }
        }
        // Bounded terms never exceed their weight.
        assert!((calm.values[idx("orientation")] - cfg.orientation.weight).abs() < 1e-12);
        assert_eq!(calm.values[idx("collision")], 0.0);
    }

    #[test]
    fn contact_schedule_pays_for_lifting_the_swing_foot() {
        // Phase 0.2: left swings, right stands.
        let cfg = RewardConfig {
            contact_schedule: 1.0,
            ..RewardConfig::default()
        };
        let vm = VonMisesCdf::new(50.0);
        let mut f = Fixture::new();
        f.force = vec![0.0, 1.0];
        let walking = compute(&cfg, &vm, &f.state()).values[idx("contact_schedule")];
        f.force = vec![0.5, 0.5];
        let standing = compute(&cfg, &vm, &f.state()).values[idx("contact_schedule")];
        f.force = vec![1.0, 0.0];
        let wrong_foot = compute(&cfg, &vm, &f.state()).values[idx("contact_schedule")];
        assert!(walking > 0.99, "{walking}");
        assert!(standing.abs() < 1e-3, "{standing}");
        assert!(wrong_foot < -0.99, "{wrong_foot}");
        // Off by default: the shipped rewards are the paper's.
        assert_eq!(terms(&f).values[idx("contact_schedule")], 0.0);
    }

    #[test]
    fn feet_edge_penalises_a_loaded_foot_on_a_rim_only() {
        let cfg = RewardConfig {
            feet_edge: term(-1.0, 0.0),
            feet_edge_height: 0.05,
            ..Default::default()
        };
        let vm = VonMisesCdf::new(50.0);
        let mut f = Fixture::new();
        f.force = vec![1.0, 0.0];
        let edge = |f: &Fixture| compute(&cfg, &vm, &f.state()).values[idx("feet_edge")];
        // Both feet on even ground.
        f.terrain_range = vec![0.01, 0.01];
        assert_eq!(edge(&f), 0.0);
        // The loaded foot half over a ditch: one foot on an edge.
        f.terrain_range = vec![0.30, 0.01];
        assert_eq!(edge(&f), -1.0);
        // Over the edge but in the air: nothing.
        f.terrain_range = vec![0.01, 0.30];
        assert_eq!(edge(&f), 0.0);
        // Off by default.
        f.terrain_range = vec![0.30, 0.30];
        assert_eq!(terms(&f).values[idx("feet_edge")], 0.0);
    }

    #[test]
    fn swing_clearance_asks_the_swinging_foot_to_lift() {
        let cfg = RewardConfig {
            swing_clearance: term(-10.0, 0.0),
            swing_clearance_height: 0.1,
            ..RewardConfig::default()
        };
        let vm = VonMisesCdf::new(50.0);
        // Phase 0.2 of ρ = 0.4: the left foot is at mid-swing (target 0.1 m), the right stands.
        let mut f = Fixture::new();
        f.clearance = vec![0.02, 0.0];
        let low = compute(&cfg, &vm, &f.state()).values[idx("swing_clearance")];
        assert!((low + 10.0 * 0.08).abs() < 1e-12, "{low}");
        // A foot at or above the profile, and a standing foot on the ground, cost nothing.
        f.clearance = vec![0.15, 0.0];
        assert_eq!(
            compute(&cfg, &vm, &f.state()).values[idx("swing_clearance")],
            0.0
        );
        // A quarter into the swing the profile is at sin(π/4) of its peak.
        f.gait.phase = 0.1;
        f.clearance = vec![0.0, 0.0];
        let early = swing_clearance_deficit(&cfg, &f.state());
        assert!(
            (early - 0.1 * std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12,
            "{early}"
        );
        // Off by default.
        assert_eq!(terms(&f).values[idx("swing_clearance")], 0.0);
    }

    #[test]
    fn swing_reference_folds_the_swinging_leg_only() {
        let cfg = RewardConfig {
            swing_reference: term(1.0, 2.0),
            swing_reference_amplitude: 0.2,
            ..RewardConfig::default()
        };
        // Phase 0.2 of ρ = 0.4: the left leg is at mid-swing, sin = 1.
        let mut f = Fixture::new();
        f.q = vec![-0.2, 0.4, 0.0, 0.0];
        let s = f.state();
        assert!(swing_reference_error(&cfg, &s) < 1e-12);
        let on_target = compute(&cfg, &VonMisesCdf::new(50.0), &s).values[idx("swing_reference")];
        assert!((on_target - 1.0).abs() < 1e-12);
        // Standing straight misses the fold by ‖(0.2, 0.4)‖.
        let g = Fixture::new();
        let err = swing_reference_error(&cfg, &g.state());
        assert!((err - 0.2f64.hypot(0.4)).abs() < 1e-12, "{err}");
        // Half a cycle later the left leg stands: the reference is the default pose.
        let mut h = Fixture::new();
        h.gait.phase = 0.7;
        assert!(swing_reference_error(&cfg, &h.state()) < 1e-12);
        // With a stride, the hip of a leg at mid-swing is at its neutral point (−cos = 0), at
        // the end of the swing forward (negative here) by S · vx, and back there at the end of
        // the stance.
        let striding = RewardConfig {
            swing_reference_stride: 0.3,
            ..cfg.clone()
        };
        assert!(swing_reference_error(&striding, &f.state()) < 1e-12);
        let mut e = Fixture::new();
        e.gait.phase = 0.4 - 1e-9; // end of the left swing; the command is vx = 0.5
        e.q = vec![-0.3 * 0.5, 0.0, 0.0, 0.0];
        assert!(swing_reference_error(&striding, &e.state()) < 1e-6);
        e.gait.phase = 1.0 - 1e-9; // end of the left stance: the foot is back behind
        e.q = vec![0.3 * 0.5, 0.0, 0.0, 0.0];
        assert!(swing_reference_error(&striding, &e.state()) < 1e-6);
    }

    #[test]
    fn limit_violation_counts_both_sides() {
        let v = limit_violation(&[1.2, -1.5, 0.0], &[[-1.0, 1.0]; 3]);
        assert!((v - 0.7).abs() < 1e-12);
    }

    #[test]
    fn total_is_scaled_by_dt_and_clipped() {
        let mut t = RewardTerms::default();
        t.values[0] = 1.0;
        t.values[1] = -3.0;
        let cfg = RewardConfig::default();
        assert_eq!(t.total(&cfg, 0.02), 0.0);
        let cfg = RewardConfig {
            only_positive: false,
            ..cfg
        };
        assert!((t.total(&cfg, 0.02) + 0.04).abs() < 1e-12);
    }
}

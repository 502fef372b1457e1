//! The robustness suite's perturbations: one change to the robot or its world, held fixed
//! through an episode (`dppo eval --suite robustness`, `--perturb NAME=VALUE`).
//!
//! Each perturbation is expressed as settings of `[env.domain_rand]` and `[env.observations]`
//! with degenerate ranges, so the suite runs the very code that randomises training: a
//! friction row is a model variant whose friction is that value, a latency row the drives'
//! action buffer, a push row the push schedule. Every other randomisation stays at its nominal
//! value, and degenerate ranges draw nothing from an env's random stream, so a perturbed row
//! sees the same spawn points, headings and commands as the nominal one.

use crate::config::{EnvConfig, MAX_LATENCY_POLICY_STEPS, PushDirection};

/// Seconds into an episode at which a push row pushes.
pub const PUSH_AT_S: f64 = 5.0;

/// Seconds after the push in which a push row must not fall.
pub const PUSH_WINDOW_S: f64 = 5.0;

/// How far forward a payload row moves the base's centre of mass (m).
pub const PAYLOAD_COM_FORWARD_M: f64 = 0.05;

/// The kinds of perturbation: name, family (a column of `dppo compare`), the values allowed
/// and what the value means.
pub const KINDS: [Kind; 11] = [
    Kind::new(
        "nominal",
        "nominal",
        [0.0, 0.0],
        "no value: the evaluation's own world",
    ),
    Kind::new(
        "randomised",
        "randomised",
        [0.0, 0.0],
        "no value: the config's whole [env.domain_rand] as it trains, drawn per episode",
    ),
    Kind::new(
        "friction",
        "friction",
        [0.05, 3.0],
        "ground friction coefficient (nominal 1)",
    ),
    Kind::new(
        "payload",
        "payload",
        [-10.0, 30.0],
        "kg added to the base, its centre of mass moved 5 cm forward",
    ),
    Kind::new(
        "com_x",
        "payload",
        [-0.2, 0.2],
        "base centre of mass moved forward (m)",
    ),
    Kind::new(
        "motor_strength",
        "motor",
        [0.1, 2.0],
        "scale of every PD torque",
    ),
    Kind::new(
        "pd_gains",
        "motor",
        [0.1, 3.0],
        "scale of the PD stiffness and damping",
    ),
    Kind::new(
        "latency_ms",
        "latency",
        [0.0, 80.0],
        "ms from the policy's action to the motors (whole physics steps, ≤ 4 policy steps)",
    ),
    Kind::new(
        "obs_noise",
        "noise",
        [0.0, 10.0],
        "proprioceptive noise as a multiple of legged_gym's levels",
    ),
    Kind::new(
        "push_forward",
        "push",
        [0.0, 5.0],
        "m/s along the heading, at 5 s",
    ),
    Kind::new(
        "push_sideways",
        "push",
        [0.0, 5.0],
        "m/s to the left, at 5 s",
    ),
];

/// One kind of perturbation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Kind {
    /// Its name in `--perturb NAME=VALUE` and in the JSON rows.
    pub name: &'static str,
    /// Its family: the column `dppo compare` groups it under.
    pub family: &'static str,
    /// The values it accepts (inclusive).
    pub range: [f64; 2],
    /// What its value is.
    pub meaning: &'static str,
}

impl Kind {
    const fn new(
        name: &'static str,
        family: &'static str,
        range: [f64; 2],
        meaning: &'static str,
    ) -> Self {
        Self {
            name,
            family,
            range,
            meaning,
        }
    }
}

/// One perturbation: a kind and its value (none for `nominal`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Perturbation {
    /// What is perturbed.
    pub kind: &'static Kind,
    /// By how much, in the kind's unit (`None` for `nominal`).
    pub value: Option<f64>,
}

impl Perturbation {
    /// The evaluation's own world.
    pub fn nominal() -> Self {
        Self {
            kind: &KINDS[0],
            value: None,
        }
    }

    /// Parses `NAME=VALUE` (or `nominal`); an unknown name or a value out of its range is an
    /// error that names it.
    pub fn parse(spec: &str) -> Result<Self, String> {
        let (name, value) = match spec.split_once('=') {
            Some((n, v)) => (n.trim(), Some(v.trim())),
            None => (spec.trim(), None),
        };
        let names = || KINDS.map(|k| k.name).join(", ");
        let kind = KINDS
            .iter()
            .find(|k| k.name == name)
            .ok_or_else(|| format!("unknown perturbation `{name}` (one of: {})", names()))?;
        if kind.range == [0.0, 0.0] {
            return match value {
                None => Ok(Self { kind, value: None }),
                Some(v) => Err(format!("perturbation `{name}` takes no value (got `{v}`)")),
            };
        }
        let Some(text) = value else {
            return Err(format!(
                "perturbation `{name}` needs a value: {name}=VALUE, {}",
                kind.meaning
            ));
        };
        let v: f64 = text
            .parse()
            .map_err(|_| format!("perturbation `{name}`: `{text}` is not a number"))?;
        let [lo, hi] = kind.range;
        if !(v.is_finite() && lo <= v && v <= hi) {
            return Err(format!(
                "perturbation `{name}={text}` is out of range: {} lies in [{lo}, {hi}]",
                kind.meaning
            ));
        }
        Ok(Self {
            kind,
            value: Some(v),
        })
    }

    /// The robustness suite: the nominal row, then ground friction 0.3 and 1.5; a 5 kg payload;
    /// motor strength 0.8; PD gains ±20 %; action latency 20 and 40 ms; proprioceptive noise
    /// at 1× and 2× legged_gym's levels; pushes of 0.5, 1.0 and 1.5 m/s forward and sideways.
    pub fn robustness_suite() -> Vec<Self> {
        let specs = [
            "nominal",
            "friction=0.3",
            "friction=1.5",
            "payload=5",
            "motor_strength=0.8",
            "pd_gains=0.8",
            "pd_gains=1.2",
            "latency_ms=20",
            "latency_ms=40",
            "obs_noise=1",
            "obs_noise=2",
            "push_forward=0.5",
            "push_forward=1.0",
            "push_forward=1.5",
            "push_sideways=0.5",
            "push_sideways=1.0",
            "push_sideways=1.5",
        ];
        specs
            .iter()
            .map(|s| Self::parse(s).expect("the suite's own perturbations parse"))
            .collect()
    }

    /// `NAME=VALUE`, or `nominal`.
    pub fn label(&self) -> String {
        match self.value {
            Some(v) => format!("{}={v}", self.kind.name),
            None => self.kind.name.to_string(),
        }
    }

    /// The row keeps the config's own randomisation (`randomised`): dynamics, pushes and
    /// latency drawn per episode from the evaluation's seed as training draws them, where
    /// every other row fixes them.
    pub fn keeps_randomisation(&self) -> bool {
        self.kind.name == "randomised"
    }

    /// When the episode is pushed (s), for a push row.
    pub fn push_time_s(&self) -> Option<f64> {
        self.kind.name.starts_with("push_").then_some(PUSH_AT_S)
    }

    /// Sets `cfg` (an evaluation's env config, randomisation off) to this perturbation: every
    /// randomisation fixed at its nominal value but this one. `nominal` leaves it as it is. An
    /// error names what cannot be applied to this env.
    pub fn apply(&self, cfg: &mut EnvConfig) -> Result<(), String> {
        let Some(v) = self.value else {
            return Ok(());
        };
        let dr = &mut cfg.domain_rand;
        dr.enabled = true;
        dr.friction = [1.0, 1.0];
        dr.added_mass = [0.0, 0.0];
        dr.com_offset = [[0.0, 0.0]; 3];
        dr.pd_gain_scale = [1.0, 1.0];
        dr.num_variants = 1;
        dr.motor_strength = [1.0, 1.0];
        dr.action_latency_steps = [0, 0];
        // The rest of the randomisation a training config may hold, nominal too: a row changes
        // one thing against `nominal`, where randomisation is off.
        dr.joint_friction_loss = [0.0, 0.0];
        dr.joint_damping = [0.0, 0.0];
        dr.armature_scale = [1.0, 1.0];
        dr.link_mass_scale = [1.0, 1.0];
        dr.encoder_offset = 0.0;
        dr.init_joint_noise = 0.0;
        // No push within an episode unless this is a push row.
        dr.push_interval_s = [1e6, 1e6];
        dr.push_vel_xy = 0.0;
        dr.push_direction = PushDirection::Random;
        dr.max_pushes = 1;
        match self.kind.name {
            "friction" => dr.friction = [v, v],
            "payload" => {
                dr.added_mass = [v, v];
                dr.com_offset[0] = [PAYLOAD_COM_FORWARD_M; 2];
            }
            "com_x" => dr.com_offset[0] = [v, v],
            "motor_strength" => dr.motor_strength = [v, v],
            "pd_gains" => dr.pd_gain_scale = [v, v],
            "latency_ms" => {
                let steps = v * 1e-3 / cfg.sim_dt;
                let whole = steps.round();
                if (steps - whole).abs() > 1e-6 {
                    return Err(format!(
                        "perturbation `latency_ms={v}` is not a whole number of physics steps \
                         ({} ms each)",
                        cfg.sim_dt * 1e3
                    ));
                }
                let most = MAX_LATENCY_POLICY_STEPS * cfg.decimation;
                if whole as usize > most {
                    return Err(format!(
                        "perturbation `latency_ms={v}` is longer than the action buffer \
                         ({MAX_LATENCY_POLICY_STEPS} policy steps, {} ms)",
                        most as f64 * cfg.sim_dt * 1e3
                    ));
                }
                dr.action_latency_steps = [whole as usize; 2];
            }
            "obs_noise" => cfg.observations.noise_level = v,
            "push_forward" | "push_sideways" => {
                dr.push_interval_s = [PUSH_AT_S, PUSH_AT_S];
                dr.push_vel_xy = v;
                dr.push_direction = if self.kind.name == "push_forward" {
                    PushDirection::Forward
                } else {
                    PushDirection::Sideways
                };
            }
            other => unreachable!("perturbation `{other}` has no setting"),
        }
        cfg.validate()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_values_out_of_range_are_refused_by_name() {
        let err = Perturbation::parse("gravity=2").unwrap_err();
        assert!(err.contains("unknown perturbation `gravity`"), "{err}");
        let err = Perturbation::parse("friction=-0.2").unwrap_err();
        assert!(
            err.contains("friction=-0.2") && err.contains("out of range"),
            "{err}"
        );
        let err = Perturbation::parse("friction=abc").unwrap_err();
        assert!(err.contains("not a number"), "{err}");
        let err = Perturbation::parse("payload").unwrap_err();
        assert!(err.contains("needs a value"), "{err}");
        let err = Perturbation::parse("latency_ms=200").unwrap_err();
        assert!(err.contains("out of range"), "{err}");
        assert!(Perturbation::parse("nominal=1").is_err());
        assert_eq!(
            Perturbation::parse("nominal").unwrap(),
            Perturbation::nominal()
        );
    }

    #[test]
    fn a_perturbation_sets_only_its_own_value() {
        let base = crate::eval::eval_env_config(&EnvConfig::default(), 4, 1.0);
        let mut cfg = base.clone();
        Perturbation::parse("friction=0.3")
            .unwrap()
            .apply(&mut cfg)
            .unwrap();
        let dr = &cfg.domain_rand;
        assert!(dr.enabled && dr.friction == [0.3, 0.3] && dr.added_mass == [0.0, 0.0]);
        assert_eq!(dr.action_latency_steps, [0, 0]);
        let mut cfg = base.clone();
        Perturbation::parse("latency_ms=40")
            .unwrap()
            .apply(&mut cfg)
            .unwrap();
        assert_eq!(cfg.domain_rand.action_latency_steps, [8, 8]);
        let mut cfg = base.clone();
        let err = Perturbation::parse("latency_ms=12")
            .unwrap()
            .apply(&mut cfg)
            .unwrap_err();
        assert!(err.contains("whole number of physics steps"), "{err}");
        let mut cfg = base.clone();
        Perturbation::parse("push_sideways=1.0")
            .unwrap()
            .apply(&mut cfg)
            .unwrap();
        assert_eq!(cfg.domain_rand.push_interval_s, [PUSH_AT_S; 2]);
        assert_eq!(cfg.domain_rand.push_direction, PushDirection::Sideways);
        let mut cfg = base.clone();
        Perturbation::nominal().apply(&mut cfg).unwrap();
        assert_eq!(cfg, base);
        // A training config's randomisation of the joints, links and encoders is not carried
        // into a row that is about something else.
        let mut robust = EnvConfig::default();
        let dr = &mut robust.domain_rand;
        dr.joint_friction_loss = [0.0, 1.0];
        dr.joint_damping = [0.0, 1.0];
        dr.armature_scale = [0.9, 1.1];
        dr.link_mass_scale = [0.9, 1.1];
        dr.encoder_offset = 0.02;
        dr.init_joint_noise = 0.05;
        let mut cfg = crate::eval::eval_env_config(&robust, 4, 1.0);
        Perturbation::parse("payload=5")
            .unwrap()
            .apply(&mut cfg)
            .unwrap();
        let dr = &cfg.domain_rand;
        assert_eq!(dr.added_mass, [5.0, 5.0]);
        assert_eq!(
            (dr.joint_friction_loss, dr.joint_damping),
            ([0.0, 0.0], [0.0, 0.0])
        );
        assert_eq!(
            (dr.armature_scale, dr.link_mass_scale),
            ([1.0, 1.0], [1.0, 1.0])
        );
        assert_eq!((dr.encoder_offset, dr.init_joint_noise), (0.0, 0.0));
    }

    #[test]
    fn the_robustness_suite_has_every_row_of_its_definition() {
        let suite = Perturbation::robustness_suite();
        assert_eq!(suite.len(), 17);
        assert_eq!(suite[0], Perturbation::nominal());
        let pushes = suite.iter().filter(|p| p.push_time_s().is_some()).count();
        assert_eq!(pushes, 6);
    }
}

//! The robot config: how an MJCF is mapped onto the env (joint order, base, feet, pose, gains).
//!
//! Kept apart from the MJCF so that any floating-base legged robot — ours or one from MuJoCo
//! Menagerie — can be trained by writing a TOML file, with no code change.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, one_line};

/// The default robot's MJCF, embedded in the binary.
pub const DEFAULT_MJCF: &str = include_str!("../../assets/tienkung18/tienkung18.xml");
/// The default robot's config, embedded in the binary.
pub const DEFAULT_ROBOT_TOML: &str = include_str!("../../assets/tienkung18/tienkung18.toml");

/// One actuated joint, in policy order.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct JointConfig {
    /// Joint name in the MJCF (a hinge or slide joint).
    pub name: String,
    /// Standing-pose angle (rad); the action is an offset from it.
    pub default: f64,
    /// Proportional gain (N·m/rad).
    pub kp: f64,
    /// Derivative gain (N·m·s/rad).
    pub kd: f64,
    /// Effort limit (N·m). When absent it is read from the MJCF (actuator `forcerange`, joint
    /// `actuatorfrcrange`, or a motor's `ctrlrange` × gear).
    #[serde(default)]
    pub torque_limit: Option<f64>,
}

/// One foot: the body and the geoms that touch the ground.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct FootConfig {
    /// Foot body name.
    pub body: String,
    /// Contact geoms of the foot (all of them belong to `body`). When absent, every geom of
    /// `body` that collides with the terrain (by contype / conaffinity) is one.
    #[serde(default)]
    pub geoms: Vec<String>,
}

/// One joint of the swing reference: while foot `foot` swings, its target is
/// `default + scale · A · sin(π · leg phase / ρ)`, with the amplitude `A` from the reward config.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SwingReferenceJoint {
    /// Joint name; it must be in `joints`.
    pub joint: String,
    /// Index of the foot (in `feet`) whose swing moves this joint.
    pub foot: usize,
    /// Share of the amplitude, with the sign that folds the leg (knee ≈ 2, hip and ankle ≈ −1).
    pub scale: f64,
    /// Share of the stride angle, with the sign that swings the foot forward (hip pitch ≈ ±1,
    /// 0 for joints that do not swing the leg); see `rewards.swing_reference_stride`.
    #[serde(default)]
    pub stride: f64,
}

/// Gap between the lowest foot point and the terrain when a robot is placed from forward
/// kinematics at reset (m): it lands within a few physics steps, without starting in contact.
pub const FOOT_CLEARANCE: f64 = 0.015;

/// Everything the env needs to know about a robot beyond its MJCF.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// Path of the MJCF, relative to the TOML file's folder (or absolute).
    pub mjcf: String,
    /// The floating base body (it must carry a free joint).
    pub base_body: String,
    /// Feet, left first then right (the gait's leg order).
    pub feet: Vec<FootConfig>,
    /// Bodies whose contact with the terrain ends the episode.
    #[serde(default)]
    pub termination_contacts: Vec<String>,
    /// Bodies whose contact with the terrain is penalised.
    #[serde(default)]
    pub penalised_contacts: Vec<String>,
    /// Base height above the terrain at reset (m). When absent, every reset places the robot
    /// from forward kinematics of its (randomised) initial pose so that its lowest foot point is
    /// [`FOOT_CLEARANCE`] above the terrain under it.
    #[serde(default)]
    pub base_init_height: Option<f64>,
    /// `q_target = q_default + action_scale · action`.
    pub action_scale: f64,
    /// Arm joints (for the arm DoF penalty); each must be in `joints`.
    #[serde(default)]
    pub arm_joints: Vec<String>,
    /// Torso yaw joint, if the robot has one (for the torso-yaw penalty).
    #[serde(default)]
    pub torso_yaw_joint: Option<String>,
    /// How a swinging leg folds: the joints that lift the foot, with their share of the
    /// reference amplitude (the `swing_reference` reward's target pose). Empty: no reference.
    #[serde(default)]
    pub swing_reference: Vec<SwingReferenceJoint>,
    /// Gains that hold joints outside `joints` at their MJCF reference pose.
    #[serde(default = "default_hold_kp")]
    pub hold_kp: f64,
    /// Damping for the held joints.
    #[serde(default = "default_hold_kd")]
    pub hold_kd: f64,
    /// The actuated joints, in policy order.
    pub joints: Vec<JointConfig>,
}

fn default_hold_kp() -> f64 {
    100.0
}
fn default_hold_kd() -> f64 {
    5.0
}

/// Where the MJCF of a robot config comes from.
#[derive(Clone, Debug)]
pub enum MjcfSource {
    /// The embedded default robot.
    Embedded(&'static str),
    /// A file on disk (meshes resolve relative to it).
    File(PathBuf),
}

/// A robot config together with its MJCF.
#[derive(Clone, Debug)]
pub struct RobotDescription {
    /// The parsed config.
    pub config: RobotConfig,
    /// Its MJCF.
    pub mjcf: MjcfSource,
}

impl RobotDescription {
    /// The embedded default humanoid (18 joints, modelled on the Tien Kung 2 Lite).
    pub fn default_humanoid() -> Self {
        let config = RobotConfig::from_toml_str(DEFAULT_ROBOT_TOML, "embedded robot config")
            .expect("the embedded robot config is valid");
        Self {
            config,
            mjcf: MjcfSource::Embedded(DEFAULT_MJCF),
        }
    }

    /// Reads a robot TOML; its `mjcf` path is resolved from the TOML's folder.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::Io {
            path: path.to_path_buf(),
            source: e,
        })?;
        let config = RobotConfig::from_toml_str(&text, &path.display().to_string())?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let mjcf = dir.join(&config.mjcf);
        if !mjcf.is_file() {
            return Err(Error::Robot(format!(
                "{}: mjcf file {} not found",
                path.display(),
                mjcf.display()
            )));
        }
        Ok(Self {
            config,
            mjcf: MjcfSource::File(mjcf),
        })
    }
}

impl RobotConfig {
    /// Parses and checks a robot TOML; `origin` names it in error messages.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self> {
        let config: RobotConfig = toml::from_str(text)
            .map_err(|e| Error::Config(format!("{origin}: {}", one_line(&e.to_string()))))?;
        config
            .validate()
            .map_err(|e| Error::Robot(format!("{origin}: {e}")))?;
        Ok(config)
    }

    /// Checks what can be checked without the MJCF.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.joints.is_empty() {
            return Err("`joints` is empty".into());
        }
        if self.feet.is_empty() {
            return Err("`feet` is empty".into());
        }
        for (i, j) in self.joints.iter().enumerate() {
            if self.joints[..i].iter().any(|k| k.name == j.name) {
                return Err(format!("joint `{}` is listed twice", j.name));
            }
            if !(j.kp >= 0.0 && j.kd >= 0.0 && j.kp.is_finite() && j.kd.is_finite()) {
                return Err(format!(
                    "joint `{}`: kp and kd must be finite and ≥ 0",
                    j.name
                ));
            }
            if let Some(t) = j.torque_limit
                && !(t > 0.0 && t.is_finite())
            {
                return Err(format!("joint `{}`: torque_limit must be > 0", j.name));
            }
        }
        for r in &self.swing_reference {
            if !self.joints.iter().any(|j| j.name == r.joint) {
                return Err(format!(
                    "swing_reference joint `{}` is not in `joints`",
                    r.joint
                ));
            }
            if r.foot >= self.feet.len() {
                return Err(format!(
                    "swing_reference joint `{}`: foot {} does not exist ({} feet)",
                    r.joint,
                    r.foot,
                    self.feet.len()
                ));
            }
            if !(r.scale.is_finite() && r.stride.is_finite()) {
                return Err(format!(
                    "swing_reference joint `{}`: scale must be finite",
                    r.joint
                ));
            }
        }
        for a in &self.arm_joints {
            if !self.joints.iter().any(|j| &j.name == a) {
                return Err(format!("arm joint `{a}` is not in `joints`"));
            }
        }
        if !(self.action_scale > 0.0 && self.base_init_height.is_none_or(|h| h > 0.0)) {
            return Err("action_scale and base_init_height must be > 0".into());
        }
        Ok(())
    }

    /// Index of a joint in policy order.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_robot_parses() {
        let r = RobotDescription::default_humanoid();
        assert_eq!(r.config.joints.len(), 18);
        assert_eq!(r.config.feet.len(), 2);
        assert_eq!(r.config.arm_joints.len(), 6);
    }

    #[test]
    fn unknown_key_is_named() {
        let text = DEFAULT_ROBOT_TOML.replace("action_scale", "action_scal");
        let err = RobotConfig::from_toml_str(&text, "x.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("action_scal"), "{err}");
        assert!(!err.contains('\n'), "{err}");
    }

    #[test]
    fn duplicate_joint_is_rejected() {
        let text = DEFAULT_ROBOT_TOML.replace("\"hip_roll_r_joint\"", "\"hip_roll_l_joint\"");
        let err = RobotConfig::from_toml_str(&text, "x.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("listed twice"), "{err}");
    }
}

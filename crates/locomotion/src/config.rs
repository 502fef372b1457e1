//! The env's config: every number of the MDP, with legged_gym's (and the paper's) defaults.
//!
//! All structs deny unknown keys, so a typo in a TOML file is an error that names the key.

pub use dppo_obs::ObservationConfig;
use dppo_perception::{DepthCameraConfig, ElevationMapConfig, ScanGridConfig, ScanNoiseConfig};
use serde::{Deserialize, Serialize};

/// A closed interval `[lo, hi]` to draw from uniformly.
pub type Range = [f64; 2];

/// Everything about the locomotion env except the robot and the terrain.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// Envs stepped together.
    pub num_envs: usize,
    /// Physics time step (s).
    pub sim_dt: f64,
    /// Physics steps per policy step (policy period = `sim_dt · decimation`).
    pub decimation: usize,
    /// Episode time limit (s); reaching it is a time-out, not a failure.
    pub episode_length_s: f64,
    /// Arena memory per env's `MjData` (bytes, MuJoCo's `<size memory>`). Absent: sized from the
    /// model for its worst case, every geom that collides with the terrain at MuJoCo's limit of
    /// contacts per geom pair (a few MB; pages never written stay virtual).
    pub mujoco_memory_bytes: Option<usize>,
    /// When every terrain height is the same (`terrain.types = ["flat"]`), collide with a MuJoCo
    /// plane at that height instead of the heightfield: the same ground, about 1.5× cheaper
    /// physics per step for a standing or walking robot (docs/BENCHMARKS.md). Terrains with any
    /// relief always use the heightfield.
    pub plane_when_flat: bool,
    /// Actions are clipped to ±this before scaling (legged_gym's `clip_actions`).
    pub action_clip: f64,
    /// Velocity commands.
    pub commands: CommandConfig,
    /// Periodic gait.
    pub gait: GaitConfig,
    /// Reward terms.
    pub rewards: RewardConfig,
    /// When an episode fails.
    pub termination: TerminationConfig,
    /// Domain randomisation.
    pub domain_rand: DomainRandConfig,
    /// Observation scales, clipping and noise.
    pub observations: ObservationConfig,
    /// Scan-dot layout.
    pub scan: ScanGridConfig,
    /// How the student's `scan` differs from `scan_clean`.
    pub scan_noise: ScanNoiseConfig,
    /// Where the student's `scan` comes from: the noise model, or an elevation map fused from
    /// the simulated depth camera as on the robot.
    pub perception: PerceptionConfig,
}

/// The source of the student's `scan` observation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ScanSource {
    /// `scan_clean` through the noise model of `env.scan_noise` (cheap: training).
    #[default]
    NoiseModel,
    /// Sampled from a robot-centred elevation map that every env fuses from its own depth
    /// camera (rays in the scene, range noise, dropout, self-occlusion removed by forward
    /// kinematics): what the robot's perception stack gives. About 1.6 ms per frame per env.
    ElevationMap,
}

/// The perception stack behind the student's `scan`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PerceptionConfig {
    /// Noise model or elevation map.
    pub source: ScanSource,
    /// The depth camera (with `source = "elevation-map"`).
    pub camera: DepthCameraConfig,
    /// The elevation map (with `source = "elevation-map"`).
    pub map: ElevationMapConfig,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            num_envs: 1024,
            sim_dt: 0.005,
            decimation: 4,
            episode_length_s: 20.0,
            mujoco_memory_bytes: None,
            plane_when_flat: false,
            action_clip: 100.0,
            commands: CommandConfig::default(),
            gait: GaitConfig::default(),
            rewards: RewardConfig::default(),
            termination: TerminationConfig::default(),
            domain_rand: DomainRandConfig::default(),
            observations: ObservationConfig::default(),
            scan: ScanGridConfig::default(),
            // A dropped dot reads as ground at the feet (the nominal base height), as the
            // elevation map fills a cell it does not know.
            scan_noise: ScanNoiseConfig {
                dropout_value: RewardConfig::default().base_height_target,
                ..ScanNoiseConfig::default()
            },
            perception: PerceptionConfig::default(),
        }
    }
}

impl EnvConfig {
    /// Policy period (s).
    pub fn step_dt(&self) -> f64 {
        self.sim_dt * self.decimation as f64
    }

    /// Env steps per episode.
    pub fn max_episode_steps(&self) -> usize {
        (self.episode_length_s / self.step_dt()).round() as usize
    }

    /// Checks values that parse but make no sense; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("env.sim_dt", self.sim_dt),
            ("env.episode_length_s", self.episode_length_s),
            (
                "env.commands.resample_time_s",
                self.commands.resample_time_s,
            ),
            ("env.gait.kappa", self.gait.kappa),
            ("env.scan.spacing", self.scan.spacing),
            ("env.action_clip", self.action_clip),
        ];
        for (name, v) in positive {
            if !(v > 0.0 && v.is_finite()) {
                return Err(format!("{name} must be > 0 (got {v})"));
            }
        }
        if self.num_envs == 0 {
            return Err("env.num_envs must be ≥ 1".into());
        }
        let gain = self.commands.heading_gain;
        if !(gain >= 0.0 && gain.is_finite()) {
            return Err(format!(
                "env.commands.heading_gain must be ≥ 0 (got {gain})"
            ));
        }
        if self.decimation == 0 {
            return Err("env.decimation must be ≥ 1".into());
        }
        if self.mujoco_memory_bytes.is_some_and(|b| b < 64 * 1024) {
            return Err("env.mujoco_memory_bytes must be ≥ 65536".into());
        }
        let ranges = [
            ("env.commands.lin_vel_x", self.commands.lin_vel_x),
            ("env.commands.lin_vel_y", self.commands.lin_vel_y),
            ("env.commands.ang_vel_yaw", self.commands.ang_vel_yaw),
            ("env.gait.cycle_time", self.gait.cycle_time),
            ("env.gait.swing_ratio", self.gait.swing_ratio),
            ("env.domain_rand.friction", self.domain_rand.friction),
            ("env.domain_rand.added_mass", self.domain_rand.added_mass),
            (
                "env.domain_rand.motor_strength",
                self.domain_rand.motor_strength,
            ),
            (
                "env.domain_rand.push_interval_s",
                self.domain_rand.push_interval_s,
            ),
            (
                "env.domain_rand.com_offset[0]",
                self.domain_rand.com_offset[0],
            ),
            (
                "env.domain_rand.com_offset[1]",
                self.domain_rand.com_offset[1],
            ),
            (
                "env.domain_rand.com_offset[2]",
                self.domain_rand.com_offset[2],
            ),
            (
                "env.domain_rand.pd_gain_scale",
                self.domain_rand.pd_gain_scale,
            ),
        ];
        for (name, [lo, hi]) in ranges {
            if !(lo <= hi && lo.is_finite() && hi.is_finite()) {
                return Err(format!(
                    "{name} must be [lo, hi] with lo ≤ hi (got [{lo}, {hi}])"
                ));
            }
        }
        let [lo, hi] = self.gait.swing_ratio;
        if !(lo > 0.0 && hi < 1.0) {
            return Err("env.gait.swing_ratio must lie in (0, 1)".into());
        }
        if self.gait.cycle_time[0] <= 0.0 {
            return Err("env.gait.cycle_time must be > 0".into());
        }
        if let Some([lo, hi]) = self.gait.phase_rate_action
            && !(lo > 0.0 && lo <= 1.0 && 1.0 <= hi && hi.is_finite())
        {
            return Err(format!(
                "env.gait.phase_rate_action must be [lo, hi] with 0 < lo ≤ 1 ≤ hi (got [{lo}, {hi}])"
            ));
        }
        let t = &self.termination;
        if !(t.stall_seconds >= 0.0 && t.stall_seconds.is_finite()) {
            return Err(format!(
                "env.termination.stall_seconds must be ≥ 0 (0 turns it off; got {})",
                t.stall_seconds
            ));
        }
        if !(0.0..=1.0).contains(&t.stall_fraction) {
            return Err(format!(
                "env.termination.stall_fraction must lie in [0, 1] (got {})",
                t.stall_fraction
            ));
        }
        if self.gait.phase_rate_per_swing && self.gait.phase_rate_action.is_none() {
            return Err("env.gait.phase_rate_per_swing needs env.gait.phase_rate_action".into());
        }
        let dr = &self.domain_rand;
        for (name, lo) in [
            ("env.domain_rand.friction", dr.friction[0]),
            ("env.domain_rand.motor_strength", dr.motor_strength[0]),
            (
                "env.domain_rand.joint_friction_loss",
                dr.joint_friction_loss[0],
            ),
            ("env.domain_rand.joint_damping", dr.joint_damping[0]),
            ("env.domain_rand.armature_scale", dr.armature_scale[0]),
            ("env.domain_rand.encoder_offset", dr.encoder_offset),
            ("env.domain_rand.init_joint_noise", dr.init_joint_noise),
        ] {
            if lo < 0.0 {
                return Err(format!("{name} must be ≥ 0 (got a lower end of {lo})"));
            }
        }
        for (name, lo) in [
            ("env.domain_rand.pd_gain_scale", dr.pd_gain_scale[0]),
            ("env.domain_rand.link_mass_scale", dr.link_mass_scale[0]),
        ] {
            if lo <= 0.0 {
                return Err(format!("{name} must be > 0 (got a lower end of {lo})"));
            }
        }
        for (name, v) in [
            ("env.domain_rand.encoder_offset", dr.encoder_offset),
            ("env.domain_rand.init_joint_noise", dr.init_joint_noise),
        ] {
            if !v.is_finite() {
                return Err(format!("{name} must be finite (got {v})"));
            }
        }
        if !(dr.push_vel_xy >= 0.0 && dr.push_vel_xy.is_finite()) {
            return Err(format!(
                "env.domain_rand.push_vel_xy must be ≥ 0 (got {})",
                dr.push_vel_xy
            ));
        }
        let [lo, hi] = dr.action_latency_steps;
        let most = MAX_LATENCY_POLICY_STEPS * self.decimation;
        if lo > hi || hi > most {
            return Err(format!(
                "env.domain_rand.action_latency_steps must be [lo, hi] with lo ≤ hi ≤ {most} \
                 physics steps ({MAX_LATENCY_POLICY_STEPS} policy steps, the action buffer; got [{lo}, {hi}])"
            ));
        }
        if self.domain_rand.num_variants == 0 {
            return Err("env.domain_rand.num_variants must be ≥ 1".into());
        }
        if self.domain_rand.push_interval_s[0] <= 0.0 {
            return Err("env.domain_rand.push_interval_s must be > 0".into());
        }
        if self.scan.num_x == 0 || self.scan.num_y == 0 {
            return Err("env.scan.num_x and num_y must be ≥ 1".into());
        }
        if self.perception.source == ScanSource::ElevationMap {
            let named = |e: String| format!("env.perception: {e}");
            self.perception.camera.validate().map_err(named)?;
            self.perception.map.validate().map_err(named)?;
        }
        Ok(())
    }
}

/// Velocity commands `(vx, vy, ωz)` in the base's yaw frame, resampled during episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CommandConfig {
    /// Seconds between resamples.
    pub resample_time_s: f64,
    /// Forward velocity range (m/s).
    pub lin_vel_x: Range,
    /// Lateral velocity range (m/s).
    pub lin_vel_y: Range,
    /// Yaw rate range (rad/s).
    pub ang_vel_yaw: Range,
    /// Fraction of draws that command standing still.
    pub standing_fraction: f64,
    /// Commands with a planar speed below this are zeroed (legged_gym: 0.2 m/s).
    pub deadband: f64,
    /// Commands hold a heading instead of a yaw rate (legged_gym's `heading_command`, its
    /// rough-terrain default): each draw picks a heading in [−π, π) (a standing command holds
    /// the current one), and every step the yaw-rate command is `heading_gain` × the heading
    /// error, clipped to `ang_vel_yaw`; the policy reads the yaw rate as without. A pinned
    /// command (evaluation, play) with no yaw rate holds the spawn heading: the robot is
    /// steered straight, as an operator steers it.
    pub heading: bool,
    /// Yaw rate (rad/s) commanded per radian of heading error (legged_gym: 0.5).
    pub heading_gain: f64,
}

impl Default for CommandConfig {
    fn default() -> Self {
        Self {
            resample_time_s: 10.0,
            lin_vel_x: [-0.6, 1.0],
            lin_vel_y: [-0.5, 0.5],
            ang_vel_yaw: [-1.0, 1.0],
            standing_fraction: 0.1,
            deadband: 0.2,
            heading: false,
            heading_gain: 0.5,
        }
    }
}

/// The periodic gait; cycle time and swing ratio are drawn per episode and observed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GaitConfig {
    /// Cycle time range (s).
    pub cycle_time: Range,
    /// Swing-ratio range ρ.
    pub swing_ratio: Range,
    /// Phase offset of each leg (cycles), in foot order.
    pub leg_offsets: Vec<f64>,
    /// Von Mises concentration of the phase boundaries.
    pub kappa: f64,
    /// Absent (the paper's set-up): the clock runs at the drawn cycle time. `[lo, hi]`: the
    /// policy has one action more, after the joints' — the *phase rate* `a`, and the clock runs
    /// at `clamp(1 + a, lo, hi)` times its nominal rate, so that the step length can change at a
    /// fixed command (a long step over a ditch at a slow command). The `cycle time`
    /// observation then reads the cycle time at that rate.
    pub phase_rate_action: Option<Range>,
    /// With `phase_rate_action`: false, the rate follows the action at every env step; true,
    /// it is taken at the first env step after a leg begins its swing and held until the next
    /// one does, so that one action sets one step's length. Exploration noise on a per-step
    /// rate averages out over a step (σ = 0.3 moves the end of a 0.4 s half-cycle by ~3 % of
    /// a cycle); held, it moves it by ~15 %.
    pub phase_rate_per_swing: bool,
}

impl Default for GaitConfig {
    fn default() -> Self {
        Self {
            cycle_time: [0.7, 0.9],
            swing_ratio: [0.35, 0.45],
            leg_offsets: vec![0.0, 0.5],
            kappa: 50.0,
            phase_rate_action: None,
            phase_rate_per_swing: false,
        }
    }
}

/// One regularisation term: `weight · exp(−k · x)` when `k > 0` (bounded, the paper's form),
/// or `weight · x` when `k = 0` (a plain penalty; give it a negative weight).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Term {
    /// Weight (per second of simulated time; multiplied by the policy period).
    pub weight: f64,
    /// Exponential rate; 0 selects the linear penalty.
    #[serde(default)]
    pub k: f64,
}

pub(crate) const fn term(weight: f64, k: f64) -> Term {
    Term { weight, k }
}

/// What the `base_height` reward measures the base's height above.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BaseHeightReference {
    /// The terrain straight under the base (legged_gym reads the terrain under the robot too).
    /// Over a 0.6 m deep ditch this reads the depth as height: −3.6 per second at the default
    /// weight, more than every positive term together, so a robot is paid nothing while its
    /// base is over a ditch — which teaches it to hurry across
    /// (docs/history/TRAINING-stages.md, stage 1q).
    #[default]
    Terrain,
    /// The soles of the feet on the ground (their mean lowest point; the lowest foot when none
    /// is loaded), as humanoid-gym measures from the stance feet: a ditch or a rim under the
    /// base does not move it. Measured against `Terrain` from the same checkpoint, the gap
    /// row fell (docs/history/TRAINING-stages.md, stage 1q).
    Feet,
}

/// Which base velocity the command-tracking terms compare with the command.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TrackingVelocity {
    /// The velocity at this step (the paper's `v_t`). With `exp(−ω |e|)` the term is sharp at
    /// zero error, so the velocity's swing within a stride costs reward at every step: a long,
    /// slow step swings it more than short quick ones (docs/history/TRAINING-stages.md, stage 1x).
    #[default]
    Instant,
    /// The mean over the last gait cycle (the `proprio` observation's average velocity): the
    /// command is tracked cycle by cycle, and how the velocity swings inside a cycle is free.
    CycleMean,
}

/// Reward weights and shapes. Each term's docs say what its `x` is.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// Command tracking weights λ for x, y, yaw: `Σ λ_i exp(−ω_i |v_des,i − v_i|)`.
    pub tracking_weights: [f64; 3],
    /// Command tracking sharpness ω for x, y, yaw.
    pub tracking_sharpness: [f64; 3],
    /// Which base velocity the tracking terms read.
    pub tracking_velocity: TrackingVelocity,
    /// Periodic reward weight of the swing term `E[I_swing] · exp(−λ₁ F²)`.
    pub swing_force_weight: f64,
    /// λ₁; F is the foot's contact force in units of body weight.
    pub swing_force_lambda: f64,
    /// Periodic reward weight of the stance term `E[I_stance] · exp(−λ₂ v²)`.
    pub stance_speed_weight: f64,
    /// λ₂; v is the foot's speed (m/s).
    pub stance_speed_lambda: f64,
    /// x = ‖a_t − a_{t−1}‖₂.
    pub action_rate: Term,
    /// x = Σ over joints of how far q is outside the soft limits (rad).
    pub dof_limits: Term,
    /// Soft limits are this fraction of the joint range, around its middle.
    pub soft_dof_limit: f64,
    /// x = ‖q̇‖².
    pub dof_vel: Term,
    /// x = ‖q̈‖² (finite difference over the policy period).
    pub dof_acc: Term,
    /// x = ‖q_arm − q_arm,default‖₁.
    pub arm_dof: Term,
    /// x = roll² + pitch² of the base.
    pub orientation: Term,
    /// x = |torso yaw|: the torso-yaw joint if the robot has one, else the base's yaw relative
    /// to the mean heading of the feet.
    pub torso_yaw: Term,
    /// x = ‖τ‖₂ (N·m).
    pub torques: Term,
    /// x = v_z² of the base.
    pub lin_vel_z: Term,
    /// x = ω_x² + ω_y² of the base.
    pub ang_vel_xy: Term,
    /// x = (base height − `base_height_target`)², the height measured as
    /// `base_height_reference` says.
    pub base_height: Term,
    /// Target for `base_height` (m).
    pub base_height_target: f64,
    /// What the `base_height` term measures the base's height above.
    pub base_height_reference: BaseHeightReference,
    /// x = number of penalised bodies touching the terrain.
    pub collision: Term,
    /// Weight of the contact-schedule term (in `[−1, 1]`: feet on the ground when the gait
    /// says stance, in the air when it says swing). Not one of the paper's rewards: 0 by default;
    /// the flat stage of the training recipe uses it (docs/TRAINING.md).
    pub contact_schedule: f64,
    /// A foot carrying more than this (body weights) is on the ground.
    pub contact_threshold: f64,
    /// x = ‖q − q_ref‖₂ over the robot's `swing_reference` joints. Not one of the paper's
    /// rewards: weight 0 by default; the flat stage of the training recipe uses it.
    pub swing_reference: Term,
    /// Amplitude A of the swing reference (rad).
    pub swing_reference_amplitude: f64,
    /// Stride S of the swing reference: hip swing (rad) per m/s of commanded forward speed;
    /// 0 folds the legs in place.
    pub swing_reference_stride: f64,
    /// x = Σ over swinging feet of how far the foot's lowest point stays below
    /// `swing_clearance_height · sin(π φ/ρ)` above the terrain under it (m). Not one of the
    /// paper's rewards: weight 0 by default; the stairs stage of the training recipe uses it
    /// (docs/TRAINING.md).
    pub swing_clearance: Term,
    /// Peak of the clearance profile at mid-swing (m).
    pub swing_clearance_height: f64,
    /// x = number of feet in contact that stand on an edge: the terrain under the foot (its
    /// contact geoms' centres and [`crate::rewards::EDGE_REACH`] around them) spans more than
    /// `feet_edge_height`. Parkour set-ups' `feet_edge` term: a foot put on a ditch's or a
    /// step's rim costs before the slip it leads to. Not one of the paper's rewards: weight 0
    /// by default.
    pub feet_edge: Term,
    /// Height range under a foot from which it stands on an edge (m).
    pub feet_edge_height: f64,
    /// Reward per step on the step that fails (not scaled by dt).
    pub termination: f64,
    /// Clip the per-step sum at zero before the termination term (legged_gym).
    pub only_positive: bool,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            tracking_weights: [1.0, 0.5, 0.5],
            tracking_sharpness: [4.0, 4.0, 4.0],
            tracking_velocity: TrackingVelocity::Instant,
            swing_force_weight: 0.5,
            swing_force_lambda: 5.0,
            stance_speed_weight: 0.5,
            stance_speed_lambda: 20.0,
            action_rate: term(0.1, 1.0),
            dof_limits: term(-5.0, 0.0),
            soft_dof_limit: 0.9,
            dof_vel: term(0.05, 0.01),
            dof_acc: term(0.05, 1e-5),
            arm_dof: term(0.1, 2.0),
            orientation: term(0.2, 20.0),
            torso_yaw: term(0.1, 5.0),
            torques: term(0.05, 0.005),
            lin_vel_z: term(-1.0, 0.0),
            ang_vel_xy: term(-0.05, 0.0),
            base_height: term(-10.0, 0.0),
            base_height_target: 0.89,
            base_height_reference: BaseHeightReference::Terrain,
            collision: term(-1.0, 0.0),
            contact_schedule: 0.0,
            contact_threshold: 0.05,
            swing_reference: term(0.0, 2.0),
            swing_reference_amplitude: 0.25,
            swing_reference_stride: 0.0,
            swing_clearance: term(0.0, 0.0),
            swing_clearance_height: 0.1,
            feet_edge: term(0.0, 0.0),
            feet_edge_height: 0.05,
            termination: -2.0,
            only_positive: true,
        }
    }
}

/// Failure conditions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TerminationConfig {
    /// Fails when |roll| or |pitch| exceeds this (rad).
    pub max_tilt: f64,
    /// Fails when the base is lower than this above the terrain under it (m).
    pub min_base_height: f64,
    /// Contact force (N) on a termination body that counts as touching.
    pub contact_force: f64,
    /// Bodies of the robot's `termination_contacts` whose contact with the terrain is only
    /// penalised (the `collision` reward) instead of ending the episode: e.g. the shanks,
    /// which brush a stair's nosing on the way up (legged_gym-style set-ups end episodes on
    /// base contact only).
    pub penalise_only: Vec<String>,
    /// Length of the stall windows (s; 0, the default, turns the rule off): the episode fails
    /// when, over one window (windows run back to back from the episode's start), the base
    /// moved less than `stall_fraction` of the distance the commands asked for in it. A robot
    /// that stands before an obstacle at a walking command then costs what a fall costs,
    /// instead of keeping most of its reward (standing at 0.4 m/s keeps e^−4·0.16 ≈ 0.53 of
    /// the vx tracking term at sharpness 4). Standing commands never stall.
    pub stall_seconds: f64,
    /// Fraction of the commanded distance a window must cover.
    pub stall_fraction: f64,
}

impl Default for TerminationConfig {
    fn default() -> Self {
        Self {
            max_tilt: 1.0,
            min_base_height: 0.45,
            contact_force: 1.0,
            penalise_only: Vec::new(),
            stall_seconds: 0.0,
            stall_fraction: 0.25,
        }
    }
}

/// Domain randomisation; legged_gym's ranges by default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DomainRandConfig {
    /// Master switch.
    pub enabled: bool,
    /// Ground friction coefficient range.
    pub friction: Range,
    /// Mass added to the base (kg).
    pub added_mass: Range,
    /// Offset of the base's centre of mass along its body x, y and z (m), each drawn from its
    /// range (Isaac Lab: ±5 cm); `[0, 0]` leaves an axis alone.
    pub com_offset: [Range; 3],
    /// Scale of the PD gains, stiffness and damping together (1 is the robot's gains).
    pub pd_gain_scale: Range,
    /// Dry friction added to every driven joint (N·m, MuJoCo `frictionloss`), drawn per
    /// joint; the robot's own is 0.
    pub joint_friction_loss: Range,
    /// Viscous damping added to every driven joint (N·m·s/rad, MuJoCo joint `damping`, on top
    /// of the PD's), drawn per joint.
    pub joint_damping: Range,
    /// Scale of every driven joint's armature (rotor inertia), drawn per joint (MuJoCo
    /// Playground: 1–1.05).
    pub armature_scale: Range,
    /// Scale of every body's mass and inertia, drawn per body (MuJoCo Playground: 0.9–1.1).
    pub link_mass_scale: Range,
    /// Largest constant offset of each joint's position reading (rad), drawn per joint and
    /// episode: an encoder zeroed a little off. It enters the observations, not the physics.
    pub encoder_offset: f64,
    /// Largest extra offset of each joint's initial position (rad), drawn per joint and
    /// episode, on top of the default pose's ±10 % jitter.
    pub init_joint_noise: f64,
    /// Friction, added mass, centre of mass and PD gains live in the MuJoCo model, which the
    /// envs share; we build this many model variants (legged_gym's friction buckets) and each
    /// env draws one at reset.
    pub num_variants: usize,
    /// Scale of every PD torque (motor strength; also scales the gains).
    pub motor_strength: Range,
    /// Seconds between pushes.
    pub push_interval_s: Range,
    /// Largest planar velocity change of a push (m/s).
    pub push_vel_xy: f64,
    /// Which way a push goes: `random` (each planar axis uniform in ±`push_vel_xy`, as
    /// legged_gym), or exactly `push_vel_xy` along the robot's heading (`forward`) or to its
    /// left (`sideways`).
    pub push_direction: PushDirection,
    /// Pushes per episode at most (0: no limit).
    pub max_pushes: usize,
    /// Action latency, in physics steps, drawn per episode (inclusive): a new action reaches
    /// the motors this many physics steps after the policy gave it. At most
    /// [`MAX_LATENCY_POLICY_STEPS`] policy steps.
    pub action_latency_steps: [usize; 2],
}

/// The longest action latency the drives buffer, in policy steps.
pub const MAX_LATENCY_POLICY_STEPS: usize = 4;

/// The direction of a push (`env.domain_rand.push_direction`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PushDirection {
    /// Each planar axis uniform in ±`push_vel_xy` (world frame).
    #[default]
    Random,
    /// `push_vel_xy` along the robot's heading.
    Forward,
    /// `push_vel_xy` to the robot's left.
    Sideways,
}

impl Default for DomainRandConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            friction: [0.5, 1.25],
            added_mass: [-1.0, 1.0],
            com_offset: [[0.0, 0.0]; 3],
            pd_gain_scale: [1.0, 1.0],
            joint_friction_loss: [0.0, 0.0],
            joint_damping: [0.0, 0.0],
            armature_scale: [1.0, 1.0],
            link_mass_scale: [1.0, 1.0],
            encoder_offset: 0.0,
            init_joint_noise: 0.0,
            num_variants: 8,
            motor_strength: [0.9, 1.1],
            push_interval_s: [10.0, 15.0],
            push_vel_xy: 1.0,
            push_direction: PushDirection::Random,
            max_pushes: 0,
            action_latency_steps: [0, 2],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_round_trip_through_toml() {
        let cfg = EnvConfig::default();
        let text = toml::to_string(&cfg).unwrap();
        let back: EnvConfig = toml::from_str(&text).unwrap();
        assert_eq!(cfg, back);
        cfg.validate().unwrap();
    }

    #[test]
    fn unknown_key_is_rejected_by_name() {
        let err =
            toml::from_str::<EnvConfig>("[rewards]\nactoin_rate = { weight = 1.0 }\n").unwrap_err();
        assert!(err.to_string().contains("actoin_rate"), "{err}");
    }

    #[test]
    fn reversed_range_is_named() {
        let mut cfg = EnvConfig::default();
        cfg.commands.lin_vel_x = [1.0, -1.0];
        assert!(
            cfg.validate()
                .unwrap_err()
                .contains("env.commands.lin_vel_x")
        );
    }

    #[test]
    fn a_phase_rate_out_of_range_or_held_without_the_action_is_named() {
        let mut cfg = EnvConfig::default();
        cfg.gait.phase_rate_per_swing = true;
        let err = cfg.validate().unwrap_err();
        assert!(err.contains("env.gait.phase_rate_per_swing"), "{err}");
        cfg.gait.phase_rate_action = Some([1.2, 1.5]);
        let err = cfg.validate().unwrap_err();
        assert!(err.contains("env.gait.phase_rate_action"), "{err}");
        cfg.gait.phase_rate_action = Some([0.5, 1.5]);
        cfg.validate().unwrap();
    }

    #[test]
    fn terms_are_bounded_or_linear() {
        assert_eq!(term(2.0, 0.0).eval(3.0), 6.0);
        let t = term(1.0, 2.0);
        assert!((t.eval(0.0) - 1.0).abs() < 1e-12 && t.eval(1.0) < t.eval(0.5));
    }
}

//! The 50 Hz controller: robot state in, joint targets out.
//!
//! Each [`Controller::step`] does what the simulated env does between two policy steps, in the
//! same order, with the same writers (`dppo-obs`): the gait clock advances and the base
//! velocity enters the gait-cycle average (from the second step on); the `proprio` frame is
//! written from the IMU, the joints, the command, the last action, that average and the clock;
//! the history shifts (the first step fills it); the map follows the robot, ages, and fuses the
//! new depth frame if there is one; the scan dots are read from it; the actor's mean action
//! becomes `q_default + action_scale · clip(action)`.
//!
//! Frames: `orientation` is the base's body-to-world quaternion `(w, x, y, z)`, `ang_vel` the
//! IMU's body-frame rate, `position` and `lin_vel` the state estimator's world-frame base
//! position and velocity (the map and the point clouds are in that world frame).

use dppo_nn::modules::Inference;
use dppo_obs::action::ActionDecoder;
use dppo_obs::gait::{GaitClock, GaitParams};
use dppo_obs::math::{planar_to_yaw_frame, quat_to_mat, roll_pitch_yaw, to_body, to_world};
use dppo_obs::observations::{self, HISTORY_LEN, ProprioInputs};
use dppo_obs::velocity_window::VelocityWindow;
use dppo_perception::{ElevationMap, ScanGrid};

use crate::bundle::{DeployConfig, PolicyBundle};
use crate::{Error, Result};

/// The robot's state at this step.
#[derive(Clone, Copy, Debug)]
pub struct RobotState<'a> {
    /// Joint positions (rad), policy order.
    pub q: &'a [f64],
    /// Joint velocities (rad/s), policy order.
    pub qd: &'a [f64],
    /// Base orientation, body to world, `(w, x, y, z)`.
    pub orientation: [f64; 4],
    /// Base angular velocity in the body frame (rad/s), the IMU's.
    pub ang_vel: [f64; 3],
    /// Base position in the world (map) frame (m).
    pub position: [f64; 3],
    /// Base linear velocity in the world frame (m/s).
    pub lin_vel: [f64; 3],
}

/// A depth frame: its points in the world frame and where the sensor was.
#[derive(Clone, Copy, Debug)]
pub struct DepthFrame<'a> {
    /// Points (m), world frame, the robot's own links already removed.
    pub points: &'a [[f32; 3]],
    /// Sensor position (m), world frame.
    pub sensor: [f32; 3],
}

/// What one step returns.
#[derive(Clone, Copy, Debug)]
pub struct Output<'a> {
    /// Joint position targets (rad), policy order.
    pub targets: &'a [f64],
    /// PD stiffness to track them with.
    pub kp: &'a [f64],
    /// PD damping.
    pub kd: &'a [f64],
    /// The policy's action (after the clip), the joints'.
    pub action: &'a [f64],
    /// The actor's whole output as it left the network, before any clip: the joints' actions,
    /// then the gait clock's rate action where the policy has one. This is the action row a
    /// training env steps with, so a simulated robot can be driven by exactly what the policy
    /// said and decode it with training's own code.
    pub policy_action: &'a [f32],
    /// The rate the gait clock runs at until the next step (1 without the phase-rate action).
    pub phase_rate: f64,
}

/// Which observation group each actor input is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Source {
    Proprio,
    History,
    Scan,
}

/// The controller: history, gait clock, velocity average, map and policy.
#[derive(Debug)]
pub struct Controller {
    bundle: PolicyBundle,
    /// `(index into the policy's inputs, source)` of each actor group, in actor order.
    actor: Vec<(usize, Source)>,
    gait: GaitClock,
    /// Training's decoding of an action row.
    decoder: ActionDecoder,
    window: VelocityWindow,
    grid: ScanGrid,
    map: Option<ElevationMap>,
    frame: Vec<f32>,
    history: Vec<f32>,
    scan: Vec<f32>,
    points: Vec<[f64; 2]>,
    heights: Vec<f32>,
    variances: Vec<f32>,
    inference: Inference,
    dq: Vec<f64>,
    action: Vec<f64>,
    raw_action: Vec<f32>,
    targets: Vec<f64>,
    first: bool,
}

impl Controller {
    /// A controller for `bundle`; its actor may read `proprio`, `history` and one scan group
    /// (`scan`, or a teacher's `scan_clean`, both fed from the map).
    pub fn new(bundle: PolicyBundle) -> Result<Self> {
        let d = &bundle.file.deploy;
        let n = d.q_default.len();
        if d.joint_names.len() != n || d.kp.len() != n || d.kd.len() != n {
            return Err(Error::Input(
                "joint_names, q_default, kp and kd must have one entry per joint".into(),
            ));
        }
        let decoder = ActionDecoder {
            q_default: d.q_default.clone(),
            action_scale: d.action_scale,
            action_clip: d.action_clip,
            phase_rate_action: d.phase_rate_action,
            phase_rate_per_swing: d.phase_rate_per_swing,
        };
        let actions = decoder.width();
        if bundle.policy.action_dim() != actions {
            return Err(Error::Input(format!(
                "the policy has {} actions for {n} joints{}",
                bundle.policy.action_dim(),
                if actions > n {
                    " and the phase rate"
                } else {
                    ""
                }
            )));
        }
        if d.phase_rate_per_swing
            && (d.phase_rate_action.is_none()
                || d.leg_offsets.is_empty()
                || !d.leg_offsets.iter().all(|o| o.is_finite()))
        {
            return Err(Error::Input(
                "phase_rate_per_swing needs phase_rate_action and finite leg_offsets (where the \
                 legs' swings begin)"
                    .into(),
            ));
        }
        let grid = ScanGrid::new(&d.scan);
        let proprio = 16 + 3 * n;
        let mut actor = Vec::new();
        for &g in bundle.policy.actor_inputs() {
            let (name, dim) = &bundle.policy.inputs()[g];
            let (source, want) = match name.as_str() {
                "proprio" => (Source::Proprio, proprio),
                "history" => (Source::History, HISTORY_LEN * proprio),
                "scan" | "scan_clean" => (Source::Scan, grid.len()),
                other => {
                    return Err(Error::Input(format!(
                        "the actor reads `{other}`, which a robot does not measure"
                    )));
                }
            };
            if *dim != want {
                return Err(Error::Input(format!(
                    "the actor's `{name}` has width {dim}, the robot's is {want}"
                )));
            }
            actor.push((g, source));
        }
        let cycle_steps = ((d.cycle_time / d.policy_dt).round() as usize).max(1);
        let mut window = VelocityWindow::new(cycle_steps);
        window.reset(cycle_steps);
        let dots = grid.len();
        Ok(Self {
            gait: GaitClock::new(GaitParams {
                cycle_time: d.cycle_time,
                swing_ratio: d.swing_ratio,
            }),
            decoder,
            window,
            map: None,
            frame: vec![0.0; proprio],
            history: vec![0.0; HISTORY_LEN * proprio],
            scan: vec![0.0; dots],
            points: vec![[0.0; 2]; dots],
            heights: vec![0.0; dots],
            variances: Vec::new(),
            inference: Inference::default(),
            dq: vec![0.0; n],
            action: vec![0.0; n],
            raw_action: vec![0.0; actions],
            targets: d.q_default.clone(),
            first: true,
            grid,
            actor,
            bundle,
        })
    }

    /// The settings it runs with.
    pub fn config(&self) -> &DeployConfig {
        &self.bundle.file.deploy
    }

    /// Starts over at the next step: history, clock, velocity average, map and last action
    /// (e.g. after the robot was put down again).
    pub fn reset(&mut self) {
        self.first = true;
        self.map = None;
    }

    /// The last step's observations: `proprio`, `history` and the scan readings.
    pub fn observations(&self) -> (&[f32], &[f32], &[f32]) {
        (&self.frame, &self.history, &self.scan)
    }

    /// The last step's joint position targets (rad, policy order; the default pose before the
    /// first step).
    pub fn targets(&self) -> &[f64] {
        &self.targets
    }

    /// The gait clock (its phase is the one the last step's observation read).
    pub fn gait(&self) -> &GaitClock {
        &self.gait
    }

    /// The elevation map (after the first step).
    pub fn map(&self) -> Option<&ElevationMap> {
        self.map.as_ref()
    }

    /// One policy step.
    pub fn step(
        &mut self,
        state: &RobotState<'_>,
        command: [f64; 3],
        depth: Option<DepthFrame<'_>>,
    ) -> Result<Output<'_>> {
        let d = &self.bundle.file.deploy;
        let n = d.q_default.len();
        if state.q.len() != n || state.qd.len() != n {
            return Err(Error::Input(format!(
                "q and qd must have {n} values (got {} and {})",
                state.q.len(),
                state.qd.len()
            )));
        }
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !(finite(state.q)
            && finite(state.qd)
            && finite(&state.orientation)
            && finite(&state.ang_vel)
            && finite(&state.position)
            && finite(&state.lin_vel)
            && finite(&command))
        {
            return Err(Error::Input(
                "a state or command value is not finite".into(),
            ));
        }
        let rot = quat_to_mat(normalise(state.orientation));
        let yaw = roll_pitch_yaw(&rot)[2];
        let gravity = to_body(&rot, [0.0, 0.0, -1.0]);
        let planar = planar_to_yaw_frame(yaw, [state.lin_vel[0], state.lin_vel[1]]);
        let yaw_vel = [planar[0], planar[1], to_world(&rot, state.ang_vel)[2]];
        let [x, y, z] = state.position;
        if self.first {
            self.gait = GaitClock::new(self.gait.params);
            let len = ((d.cycle_time / d.policy_dt).round() as usize).max(1);
            self.window.reset(len);
            self.action.iter_mut().for_each(|a| *a = 0.0);
            self.map =
                Some(
                    ElevationMap::new(d.map.clone(), x, y).map_err(|reason| Error::Bundle {
                        path: "deploy.json".into(),
                        reason,
                    })?,
                );
        } else {
            self.gait.advance(d.policy_dt, &d.leg_offsets);
            self.window.push(yaw_vel);
        }
        for ((o, q), q0) in self.dq.iter_mut().zip(state.q).zip(&d.q_default) {
            *o = q - q0;
        }
        observations::write_proprio(
            &d.observations,
            &ProprioInputs {
                ang_vel: state.ang_vel,
                gravity,
                command,
                dq: &self.dq,
                qd: state.qd,
                action: &self.action,
                avg_vel: self.window.mean(),
                phase: self.gait.phase,
                swing_ratio: d.swing_ratio,
                cycle_time: self.gait.effective_cycle_time(),
            },
            &mut self.frame,
        );
        if self.first {
            observations::fill_history(&mut self.history, &self.frame);
        } else {
            observations::push_history(&mut self.history, &self.frame);
        }
        let map = self.map.as_mut().expect("created on the first step");
        map.move_to(x, y);
        if !self.first {
            map.age(d.policy_dt);
        }
        if let Some(f) = depth {
            map.integrate_from_sensor(
                f.points,
                f.sensor,
                d.depth_alpha_d as f32,
                &mut self.variances,
            );
        }
        self.grid.world_points(x, y, yaw, &mut self.points);
        map.sample(
            &self.points,
            (z - d.nominal_base_height) as f32,
            &mut self.heights,
        );
        observations::write_scan(&d.observations, z, &self.heights, &mut self.scan);
        self.first = false;

        let rows: Vec<&[f32]> = self
            .actor
            .iter()
            .map(|&(_, source)| match source {
                Source::Proprio => self.frame.as_slice(),
                Source::History => self.history.as_slice(),
                Source::Scan => self.scan.as_slice(),
            })
            .collect();
        self.inference.act(
            &self.bundle.policy,
            &self.bundle.normalizer,
            &rows,
            &mut self.raw_action,
        )?;
        // As in training: the joints' targets, and the rate the clock runs at from the next
        // step on.
        self.decoder.decode(
            &self.raw_action,
            &mut self.action,
            &mut self.targets,
            &mut self.gait,
        );
        let d = &self.bundle.file.deploy;
        Ok(Output {
            targets: &self.targets,
            kp: &d.kp,
            kd: &d.kd,
            action: &self.action,
            policy_action: &self.raw_action,
            phase_rate: self.gait.rate,
        })
    }
}

fn normalise(q: [f64; 4]) -> [f64; 4] {
    let n = (q.iter().map(|v| v * v).sum::<f64>()).sqrt().max(1e-12);
    [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
}

//! Reads what the rewards and observations need out of an `MjData` after a step.
//!
//! Positions of the base come from `qpos` (after integration); body frames and contact forces
//! come from the last step's forward pass (MuJoCo computes them before integrating), which lags
//! by one physics step (5 ms) — the usual compromise, as a second forward pass would cost more
//! than the rest of the env.

use dppo_terrain::Heightfield;
use mujoco_rs::prelude::*;

/// The `MjData` type of every env: data over a shared model.
pub type Data = MjData<std::sync::Arc<MjModel>>;

use crate::math::{planar_to_yaw_frame, quat_to_mat, roll_pitch_yaw, to_body, to_world};
use crate::robot::{Drive, FootIndex, RobotIndex};

/// What a body touching the terrain means to the env.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BodyRole {
    /// Index of the foot this body is, if any.
    pub foot: Option<usize>,
    /// Its contact ends the episode.
    pub terminates: bool,
    /// Its contact is penalised.
    pub penalised: bool,
    /// The robot's termination list has it, but the config's `penalise_only` moved it to the
    /// penalised ones: its touch is recorded (the strict rule would have ended the episode).
    pub excused: bool,
}

/// Per-body roles, indexed by body id.
pub fn body_roles(model: &MjModel, index: &RobotIndex) -> Vec<BodyRole> {
    let mut roles = vec![BodyRole::default(); model.ffi().nbody as usize];
    for (f, foot) in index.feet.iter().enumerate() {
        roles[foot.body].foot = Some(f);
    }
    for &b in &index.termination_bodies {
        roles[b].terminates = true;
    }
    for &b in &index.penalised_bodies {
        roles[b].penalised = true;
    }
    roles
}

/// The base's pose and motion.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BaseState {
    /// World position.
    pub pos: [f64; 3],
    /// Body-to-world rotation.
    pub rot: [[f64; 3]; 3],
    /// Roll, pitch, yaw.
    pub rpy: [f64; 3],
    /// Linear velocity, body frame.
    pub lin_vel_body: [f64; 3],
    /// Linear velocity, world frame.
    pub lin_vel_world: [f64; 3],
    /// Angular velocity, body frame.
    pub ang_vel_body: [f64; 3],
    /// Gravity direction in the body frame.
    pub gravity: [f64; 3],
    /// `(vx, vy, ωz)` in the yaw frame (what commands are tracked against).
    pub yaw_frame_vel: [f64; 3],
}

/// Reads the base state.
pub fn base_state(data: &Data, index: &RobotIndex) -> BaseState {
    let qpos = data.qpos();
    let qvel = data.qvel();
    let a = index.base_qpos;
    let pos = [qpos[a], qpos[a + 1], qpos[a + 2]];
    let quat = [qpos[a + 3], qpos[a + 4], qpos[a + 5], qpos[a + 6]];
    let rot = quat_to_mat(normalise(quat));
    let rpy = roll_pitch_yaw(&rot);
    let d = index.base_dof;
    let lin_vel_world = [qvel[d], qvel[d + 1], qvel[d + 2]];
    let ang_vel_body = [qvel[d + 3], qvel[d + 4], qvel[d + 5]];
    let lin_vel_body = to_body(&rot, lin_vel_world);
    let gravity = to_body(&rot, [0.0, 0.0, -1.0]);
    let planar = planar_to_yaw_frame(rpy[2], [lin_vel_world[0], lin_vel_world[1]]);
    let yaw_rate = to_world(&rot, ang_vel_body)[2];
    BaseState {
        pos,
        rot,
        rpy,
        lin_vel_body,
        lin_vel_world,
        ang_vel_body,
        gravity,
        yaw_frame_vel: [planar[0], planar[1], yaw_rate],
    }
}

fn normalise(q: [f64; 4]) -> [f64; 4] {
    let n = (q.iter().map(|v| v * v).sum::<f64>()).sqrt().max(1e-12);
    [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
}

/// What a robot measures of itself: joints, the IMU's orientation and rate, and the base
/// position and velocity a state estimator gives — the inputs of a robot-side controller, read
/// from the simulation.
#[derive(Clone, Debug, PartialEq)]
pub struct MeasuredState {
    /// Joint positions (rad), policy order.
    pub q: Vec<f64>,
    /// Joint velocities (rad/s), policy order.
    pub qd: Vec<f64>,
    /// Base orientation, body to world, `(w, x, y, z)`.
    pub orientation: [f64; 4],
    /// Base angular velocity, body frame (rad/s).
    pub ang_vel: [f64; 3],
    /// Base position, world frame (m).
    pub position: [f64; 3],
    /// Base linear velocity, world frame (m/s).
    pub lin_vel: [f64; 3],
}

/// The robot's [`MeasuredState`] in `data`.
pub fn measured_state(data: &Data, index: &RobotIndex) -> MeasuredState {
    let (qpos, qvel) = (data.qpos(), data.qvel());
    let (a, d) = (index.base_qpos, index.base_dof);
    MeasuredState {
        q: index.joints.iter().map(|j| qpos[j.qpos]).collect(),
        qd: index.joints.iter().map(|j| qvel[j.dof]).collect(),
        orientation: [qpos[a + 3], qpos[a + 4], qpos[a + 5], qpos[a + 6]],
        ang_vel: [qvel[d + 3], qvel[d + 4], qvel[d + 5]],
        position: [qpos[a], qpos[a + 1], qpos[a + 2]],
        lin_vel: [qvel[d], qvel[d + 1], qvel[d + 2]],
    }
}

/// Joint positions, velocities and torques in policy order.
pub fn joint_state(
    data: &Data,
    index: &RobotIndex,
    applied: &[f64],
    q: &mut [f64],
    qd: &mut [f64],
    tau: &mut [f64],
) {
    let (qpos, qvel, qfrc) = (data.qpos(), data.qvel(), data.qfrc_actuator());
    for (i, j) in index.joints.iter().enumerate() {
        q[i] = qpos[j.qpos];
        qd[i] = qvel[j.dof];
        tau[i] = match j.drive {
            Drive::Applied => applied[i],
            _ => qfrc[j.dof],
        };
    }
}

/// Contacts with the terrain, summarised.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ContactSummary {
    /// Force magnitude on each foot (N).
    pub foot_force: Vec<f64>,
    /// The first termination body touching the terrain with more than the threshold force.
    pub terminating: Option<usize>,
    /// Number of penalised bodies in contact (counted per contact point).
    pub penalised: usize,
    /// An excused body ([`BodyRole::excused`]) touches the terrain with more than the
    /// threshold force.
    pub excused_touch: bool,
}

/// `(contact index, robot body id)` of every contact between the robot and the terrain.
fn terrain_contacts<'d>(
    data: &'d Data,
    index: &RobotIndex,
) -> impl Iterator<Item = (usize, usize)> + 'd {
    let terrain = index.terrain_geom;
    let geom_body = data.model().geom_bodyid();
    data.contact().iter().enumerate().filter_map(move |(i, c)| {
        let other = if c.geom[0] as usize == terrain {
            c.geom[1]
        } else if c.geom[1] as usize == terrain {
            c.geom[0]
        } else {
            return None;
        };
        (other >= 0).then(|| (i, geom_body[other as usize] as usize))
    })
}

/// Magnitude (N) of contact `i`'s force.
fn force_magnitude(data: &Data, i: usize) -> f64 {
    let f = data.contact_force(i);
    (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt()
}

/// Sums terrain contact forces per foot and checks forbidden contacts.
pub fn contacts(
    data: &Data,
    index: &RobotIndex,
    roles: &[BodyRole],
    threshold: f64,
    out: &mut ContactSummary,
) {
    out.foot_force.iter_mut().for_each(|f| *f = 0.0);
    out.terminating = None;
    out.penalised = 0;
    out.excused_touch = false;
    for (i, body) in terrain_contacts(data, index) {
        let role = roles[body];
        if role == BodyRole::default() {
            continue;
        }
        let mag = force_magnitude(data, i);
        if let Some(foot) = role.foot {
            out.foot_force[foot] += mag;
        }
        if role.terminates && mag > threshold && out.terminating.is_none() {
            out.terminating = Some(body);
        }
        if role.penalised && mag > threshold {
            out.penalised += 1;
        }
        if role.excused && mag > threshold {
            out.excused_touch = true;
        }
    }
}

/// Horizontal distance (m) from `xy` along the heading `yaw` to the first point where the
/// terrain stands more than `rise` above the terrain at `xy` (the riser of the next step up),
/// read every centimetre out to `reach`; `NaN` when there is none that near. For a trajectory
/// log: where a foot stands relative to the step ahead of it.
pub fn riser_ahead(field: &Heightfield, xy: [f64; 2], yaw: f64, rise: f64, reach: f64) -> f64 {
    let base = field.height_at(xy[0], xy[1]);
    let (s, c) = yaw.sin_cos();
    let steps = (reach / 0.01).round() as usize;
    (0..=steps)
        .map(|k| k as f64 * 0.01)
        .find(|d| field.height_at(xy[0] + d * c, xy[1] + d * s) > base + rise)
        .unwrap_or(f64::NAN)
}

/// Ids of the excused bodies ([`BodyRole::excused`]) that touch the terrain with more than
/// `threshold` (N) now: which of them [`ContactSummary::excused_touch`] saw, for a trajectory
/// log (not on the stepping path).
pub fn excused_touching(
    data: &Data,
    index: &RobotIndex,
    roles: &[BodyRole],
    threshold: f64,
) -> Vec<usize> {
    let mut out = Vec::new();
    for (i, body) in terrain_contacts(data, index) {
        if roles[body].excused && force_magnitude(data, i) > threshold && !out.contains(&body) {
            out.push(body);
        }
    }
    out
}

/// Height of geom `g`'s lowest point (world z, m) in the current kinematics: exact for spheres,
/// capsules and boxes; other shapes use the corners of their bounding box (an underestimate).
pub fn geom_lowest_z(data: &Data, g: usize) -> f64 {
    let model = data.model();
    let c = data.geom_xpos()[g];
    let m = data.geom_xmat()[g];
    let size = model.geom_size()[g];
    // Row 2 of the rotation: how much each local axis points up.
    let up = [m[6].abs(), m[7].abs(), m[8].abs()];
    let depth = match model.geom_type()[g] {
        MjtGeomBase::mjGEOM_SPHERE => size[0],
        MjtGeomBase::mjGEOM_CAPSULE => size[0] + up[2] * size[1],
        MjtGeomBase::mjGEOM_BOX => up[0] * size[0] + up[1] * size[1] + up[2] * size[2],
        _ => {
            let aabb = model.geom_aabb()[g];
            let local_z = m[6] * aabb[0] + m[7] * aabb[1] + m[8] * aabb[2];
            return c[2] + local_z - (up[0] * aabb[3] + up[1] * aabb[4] + up[2] * aabb[5]);
        }
    };
    c[2] - depth
}

/// World height (m) of the ground the robot stands on, read from its feet: the mean lowest
/// point of the feet carrying more than `threshold` (body weights), or the lowest foot when none
/// does. Unlike the terrain under the base, a ditch or a rim the base passes over does not move it.
pub fn sole_level(data: &Data, feet: &[FootIndex], force_bw: &[f64], threshold: f64) -> f64 {
    let lowest = |f: &FootIndex| {
        f.geoms
            .iter()
            .map(|&g| geom_lowest_z(data, g))
            .fold(f64::INFINITY, f64::min)
    };
    let (mut sum, mut n, mut min) = (0.0, 0usize, f64::INFINITY);
    for (f, &force) in feet.iter().zip(force_bw) {
        let z = lowest(f);
        min = min.min(z);
        if force > threshold {
            sum += z;
            n += 1;
        }
    }
    if n > 0 { sum / n as f64 } else { min }
}

/// Height of a foot's lowest point above the terrain: the least, over its contact geoms, of
/// the geom's lowest point minus the terrain height under the geom's centre (so a toe over a
/// stair's riser reads the step it is about to hit).
pub fn foot_clearance(data: &Data, geoms: &[usize], field: &Heightfield) -> f64 {
    geoms
        .iter()
        .map(|&g| {
            let p = data.geom_xpos()[g];
            geom_lowest_z(data, g) - field.height_at(p[0], p[1])
        })
        .fold(f64::INFINITY, f64::min)
}

/// Height range (m) of the terrain under a foot: max − min over its contact geoms' centres and
/// `reach` in front, behind and to either side of each.
pub fn foot_terrain_range(data: &Data, geoms: &[usize], field: &Heightfield, reach: f64) -> f64 {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &g in geoms {
        let p = data.geom_xpos()[g];
        for (dx, dy) in [
            (0.0, 0.0),
            (reach, 0.0),
            (-reach, 0.0),
            (0.0, reach),
            (0.0, -reach),
        ] {
            let h = field.height_at(p[0] + dx, p[1] + dy);
            lo = lo.min(h);
            hi = hi.max(h);
        }
    }
    if hi >= lo { hi - lo } else { 0.0 }
}

/// Speed (m/s) and heading (rad) of each foot.
pub fn feet(data: &Data, index: &RobotIndex, speed: &mut [f64], yaw: &mut [f64]) {
    let xmat = data.xmat();
    for (f, foot) in index.feet.iter().enumerate() {
        let v = data.object_velocity(MjtObjBase::mjOBJ_BODY, foot.body, false);
        speed[f] = (v[3] * v[3] + v[4] * v[4] + v[5] * v[5]).sqrt();
        let m = xmat[foot.body];
        yaw[f] = m[3].atan2(m[0]);
    }
}

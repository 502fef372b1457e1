//! Compiles a robot MJCF and the terrain into one MuJoCo model, and resolves every name the env
//! uses into MuJoCo indices once, so the hot loop never looks anything up by name.

use mujoco_rs::mujoco_c::{mjtBias, mjtGain, mjtJoint, mjtTrn};
use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::mj_editing::MjtBuiltin;

use super::config::{MjcfSource, RobotConfig, RobotDescription};
use crate::error::{Error, Result};

/// Name of the terrain heightfield asset and geom added to every model.
pub const TERRAIN_NAME: &str = "dppo_terrain";

/// How the env drives one joint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Drive {
    /// A MuJoCo `position` actuator (implicit PD inside MuJoCo): ctrl is the target angle.
    Position {
        /// Actuator id.
        actuator: usize,
    },
    /// A MuJoCo `motor` actuator: the env computes the PD torque; ctrl = torque / gear.
    Motor {
        /// Actuator id.
        actuator: usize,
        /// Transmission gear.
        gear: f64,
    },
    /// No actuator: the env writes the PD torque into `qfrc_applied`.
    Applied,
}

/// One driven joint, resolved.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointIndex {
    /// Joint id.
    pub id: usize,
    /// Address in `qpos`.
    pub qpos: usize,
    /// Address in `qvel`.
    pub dof: usize,
    /// Position limits (rad), or ±∞ when the joint is unlimited.
    pub range: [f64; 2],
    /// Effort limit (N·m).
    pub torque_limit: f64,
    /// Target at zero action.
    pub default: f64,
    /// PD gains.
    pub kp: f64,
    /// PD damping.
    pub kd: f64,
    /// How it is driven.
    pub drive: Drive,
}

/// One foot, resolved.
#[derive(Clone, Debug, PartialEq)]
pub struct FootIndex {
    /// Body id.
    pub body: usize,
    /// Contact geom ids.
    pub geoms: Vec<usize>,
}

/// Every index the env needs, resolved against one compiled model.
#[derive(Clone, Debug)]
pub struct RobotIndex {
    /// Base body id.
    pub base_body: usize,
    /// `qpos` address of the base free joint (xyz then quaternion wxyz).
    pub base_qpos: usize,
    /// `qvel` address of the base free joint (linear world frame, then angular body frame).
    pub base_dof: usize,
    /// Actuated joints in policy order.
    pub joints: Vec<JointIndex>,
    /// Joints outside the policy, held at their reference pose.
    pub held: Vec<JointIndex>,
    /// Feet in config order (left first).
    pub feet: Vec<FootIndex>,
    /// Bodies whose terrain contact ends an episode.
    pub termination_bodies: Vec<usize>,
    /// Bodies whose terrain contact is penalised.
    pub penalised_bodies: Vec<usize>,
    /// Policy indices of the arm joints.
    pub arm_joints: Vec<usize>,
    /// Policy index of the torso yaw joint.
    pub torso_yaw: Option<usize>,
    /// Swing reference: `(policy joint index, foot, scale, stride)`.
    pub swing_reference: Vec<(usize, usize, f64, f64)>,
    /// The terrain geom id.
    pub terrain_geom: usize,
    /// Total mass (kg).
    pub total_mass: f64,
}

/// The heightfield handed to the model: `heights[iy * nx + ix]`, vertex spacing `scale`, grid
/// corner (0, 0) at the world origin.
pub struct HeightfieldInput<'a> {
    /// Heights (m).
    pub heights: &'a [f32],
    /// Vertices along x.
    pub nx: usize,
    /// Vertices along y.
    pub ny: usize,
    /// Vertex spacing (m).
    pub scale: f64,
}

/// Simulation settings written into the model.
#[derive(Clone, Copy, Debug)]
pub struct SimSettings {
    /// Physics time step (s).
    pub dt: f64,
    /// Bytes of arena memory per `MjData` (MuJoCo's `<size memory>`); `None`: [`arena_bytes`].
    pub memory_bytes: Option<usize>,
    /// A terrain of one height becomes a plane geom instead of a heightfield.
    pub plane_when_flat: bool,
}

/// Compiles `robot` with the terrain into one model and resolves the robot's names.
pub fn build_model(
    robot: &RobotDescription,
    terrain: &HeightfieldInput<'_>,
    sim: SimSettings,
) -> Result<(MjModel, RobotIndex)> {
    let mut spec = match &robot.mjcf {
        MjcfSource::Embedded(xml) => MjSpec::from_xml_string(xml),
        MjcfSource::File(path) => MjSpec::from_xml(path),
    }
    .map_err(|e| Error::Mujoco(format!("{}: {}", mjcf_name(robot), edit_error(&e))))?;

    let plane = sim.plane_when_flat && is_flat(terrain.heights);
    add_terrain(&mut spec, terrain, plane);
    spec.option_mut().timestep = sim.dt;
    if let Some(bytes) = sim.memory_bytes {
        spec.set_memory(bytes as _);
    }

    let mut model = spec
        .compile()
        .map_err(|e| Error::Mujoco(format!("{}: {}", mjcf_name(robot), edit_error(&e))))?;
    if !plane {
        upload_heights(&mut model, terrain);
    }
    let index = resolve(&mut model, &robot.config)
        .map_err(|e| Error::Robot(format!("{}: {e}", mjcf_name(robot))))?;
    if sim.memory_bytes.is_none() {
        let bytes = arena_bytes(&model, index.terrain_geom);
        // SAFETY: `narena` is only read when an `MjData` is made, and none exists yet.
        unsafe { model.ffi_mut().narena = bytes as _ };
    }
    Ok((model, index))
}

/// MuJoCo's limit of contacts between one pair of geoms (`mjMAXCONPAIR`).
const MAX_CONTACTS_PER_PAIR: usize = 50;

/// An arena that holds the model's worst case: every geom that collides with the terrain in
/// contact at MuJoCo's limit of 50 points per geom pair. A contact of dimension 3 takes about 1.5 kB of
/// arena (the contact and its four pyramid rows) and, during the solve, about 2.2 kB of stack
/// for the default robot (nv = 24; measured with `maxuse_arena` / `maxuse_stack`); the rows'
/// Jacobians grow with `nv`, so the estimate is `600 + 4 · (400 + 32 · nv)` bytes per contact
/// (5.3 kB there), plus 1 MB for everything else. A fixed 1 MB arena overflowed — and MuJoCo then
/// ends the process — once a few hundred contacts piled up in one env.
pub fn arena_bytes(model: &MjModel, terrain: usize) -> usize {
    let (ct, ca) = (model.geom_contype(), model.geom_conaffinity());
    let colliding = (0..model.ffi().ngeom as usize)
        .filter(|&g| g != terrain)
        .filter(|&g| (ct[g] & ca[terrain]) != 0 || (ct[terrain] & ca[g]) != 0)
        .count();
    let nv = model.ffi().nv as usize;
    let per_contact = 600 + 4 * (400 + 32 * nv);
    (1 << 20) + colliding * MAX_CONTACTS_PER_PAIR * per_contact
}

fn mjcf_name(robot: &RobotDescription) -> String {
    match &robot.mjcf {
        MjcfSource::Embedded(_) => "embedded robot MJCF".into(),
        MjcfSource::File(p) => p.display().to_string(),
    }
}

fn edit_error(e: &MjEditError) -> String {
    let s = match e {
        MjEditError::ParseFailed(m) | MjEditError::CompileFailed(m) => m.clone(),
        other => format!("{other:?}"),
    };
    s.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join("; ")
}

/// Adds the terrain geom over the grid's extent: with `plane`, a plane at the grid's (single)
/// height — it collides as if infinite; the extent is what a render shows —, otherwise the
/// heightfield asset and its geom. MuJoCo stores elevations normalised to [0, 1] times
/// `size[2]`; the geom sits at the lowest height so the surface is `z_min + data · range`.
fn add_terrain(spec: &mut MjSpec, t: &HeightfieldInput<'_>, plane: bool) {
    let (lo, hi) = min_max(t.heights);
    let range = (hi - lo).max(1e-3);
    let rx = 0.5 * (t.nx - 1) as f64 * t.scale;
    let ry = 0.5 * (t.ny - 1) as f64 * t.scale;
    if !plane {
        let hf = spec.add_hfield();
        hf.set_name(TERRAIN_NAME)
            .expect("a fresh hfield takes a name");
        hf.set_nrow(t.ny as i32);
        hf.set_ncol(t.nx as i32);
        hf.with_size([rx, ry, range, 1.0]);
        hf.set_userdata(normalised(t.heights, lo, range));
    }
    let geom = spec.world_body_mut().add_geom();
    geom.set_name(TERRAIN_NAME)
        .expect("a fresh geom takes a name");
    if plane {
        geom.set_type(MjtGeomBase::mjGEOM_PLANE);
        geom.with_size([rx, ry, 1.0]);
    } else {
        geom.set_type(MjtGeomBase::mjGEOM_HFIELD);
        geom.set_hfieldname(TERRAIN_NAME);
    }
    geom.with_pos([rx, ry, lo]);
    geom.set_contype(1);
    geom.set_conaffinity(1);
    geom.with_friction([1.0, 0.005, 0.0001]);
    geom.with_material(TERRAIN_MATERIAL);
    // White, so the material's colours show as they are (the robot's default colour would
    // tint them).
    geom.with_rgba([1.0, 1.0, 1.0, 1.0]);
    add_scene_visuals(spec);
}

/// The terrain's material (a checker of 0.5 m squares).
const TERRAIN_MATERIAL: &str = "terrain_checker";

/// What only a video sees: a checker on the ground, so that foot placement and speed read at a
/// glance, and a sun that casts the robot's shadow on it. Textures, materials and lights do
/// not enter the dynamics or the depth camera's rays.
fn add_scene_visuals(spec: &mut MjSpec) {
    spec.add_texture()
        .with_name(TERRAIN_MATERIAL)
        .with_type(MjtTexture::mjTEXTURE_2D)
        .with_builtin(MjtBuiltin::mjBUILTIN_CHECKER)
        .with_rgb1([0.82, 0.84, 0.86])
        .with_rgb2([0.55, 0.58, 0.62])
        .with_width(64)
        .with_height(64);
    let material = spec.add_material().with_name(TERRAIN_MATERIAL);
    material.set_texture(MjtTextureRoleBase::mjTEXROLE_RGB, TERRAIN_MATERIAL);
    // One repeat of the builtin checker is two squares: a square every 0.5 m.
    material.with_texrepeat([1.0, 1.0]);
    material.set_texuniform(true);
    let sun = spec.world_body_mut().add_light().with_name("sun");
    sun.set_type(MjtLightType::mjLIGHT_DIRECTIONAL);
    sun.with_dir([0.4, 0.3, -1.0]);
    sun.with_pos([0.0, 0.0, 10.0]);
    sun.with_diffuse([0.7, 0.7, 0.7]);
    sun.set_castshadow(true);
}

/// True when every height is the same (and there is at least one).
fn is_flat(h: &[f32]) -> bool {
    h.first().is_some_and(|&z| h.iter().all(|&v| v == z))
}

/// Writes the exact elevations into the compiled model (the compiler may rescale user data).
fn upload_heights(model: &mut MjModel, t: &HeightfieldInput<'_>) {
    let (lo, hi) = min_max(t.heights);
    let range = (hi - lo).max(1e-3);
    let data = normalised(t.heights, lo, range);
    model.hfield_data_mut().copy_from_slice(&data);
}

fn min_max(h: &[f32]) -> (f64, f64) {
    h.iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v as f64), hi.max(v as f64))
        })
}

fn normalised(h: &[f32], lo: f64, range: f64) -> Vec<f32> {
    h.iter()
        .map(|&v| ((v as f64 - lo) / range) as f32)
        .collect()
}

fn resolve(model: &mut MjModel, cfg: &RobotConfig) -> std::result::Result<RobotIndex, String> {
    let body = |model: &MjModel, name: &str| {
        model
            .name_to_id(MjtObjBase::mjOBJ_BODY, name)
            .ok_or_else(|| format!("no body named `{name}`"))
    };
    let base_body = body(model, &cfg.base_body)?;
    let (base_qpos, base_dof) = base_free_joint(model, base_body, &cfg.base_body)?;

    let mut joints = Vec::with_capacity(cfg.joints.len());
    for j in &cfg.joints {
        let id = model
            .name_to_id(MjtObjBase::mjOBJ_JOINT, &j.name)
            .ok_or_else(|| format!("no joint named `{}`", j.name))?;
        let mut ji = joint_index(model, id, &j.name)?;
        ji.default = j.default;
        ji.kp = j.kp;
        ji.kd = j.kd;
        ji.torque_limit = match j.torque_limit {
            Some(t) => t,
            None => model_torque_limit(model, &ji).ok_or_else(|| {
                format!("joint `{}`: no torque_limit in the config or MJCF", j.name)
            })?,
        };
        joints.push(ji);
    }
    let mut held = Vec::new();
    for id in 0..model.ffi().njnt as usize {
        let ty = model.jnt_type()[id];
        if matches!(ty, mjtJoint::mjJNT_FREE | mjtJoint::mjJNT_BALL)
            || joints.iter().any(|j| j.id == id)
        {
            continue;
        }
        let name = model
            .id_to_name(MjtObjBase::mjOBJ_JOINT, id)
            .unwrap_or("?")
            .to_string();
        let mut ji = joint_index(model, id, &name)?;
        ji.default = model.qpos0()[ji.qpos];
        ji.kp = cfg.hold_kp;
        ji.kd = cfg.hold_kd;
        ji.torque_limit = model_torque_limit(model, &ji).unwrap_or(f64::INFINITY);
        held.push(ji);
    }
    for ji in joints.iter().chain(&held) {
        configure_drive(model, ji);
    }

    let terrain_geom = model
        .name_to_id(MjtObjBase::mjOBJ_GEOM, TERRAIN_NAME)
        .expect("added above");
    let mut feet = Vec::new();
    for f in &cfg.feet {
        let b = body(model, &f.body)?;
        if f.geoms.is_empty() {
            let geoms = terrain_touching_geoms(model, b, terrain_geom);
            if geoms.is_empty() {
                return Err(format!(
                    "foot body `{}` has no geom that collides with the terrain (contype/conaffinity)",
                    f.body
                ));
            }
            feet.push(FootIndex { body: b, geoms });
            continue;
        }
        let mut geoms = Vec::new();
        for g in &f.geoms {
            let gid = model
                .name_to_id(MjtObjBase::mjOBJ_GEOM, g)
                .ok_or_else(|| format!("no geom named `{g}`"))?;
            if model.geom_bodyid()[gid] as usize != b {
                return Err(format!(
                    "geom `{g}` does not belong to foot body `{}`",
                    f.body
                ));
            }
            geoms.push(gid);
        }
        feet.push(FootIndex { body: b, geoms });
    }
    let bodies = |names: &[String]| {
        names
            .iter()
            .map(|n| body(model, n))
            .collect::<std::result::Result<Vec<_>, _>>()
    };
    let termination_bodies = bodies(&cfg.termination_contacts)?;
    let penalised_bodies = bodies(&cfg.penalised_contacts)?;
    let arm_joints = cfg
        .arm_joints
        .iter()
        .map(|n| cfg.joint_index(n).expect("validated"))
        .collect();
    let torso_yaw = match &cfg.torso_yaw_joint {
        Some(n) => Some(
            cfg.joint_index(n)
                .ok_or_else(|| format!("torso yaw joint `{n}` is not in `joints`"))?,
        ),
        None => None,
    };
    let swing_reference = cfg
        .swing_reference
        .iter()
        .map(|r| {
            let j = cfg.joint_index(&r.joint).expect("validated");
            (j, r.foot, r.scale, r.stride)
        })
        .collect();
    let total_mass = model.body_subtreemass()[0];
    Ok(RobotIndex {
        base_body,
        base_qpos,
        base_dof,
        joints,
        held,
        feet,
        termination_bodies,
        penalised_bodies,
        arm_joints,
        torso_yaw,
        swing_reference,
        terrain_geom,
        total_mass,
    })
}

/// The geoms of `body` that MuJoCo collides with the terrain geom: those whose contype /
/// conaffinity bits meet the terrain's (Menagerie models leave foot collision geoms unnamed).
fn terrain_touching_geoms(model: &MjModel, body: usize, terrain: usize) -> Vec<usize> {
    let (ct, ca) = (model.geom_contype(), model.geom_conaffinity());
    (0..model.ffi().ngeom as usize)
        .filter(|&g| model.geom_bodyid()[g] as usize == body)
        .filter(|&g| (ct[g] & ca[terrain]) != 0 || (ct[terrain] & ca[g]) != 0)
        .collect()
}

fn base_free_joint(
    model: &MjModel,
    body: usize,
    name: &str,
) -> std::result::Result<(usize, usize), String> {
    let n = model.body_jntnum()[body];
    let adr = model.body_jntadr()[body];
    if n < 1 || model.jnt_type()[adr as usize] != mjtJoint::mjJNT_FREE {
        return Err(format!(
            "base body `{name}` has no free joint (the robot needs a floating base)"
        ));
    }
    let j = adr as usize;
    Ok((
        model.jnt_qposadr()[j] as usize,
        model.jnt_dofadr()[j] as usize,
    ))
}

fn joint_index(model: &MjModel, id: usize, name: &str) -> std::result::Result<JointIndex, String> {
    let ty = model.jnt_type()[id];
    if !matches!(ty, mjtJoint::mjJNT_HINGE | mjtJoint::mjJNT_SLIDE) {
        return Err(format!(
            "joint `{name}` is {ty:?}; only hinge and slide joints can be actuated"
        ));
    }
    let range = if model.jnt_limited()[id] {
        model.jnt_range()[id]
    } else {
        [f64::NEG_INFINITY, f64::INFINITY]
    };
    Ok(JointIndex {
        id,
        qpos: model.jnt_qposadr()[id] as usize,
        dof: model.jnt_dofadr()[id] as usize,
        range,
        torque_limit: f64::INFINITY,
        default: 0.0,
        kp: 0.0,
        kd: 0.0,
        drive: find_drive(model, id),
    })
}

/// The actuator acting on joint `id`: position-like (affine bias) or motor-like (no bias).
fn find_drive(model: &MjModel, id: usize) -> Drive {
    for a in 0..model.ffi().nu as usize {
        if model.actuator_trntype()[a] != mjtTrn::mjTRN_JOINT
            || model.actuator_trnid()[a][0] as usize != id
        {
            continue;
        }
        let gain = model.actuator_gaintype()[a];
        let bias = model.actuator_biastype()[a];
        if gain == mjtGain::mjGAIN_FIXED && bias == mjtBias::mjBIAS_AFFINE {
            return Drive::Position { actuator: a };
        }
        if gain == mjtGain::mjGAIN_FIXED && bias == mjtBias::mjBIAS_NONE {
            let gear = model.actuator_gear()[a][0] * model.actuator_gainprm()[a][0];
            return Drive::Motor { actuator: a, gear };
        }
    }
    Drive::Applied
}

fn model_torque_limit(model: &MjModel, j: &JointIndex) -> Option<f64> {
    let act = match j.drive {
        Drive::Position { actuator } | Drive::Motor { actuator, .. } => Some(actuator),
        Drive::Applied => None,
    };
    if let Some(a) = act {
        if model.actuator_forcelimited()[a] {
            let r = model.actuator_forcerange()[a];
            return Some(r[0].abs().max(r[1].abs()));
        }
        if let Drive::Motor { gear, .. } = j.drive
            && model.actuator_ctrllimited()[a]
        {
            let r = model.actuator_ctrlrange()[a];
            return Some(r[0].abs().max(r[1].abs()) * gear.abs());
        }
    }
    if model.jnt_actfrclimited()[j.id] {
        let r = model.jnt_actfrcrange()[j.id];
        return Some(r[0].abs().max(r[1].abs()));
    }
    None
}

/// Makes the model agree with the config: a position actuator gets the config's gains and effort
/// limit; a motor gets its ctrl range set to the effort limit (the env clips too) and, like a
/// joint without actuator, its damping as MuJoCo joint damping.
fn configure_drive(model: &mut MjModel, j: &JointIndex) {
    match j.drive {
        Drive::Position { actuator: a } => {
            // SAFETY: plain numeric parameters of an existing actuator; no sizes change.
            unsafe {
                let g = &mut model.actuator_gainprm_mut()[a];
                g[0] = j.kp;
            }
            let b = &mut model.actuator_biasprm_mut()[a];
            b[0] = 0.0;
            b[1] = -j.kp;
            b[2] = -j.kd;
            if j.torque_limit.is_finite() {
                model.actuator_forcelimited_mut()[a] = true;
                model.actuator_forcerange_mut()[a] = [-j.torque_limit, j.torque_limit];
            }
            model.actuator_ctrllimited_mut()[a] = false;
        }
        Drive::Motor { actuator: a, gear } => {
            if j.torque_limit.is_finite() {
                let c = j.torque_limit / gear.abs();
                model.actuator_ctrllimited_mut()[a] = true;
                model.actuator_ctrlrange_mut()[a] = [-c, c];
            }
            model.dof_damping_mut()[j.dof] = j.kd;
        }
        // Explicit damping kd·q̇ at a 5 ms step is unstable for stiff, light joints; as joint
        // damping MuJoCo integrates it implicitly (implicitfast), so the env applies only kp.
        Drive::Applied => model.dof_damping_mut()[j.dof] = j.kd,
    }
}

//! The env's left–right mirror maps ([`Mirror`]), derived from the robot's own kinematics.
//!
//! Nothing about the robot's symmetry is written by hand: at the default pose, forward
//! kinematics gives every joint's anchor and axis in the world. Reflecting the anchor through the
//! base's sagittal (x–z) plane finds the joint's partner (itself for a joint on the midline), and
//! the reflected axis — a rotation axis is a pseudovector, so `(x, y, z) → (−x, y, −z)` — says
//! whether the partner turns the same way (pitch joints) or the opposite way (roll and yaw
//! joints). Feet pair the same way, by their bodies' positions. A robot that is not symmetric at
//! its default pose has no mirror (the reason says which joint or foot lacks a partner).
//!
//! The observation maps follow the layouts in [`crate::observations`]; a test there checks them
//! against mirrored MuJoCo states.

use std::collections::BTreeMap;
use std::sync::Arc;

use dppo_vecenv::{Mirror, SignedPermutation};
use mujoco_rs::prelude::*;

use crate::config::EnvConfig;
use crate::observations::{GROUPS, HISTORY_LEN, ObsLayout, group};
use crate::robot::RobotIndex;

/// Distance (m) within which a reflected anchor must meet its partner's.
const POSITION_TOLERANCE: f64 = 5e-3;
/// `|cos|` above which a reflected axis counts as parallel to its partner's.
const AXIS_TOLERANCE: f64 = 0.999;

/// The mirror maps of the env, or why the robot or gait has none.
pub fn env_mirror(
    model: &Arc<MjModel>,
    index: &RobotIndex,
    cfg: &EnvConfig,
) -> Result<Mirror, String> {
    let (joints, feet) = robot_mirror(model, index)?;
    let clock = clock_sign(&cfg.gait.leg_offsets, &feet)?;
    let layout = ObsLayout {
        joints: index.joints.len(),
        feet: index.feet.len(),
        dots: cfg.scan.num_x * cfg.scan.num_y,
    };
    let proprio = proprio_map(&joints, clock);
    let scan = scan_map(cfg.scan.num_x, cfg.scan.num_y);
    let maps = [
        proprio.clone(),
        proprio.repeat(HISTORY_LEN),
        scan.clone(),
        scan,
        privileged_map(&joints, &feet),
    ];
    debug_assert_eq!(maps[group::PRIVILEGED].len(), layout.privileged());
    let mut actions = joints;
    if cfg.gait.phase_rate_action.is_some() {
        // The clock's rate is the same for both legs: a mirrored robot keeps it.
        actions.append(&SignedPermutation::identity(1));
    }
    let mirror = Mirror {
        groups: GROUPS
            .iter()
            .zip(maps)
            .map(|(n, m)| (n.to_string(), m))
            .collect::<BTreeMap<_, _>>(),
        actions,
    };
    mirror.validate()?;
    Ok(mirror)
}

/// Signed permutations of the actuated joints (policy order) and of the feet.
fn robot_mirror(
    model: &Arc<MjModel>,
    index: &RobotIndex,
) -> Result<(SignedPermutation, SignedPermutation), String> {
    let mut data = MjData::new(model.clone());
    for j in index.joints.iter().chain(&index.held) {
        data.qpos_mut()[j.qpos] = j.default;
    }
    // The base faces +x: reflecting across world y is reflecting across the sagittal plane.
    data.qpos_mut()[index.base_qpos + 3..index.base_qpos + 7]
        .copy_from_slice(&[1.0, 0.0, 0.0, 0.0]);
    data.kinematics();
    let base = data.xpos()[index.base_body];
    let reflect = |p: [f64; 3]| [p[0], 2.0 * base[1] - p[1], p[2]];
    let dist = |a: [f64; 3], b: [f64; 3]| {
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    };
    let name = |id: usize| {
        model
            .id_to_name(MjtObjBase::mjOBJ_JOINT, id)
            .unwrap_or("?")
            .to_string()
    };

    let mut joints = SignedPermutation::identity(index.joints.len());
    for (i, j) in index.joints.iter().enumerate() {
        let anchor = reflect(data.xanchor()[j.id]);
        let a = data.xaxis()[j.id];
        let axis = [-a[0], a[1], -a[2]];
        let partner = index.joints.iter().enumerate().find_map(|(k, o)| {
            let b = data.xaxis()[o.id];
            let cos = axis[0] * b[0] + axis[1] * b[1] + axis[2] * b[2];
            (dist(anchor, data.xanchor()[o.id]) < POSITION_TOLERANCE && cos.abs() > AXIS_TOLERANCE)
                .then_some((k, cos.signum() as f32))
        });
        let (k, sign) = partner.ok_or_else(|| {
            format!(
                "joint `{}` has no mirror partner at its reflected anchor and axis (default pose)",
                name(j.id)
            )
        })?;
        joints.src[i] = k;
        joints.sign[i] = sign;
    }

    let mut feet = SignedPermutation::identity(index.feet.len());
    for (i, f) in index.feet.iter().enumerate() {
        let p = reflect(data.xpos()[f.body]);
        let k = index
            .feet
            .iter()
            .position(|o| dist(p, data.xpos()[o.body]) < POSITION_TOLERANCE)
            .ok_or_else(|| {
                let body = model
                    .id_to_name(MjtObjBase::mjOBJ_BODY, f.body)
                    .unwrap_or("?");
                format!("foot `{body}` has no mirror partner at its reflected position")
            })?;
        feet.src[i] = k;
    }
    Ok((joints, feet))
}

/// How `sin 2πφ, cos 2πφ` change under the mirror: the mirrored robot's leg `k` moves as leg
/// `src[k]` did, so its clock runs ahead by `δ = offset[src[k]] − offset[k]`, which must be the
/// same for every leg and a multiple of half a cycle (`+1` for δ = 0, `−1` for δ = ½).
fn clock_sign(offsets: &[f64], feet: &SignedPermutation) -> Result<f32, String> {
    if offsets.len() != feet.len() {
        return Err(format!(
            "the gait has {} leg offsets for {} feet",
            offsets.len(),
            feet.len()
        ));
    }
    let shifts: Vec<f64> = (0..feet.len())
        .map(|k| (offsets[feet.src[k]] - offsets[k]).rem_euclid(1.0))
        .collect();
    let near = |x: f64, y: f64| (x - y).abs() < 1e-9 || (x - y).abs() > 1.0 - 1e-9;
    if shifts.iter().all(|&d| near(d, 0.0)) {
        Ok(1.0)
    } else if shifts.iter().all(|&d| near(d, 0.5)) {
        Ok(-1.0)
    } else {
        Err(format!(
            "the gait's leg offsets {offsets:?} are not mirror-symmetric (mirrored legs must be \
             in phase or half a cycle apart)"
        ))
    }
}

/// Signs of a vector `(x, y, z)`: a lateral (`y`) component flips.
const VECTOR: [f32; 3] = [1.0, -1.0, 1.0];
/// Signs of an angular velocity (a pseudovector): `x` and `z` flip.
const PSEUDOVECTOR: [f32; 3] = [-1.0, 1.0, -1.0];
/// Signs of a planar velocity command `(vx, vy, ωz)`.
const PLANAR_COMMAND: [f32; 3] = [1.0, -1.0, -1.0];

fn signs(s: &[f32]) -> SignedPermutation {
    SignedPermutation {
        src: (0..s.len()).collect(),
        sign: s.to_vec(),
    }
}

fn unsigned(p: &SignedPermutation) -> SignedPermutation {
    SignedPermutation {
        src: p.src.clone(),
        sign: vec![1.0; p.len()],
    }
}

/// The `proprio` frame (see [`crate::observations`]).
fn proprio_map(joints: &SignedPermutation, clock: f32) -> SignedPermutation {
    let mut m = signs(&PSEUDOVECTOR); // angular velocity
    m.append(&signs(&VECTOR)); // gravity
    m.append(&signs(&PLANAR_COMMAND)); // command
    m.append(joints); // q − q_default
    m.append(joints); // q̇
    m.append(joints); // last action
    m.append(&signs(&PLANAR_COMMAND)); // gait-cycle average velocity
    m.append(&signs(&[clock, clock, 1.0, 1.0])); // sin, cos, swing ratio, cycle time
    m
}

/// The scan grid: dot `(ix, iy)` trades places with `(ix, ny − 1 − iy)` (the grid is centred
/// across the heading).
fn scan_map(nx: usize, ny: usize) -> SignedPermutation {
    let mut m = SignedPermutation::identity(nx * ny);
    for iy in 0..ny {
        for ix in 0..nx {
            m.src[iy * nx + ix] = (ny - 1 - iy) * nx + ix;
        }
    }
    m
}

/// The `privileged` group (see [`crate::observations`]).
fn privileged_map(joints: &SignedPermutation, feet: &SignedPermutation) -> SignedPermutation {
    let mut m = signs(&VECTOR); // base linear velocity
    m.append(&signs(&[1.0, 1.0])); // friction, added mass
    m.append(&unsigned(joints)); // motor strength (a gain: no sign)
    m.append(feet); // contact force per foot
    m.append(&signs(&[1.0, -1.0, 1.0, 1.0])); // push x, y; time since push; base height
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clock_of_an_alternating_gait_moves_half_a_cycle() {
        let swap = SignedPermutation {
            src: vec![1, 0],
            sign: vec![1.0; 2],
        };
        assert_eq!(clock_sign(&[0.0, 0.5], &swap), Ok(-1.0));
        assert_eq!(clock_sign(&[0.0, 0.0], &swap), Ok(1.0));
        assert!(clock_sign(&[0.0, 0.3], &swap).is_err());
        assert!(clock_sign(&[0.0], &swap).is_err());
    }

    #[test]
    fn scan_rows_trade_places_across_the_heading() {
        let m = scan_map(3, 2);
        assert_eq!(m.src, vec![3, 4, 5, 0, 1, 2]);
        m.validate().unwrap();
        assert_eq!(scan_map(2, 3).src, vec![4, 5, 2, 3, 0, 1]);
    }
}

//! The env's mirror maps describe what MuJoCo does: a robot started in the mirror image of
//! another and driven by the mirrored actions stays its mirror image, and the maps turn the one's
//! observations into the other's.

mod common;

use dppo_locomotion::observations::group;
use dppo_vecenv::VecEnv;

#[test]
fn the_default_robot_pairs_its_legs_and_arms() {
    let env = common::env(common::quiet_config(1), &common::flat_terrain(), 0);
    let m = env
        .spec()
        .mirror
        .as_ref()
        .expect("the default robot is symmetric");
    let names = [
        ("hip_roll", -1.0),
        ("hip_pitch", 1.0),
        ("hip_yaw", -1.0),
        ("knee_pitch", 1.0),
        ("ankle_pitch", 1.0),
        ("ankle_roll", -1.0),
    ];
    // Policy order: left leg (6), right leg (6), left arm (3), right arm (3).
    for (k, (joint, sign)) in names.iter().enumerate() {
        assert_eq!(m.actions.src[k], k + 6, "{joint}_l ↔ {joint}_r");
        assert_eq!(m.actions.src[k + 6], k, "{joint}_r ↔ {joint}_l");
        assert_eq!(m.actions.sign[k], *sign as f32, "{joint}");
    }
    // shoulder pitch, shoulder roll, elbow pitch
    for (k, sign) in [1.0, -1.0, 1.0].iter().enumerate() {
        assert_eq!(m.actions.src[12 + k], 15 + k);
        assert_eq!(m.actions.sign[12 + k], *sign as f32);
    }
    for g in &env.spec().obs_groups {
        assert_eq!(m.group(&g.name).unwrap().len(), g.dim, "{}", g.name);
    }
}

/// Mirrors the MuJoCo state of env `from` into env `to` (same spot, reflected across the
/// vertical plane through the base along x).
fn mirror_state(env: &mut dppo_locomotion::LocomotionEnv, from: usize, to: usize) {
    let m = env.spec().mirror.clone().unwrap();
    let index = &env.world().index;
    let joints: Vec<(usize, usize)> = index.joints.iter().map(|j| (j.qpos, j.dof)).collect();
    let (bq, bd) = (index.base_qpos, index.base_dof);
    let (qpos, qvel, qacc) = {
        let d = env.envs()[from].data();
        (
            d.qpos().to_vec(),
            d.qvel().to_vec(),
            d.qacc_warmstart().to_vec(),
        )
    };
    let data = env.envs_mut()[to].data_mut();
    let (mut q, mut v) = (qpos.clone(), qvel.clone());
    // The solver's warm start too, so that both solve from mirrored guesses.
    let mut w = qacc.clone();
    // Base: position kept (the plane passes through it), quaternion (w, x, y, z) → (w, −x, y, −z),
    // linear velocity (x, −y, z), angular velocity (−x, y, −z).
    for (k, s) in [(4, -1.0), (6, -1.0)] {
        q[bq + k] *= s;
    }
    v[bd + 1] = -qvel[bd + 1];
    v[bd + 3] = -qvel[bd + 3];
    v[bd + 5] = -qvel[bd + 5];
    for k in [1, 3, 5] {
        w[bd + k] = -qacc[bd + k];
    }
    for (i, &(qa, da)) in joints.iter().enumerate() {
        let (qs, ds) = joints[m.actions.src[i]];
        q[qa] = m.actions.sign[i] as f64 * qpos[qs];
        v[da] = m.actions.sign[i] as f64 * qvel[ds];
        w[da] = m.actions.sign[i] as f64 * qacc[ds];
    }
    data.qacc_warmstart_mut().copy_from_slice(&w);
    data.qpos_mut().copy_from_slice(&q);
    data.qvel_mut().copy_from_slice(&v);
}

#[test]
fn a_mirrored_robot_moves_as_the_mirror_image() {
    let mut env = common::env(common::quiet_config(2), &common::flat_terrain(), 3);
    env.reset();
    // Put env 1 at env 0's spot, as its mirror image.
    let p0 = env.envs()[0].data().qpos()[..3].to_vec();
    env.envs_mut()[1].data_mut().qpos_mut()[..3].copy_from_slice(&p0);
    mirror_state(&mut env, 0, 1);
    let m = env.spec().mirror.clone().unwrap();
    let mut lcg = 12345u64;
    let mut worst_relative = 0.0f32;
    for step in 0..25 {
        // A deterministic action without symmetry for env 0, its mirror image for env 1.
        let a0: Vec<f32> = (0..18)
            .map(|_| {
                lcg = lcg
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((lcg >> 33) as f32 / (1u64 << 31) as f32 - 0.5) * 0.6
            })
            .collect();
        let mut a1 = vec![0.0; 18];
        m.actions.apply(&a0, &mut a1);
        let actions: Vec<f32> = a0.iter().chain(&a1).copied().collect();
        let out = env.step(&actions);
        assert!(out.episodes.is_empty(), "no episode ends in half a second");
        // What is a function of the MuJoCo state and the action: proprio's angular velocity,
        // gravity, q, q̇ and last action; privileged's base velocity and height (the command,
        // gait clock and velocity average are each env's own).
        let mut errors = Vec::new();
        for (g, parts) in [
            (
                group::PROPRIO,
                (0..6).chain(9..9 + 3 * 18).collect::<Vec<_>>(),
            ),
            (group::PRIVILEGED, vec![0, 1, 2, 28]),
        ] {
            let d = out.obs.dims[g];
            let (row0, row1) = out.obs.buffers[g][..2 * d].split_at(d);
            let mut mirrored = vec![0.0; d];
            m.group(&out.obs.names[g])
                .unwrap()
                .apply(row0, &mut mirrored);
            errors.extend(
                parts
                    .iter()
                    .map(|&i| (mirrored[i] - row1[i], row1[i], g, i)),
            );
        }
        let err = errors.iter().map(|e| e.0 * e.0).sum::<f32>().sqrt();
        let size = errors.iter().map(|e| e.1 * e.1).sum::<f32>().sqrt();
        if step < 2 {
            // In the air, before the feet land, the two are mirror images to solver precision;
            // any wrong pairing or sign would be off by the size of the value itself.
            for &(e, v, g, i) in &errors {
                assert!(
                    e.abs() < 1e-3,
                    "step {step}, group {g}, value {i}: {v} off by {e}"
                );
            }
        }
        worst_relative = worst_relative.max(err / size);
    }
    // After touchdown the sub-millimetre asymmetries of the model (and contact impacts) let the
    // two drift apart, but only slightly.
    assert!(worst_relative < 0.15, "relative error {worst_relative}");
}

//! The depth camera in the MuJoCo scene: with a leg lifted into view, the self-occlusion filter
//! removes every point on the robot and keeps every terrain pixel outside the links' boxes, and
//! the elevation map built from the frame holds the ground only.

mod common;

use dppo_locomotion::depth::{DepthCamera, DepthFrame};
use dppo_locomotion::robot::RobotIndex;
use dppo_perception::{DepthCameraConfig, ElevationMap, ElevationMapConfig};
use dppo_vecenv::VecEnv;
use mujoco_rs::prelude::MjModel;

/// The default camera without range noise or dropout, so that two captures can be compared.
fn noiseless_camera(model: &MjModel, index: &RobotIndex) -> DepthCamera {
    let cfg = DepthCameraConfig {
        alpha_d: 0.0,
        dropout: 0.0,
        ..Default::default()
    };
    DepthCamera::new(cfg, model, index, 0).unwrap()
}

/// The pixels of `raw` (an unfiltered frame) that hit the ground outside `mask`: what the
/// filtered frame must keep.
fn ground_outside(raw: &DepthFrame, mask: &[bool]) -> Vec<usize> {
    raw.pixels
        .iter()
        .zip(&raw.from_robot)
        .filter(|&(&p, &r)| !r && !mask[p])
        .map(|(&p, _)| p)
        .collect()
}

#[test]
fn the_filter_drops_the_legs_and_keeps_the_ground() {
    let mut env = common::env(common::quiet_config(1), &common::flat_terrain(), 2);
    env.reset();
    let index = env.world().index.clone();
    let model = env.envs()[0].data().model().clone();
    let mut cam = noiseless_camera(&model, &index);
    // Left leg swung forward and folded, as in a high step: thigh and shank in front of the
    // torso, in the camera's view.
    let data = env.envs_mut()[0].data_mut();
    for (name, q) in [("hip_pitch_l_joint", -1.3), ("knee_pitch_l_joint", 1.0)] {
        let j = index
            .joints
            .iter()
            .find(|j| {
                model.id_to_name(mujoco_rs::prelude::MjtObjBase::mjOBJ_JOINT, j.id) == Some(name)
            })
            .unwrap();
        data.qpos_mut()[j.qpos] = q;
    }
    data.forward();
    let field = env.world().terrain.field().clone();
    let ground = field.height_at(0.0, 0.0);
    let data = env.envs_mut()[0].data_mut();

    let raw = cam.capture(data, &field, false);
    let on_robot = raw.from_robot.iter().filter(|&&r| r).count();
    assert!(on_robot > 20, "the leg is in view ({on_robot} pixels)");
    let filtered = cam.capture(data, &field, true);
    assert!(
        filtered.from_robot.iter().all(|&r| !r),
        "no robot point survives the filter"
    );
    assert!(filtered.occluded > 0);
    // Every terrain pixel outside the boxes is kept, and only those.
    let mask = cam.occlusion_mask().to_vec();
    let want = ground_outside(&raw, &mask);
    assert_eq!(filtered.pixels, want);
    assert!(
        filtered.points.len() > raw.points.len() / 3,
        "{} of {} pixels kept",
        filtered.points.len(),
        raw.points.len()
    );

    // The map from the filtered frame is the flat ground; from the raw one it holds the leg.
    let base = data.qpos();
    let mut map = ElevationMap::new(ElevationMapConfig::default(), base[0], base[1]).unwrap();
    let mut var = Vec::new();
    let s = filtered.sensor.map(|v| v as f32);
    map.integrate_from_sensor(&filtered.points, s, 1e-4, &mut var);
    let heights: Vec<f32> = filtered
        .points
        .iter()
        .map(|p| map.height_at(p[0] as f64, p[1] as f64))
        .collect();
    let nan = heights.iter().filter(|h| h.is_nan()).count();
    let worst = heights
        .iter()
        .filter(|h| !h.is_nan())
        .map(|&h| (h as f64 - ground).abs())
        .fold(0.0, f64::max);
    assert!(
        worst < 0.01,
        "only ground in the map: off by {worst} (ground {ground}), {nan} NaN"
    );
    let mut raw_map = ElevationMap::new(ElevationMapConfig::default(), base[0], base[1]).unwrap();
    raw_map.integrate_from_sensor(&raw.points, s, 1e-4, &mut var);
    let top = raw
        .points
        .iter()
        .map(|p| raw_map.height_at(p[0] as f64, p[1] as f64))
        .fold(f32::NEG_INFINITY, f32::max);
    assert!(
        top as f64 > ground + 0.1,
        "unfiltered, the leg is in the map ({top})"
    );
}

/// What lets the filtered capture skip the robot's own rays: over random joint angles, every
/// pixel whose ray hits a link lies inside the filter's mask, and the filtered frame keeps
/// exactly the unmasked ground pixels of the unfiltered one (whose robot rays are cast).
#[test]
fn every_pixel_that_sees_the_robot_is_masked_whatever_the_pose() {
    use rand::{Rng, SeedableRng};
    let mut env = common::env(common::quiet_config(1), &common::flat_terrain(), 3);
    env.reset();
    let index = env.world().index.clone();
    let model = env.envs()[0].data().model().clone();
    let mut cam = noiseless_camera(&model, &index);
    let field = env.world().terrain.field().clone();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let (mut seen, mut kept) = (0, 0);
    for _ in 0..60 {
        let data = env.envs_mut()[0].data_mut();
        for j in &index.joints {
            let [lo, hi] = j.range;
            data.qpos_mut()[j.qpos] = rng.random_range(lo.max(-2.5)..hi.min(2.5));
        }
        data.forward();
        let filtered = cam.capture(data, &field, true);
        let mask = cam.occlusion_mask().to_vec();
        let raw = cam.capture(data, &field, false);
        for (&p, &r) in raw.pixels.iter().zip(&raw.from_robot) {
            if r {
                assert!(mask[p], "pixel {p} sees the robot outside the mask");
                seen += 1;
            }
        }
        let want = ground_outside(&raw, &mask);
        assert_eq!(filtered.pixels, want);
        kept += want.len();
    }
    assert!(seen > 1000, "the links come into view ({seen} pixels)");
    assert!(kept > 10_000, "{kept} ground pixels kept");
}

/// With `env.perception.source = "elevation-map"`, the student's `scan` is read from the map
/// each robot fuses from its camera: after half a second standing on stairs, the dots the
/// camera has seen (ahead of the robot) agree with `scan_clean` to a few centimetres.
#[test]
fn the_elevation_map_scan_matches_the_terrain_the_camera_has_seen() {
    use dppo_locomotion::config::ScanSource;
    let mut cfg = common::quiet_config(2);
    cfg.perception.source = ScanSource::ElevationMap;
    let terrain = dppo_terrain::TerrainConfig {
        types: vec![dppo_terrain::TerrainType::StairsUp],
        ..common::flat_terrain()
    };
    let mut env = common::env(cfg, &terrain, 5);
    env.reset();
    let actions = vec![0.0; 2 * env.spec().action_dim];
    for _ in 0..25 {
        let out = env.step(&actions);
        assert!(!out.terminated.iter().any(|t| *t), "standing still");
    }
    let local = env.world().grid.local().to_vec();
    let obs = env.observations().clone();
    // The noise model is off (`quiet_config`): any difference from `scan_clean` is the map's.
    let (mut seen, mut close, mut stepped, mut differ) = (0, 0, 0, 0);
    for e in 0..2 {
        let clean = obs.row("scan_clean", e).unwrap();
        let scan = obs.row("scan", e).unwrap();
        for ((p, c), s) in local.iter().zip(clean).zip(scan) {
            differ += ((c - s).abs() > 1e-4) as usize;
            if (0.4..=1.0).contains(&p[0]) && p[1].abs() <= 0.4 {
                seen += 1;
                close += ((c - s).abs() < 0.03) as usize;
            }
        }
        let (lo, hi) = clean
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        stepped += (hi - lo > 0.05) as usize;
    }
    assert!(stepped > 0, "the scan patch holds a step");
    assert!(
        differ > 100,
        "the scan is the map's, not the clean heights ({differ} dots differ)"
    );
    assert!(
        close as f64 >= 0.9 * seen as f64,
        "{close} of {seen} dots ahead within 3 cm"
    );
}

/// With a localisation error, the cloud lands where the robot believes it is: on flat ground the
/// frame's mean height moves by about the error each frame; without one it stays on the ground.
#[test]
fn a_pose_error_moves_the_cloud() {
    let mut env = common::env(common::quiet_config(1), &common::flat_terrain(), 2);
    env.reset();
    let index = env.world().index.clone();
    let model = env.envs()[0].data().model().clone();
    let field = env.world().terrain.field().clone();
    let ground = field.height_at(0.0, 0.0);
    let mut spread = |pose_position_std: f64| {
        let cfg = DepthCameraConfig {
            alpha_d: 0.0,
            dropout: 0.0,
            pose_position_std,
            ..Default::default()
        };
        let mut cam = DepthCamera::new(cfg, &model, &index, 7).unwrap();
        let data = env.envs_mut()[0].data_mut();
        let offsets: Vec<f64> = (0..20)
            .map(|_| {
                let f = cam.capture(data, &field, true);
                let ground_pts: Vec<f64> = f.points.iter().map(|p| p[2] as f64 - ground).collect();
                ground_pts.iter().sum::<f64>() / ground_pts.len() as f64
            })
            .collect();
        (offsets.iter().map(|o| o * o).sum::<f64>() / offsets.len() as f64).sqrt()
    };
    let clean = spread(0.0);
    let noisy = spread(0.05);
    assert!(clean < 2e-3, "{clean}");
    assert!(noisy > 0.025 && noisy < 0.1, "{noisy}");
}

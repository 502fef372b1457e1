//! Domain randomisation: the model variants carry the drawn friction and mass, and envs use them.

mod common;

use dppo_locomotion::EnvConfig;
use dppo_vecenv::VecEnv;

#[test]
fn model_variants_carry_friction_and_mass_in_range() {
    let cfg = EnvConfig {
        num_envs: 16,
        ..Default::default()
    };
    let dr = cfg.domain_rand.clone();
    let mut env = common::env(cfg, &common::flat_terrain(), 9);
    env.reset();
    let world = env.world();
    assert_eq!(world.variants.len(), dr.num_variants);
    let base = world.index.base_body;
    let nominal = 27.7717;
    let mut frictions = Vec::new();
    for v in &world.variants {
        assert!((dr.friction[0]..=dr.friction[1]).contains(&v.friction));
        assert!((dr.added_mass[0]..=dr.added_mass[1]).contains(&v.added_mass));
        assert!(v.model.geom_friction().iter().all(|f| f[0] == v.friction));
        assert!((v.model.body_mass()[base] - nominal - v.added_mass).abs() < 1e-9);
        frictions.push(v.friction);
    }
    frictions.dedup();
    assert!(frictions.len() > 1, "variants differ");
    // Every env simulates with the variant it drew, and reports it to the critic.
    for (i, e) in env.envs().iter().enumerate() {
        let v = &world.variants[e.draw().variant];
        assert_eq!(
            e.data().model().body_mass()[base],
            v.model.body_mass()[base]
        );
        let privileged = env.observations().row("privileged", i).unwrap();
        assert!((privileged[3] as f64 - v.friction).abs() < 1e-6);
        assert!((privileged[4] as f64 - v.added_mass).abs() < 1e-6);
    }
}

/// The base's centre of mass and the PD gains are model variants too: each variant's base
/// `ipos` is the nominal one plus its drawn offset, its position actuators' stiffness and
/// damping are the robot's times its drawn scale, and an env that draws a variant at reset
/// simulates with exactly those values.
#[test]
fn model_variants_carry_the_centre_of_mass_and_the_gains() {
    let mut cfg = EnvConfig {
        num_envs: 8,
        ..Default::default()
    };
    cfg.domain_rand.com_offset = [[-0.05, 0.05], [-0.03, 0.03], [0.0, 0.0]];
    cfg.domain_rand.pd_gain_scale = [0.8, 1.2];
    let dr = cfg.domain_rand.clone();
    let nominal = {
        let mut c = cfg.clone();
        c.domain_rand.enabled = false;
        common::env(c, &common::flat_terrain(), 9)
    };
    let mut env = common::env(cfg, &common::flat_terrain(), 9);
    env.reset();
    let world = env.world();
    let m0 = &nominal.world().variants[0].model;
    let base = world.index.base_body;
    let mut scales = Vec::new();
    for v in &world.variants {
        for k in 0..3 {
            let [lo, hi] = dr.com_offset[k];
            assert!((lo..=hi).contains(&v.com_offset[k]));
            let want = m0.body_ipos()[base][k] + v.com_offset[k];
            assert!((v.model.body_ipos()[base][k] - want).abs() < 1e-12);
        }
        assert!((0.8..=1.2).contains(&v.pd_gain_scale));
        for j in &world.index.joints {
            let dppo_locomotion::robot::Drive::Position { actuator: a } = j.drive else {
                panic!("the default robot has position actuators");
            };
            let s = v.pd_gain_scale;
            assert!(
                (v.model.actuator_gainprm()[a][0] - s * m0.actuator_gainprm()[a][0]).abs() < 1e-9
            );
            assert!(
                (v.model.actuator_biasprm()[a][1] - s * m0.actuator_biasprm()[a][1]).abs() < 1e-9
            );
            assert!(
                (v.model.actuator_biasprm()[a][2] - s * m0.actuator_biasprm()[a][2]).abs() < 1e-9
            );
        }
        scales.push(v.pd_gain_scale);
    }
    scales.dedup();
    assert!(scales.len() > 1, "variants differ");
    for e in env.envs() {
        let v = &world.variants[e.draw().variant];
        assert_eq!(
            e.data().model().body_ipos()[base],
            v.model.body_ipos()[base]
        );
        let a = match world.index.joints[0].drive {
            dppo_locomotion::robot::Drive::Position { actuator } => actuator,
            _ => unreachable!(),
        };
        assert_eq!(
            e.data().model().actuator_gainprm()[a],
            v.model.actuator_gainprm()[a]
        );
    }
}

/// A fixed push (`push_direction = "forward"`, one per episode) changes the base's planar
/// velocity by exactly `push_vel_xy` along the robot's heading at the drawn time, once.
#[test]
fn a_forward_push_changes_the_velocity_along_the_heading_once() {
    let mut cfg = common::quiet_config(1);
    cfg.domain_rand.enabled = true;
    cfg.domain_rand.num_variants = 1;
    cfg.domain_rand.friction = [1.0, 1.0];
    cfg.domain_rand.added_mass = [0.0, 0.0];
    cfg.domain_rand.motor_strength = [1.0, 1.0];
    cfg.domain_rand.action_latency_steps = [0, 0];
    cfg.domain_rand.push_interval_s = [0.1, 0.1];
    cfg.domain_rand.push_vel_xy = 1.0;
    cfg.domain_rand.push_direction = dppo_locomotion::config::PushDirection::Forward;
    cfg.domain_rand.max_pushes = 1;
    let mut env = common::env(cfg, &common::flat_terrain(), 4);
    env.reset();
    let a_n = env.spec().action_dim;
    let zero = vec![0.0f32; a_n];
    let priv_push = |env: &dppo_locomotion::LocomotionEnv| {
        let p = env.observations().row("privileged", 0).unwrap();
        // last push velocity x, y: the 3rd- and 2nd-to-last values before time and height.
        let n = p.len();
        [p[n - 4], p[n - 3]]
    };
    let mut pushes = Vec::new();
    let mut last = [0.0f32; 2];
    for _ in 0..40 {
        if !env.step(&zero).episodes.is_empty() {
            break;
        }
        let p = priv_push(&env);
        if p != last {
            // The base's yaw right after the push (one step cannot turn it far).
            pushes.push((p, env.envs()[0].probe(env.world()).rpy[2] as f32));
            last = p;
        }
    }
    assert_eq!(pushes.len(), 1, "{pushes:?}");
    let ([x, y], yaw) = pushes[0];
    assert!(
        (x - yaw.cos()).abs() < 0.05 && (y - yaw.sin()).abs() < 0.05,
        "{pushes:?} yaw {yaw}"
    );
    assert!(((x * x + y * y).sqrt() - 1.0).abs() < 1e-5, "{pushes:?}");
}

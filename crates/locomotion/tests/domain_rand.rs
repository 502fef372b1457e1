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

/// An env config with randomisation on but every range at its nominal value, so a test
/// changes one thing.
fn fixed_config(num_envs: usize) -> EnvConfig {
    let mut cfg = common::quiet_config(num_envs);
    let dr = &mut cfg.domain_rand;
    dr.enabled = true;
    dr.friction = [1.0, 1.0];
    dr.added_mass = [0.0, 0.0];
    dr.motor_strength = [1.0, 1.0];
    dr.action_latency_steps = [0, 0];
    dr.push_interval_s = [1e6, 1e6];
    cfg
}

/// Joint friction loss, joint damping and armature (per driven joint) and link masses (per
/// body) are model variants: each differs from the robot's as its range asks, and an env
/// simulates with the variant it drew at reset.
#[test]
fn model_variants_carry_joint_friction_damping_armature_and_link_masses() {
    let mut cfg = fixed_config(6);
    cfg.domain_rand.num_variants = 4;
    cfg.domain_rand.joint_friction_loss = [0.1, 0.5];
    cfg.domain_rand.joint_damping = [0.2, 1.0];
    cfg.domain_rand.armature_scale = [1.0, 1.05];
    cfg.domain_rand.link_mass_scale = [0.9, 1.1];
    let nominal = common::env(common::quiet_config(1), &common::flat_terrain(), 9);
    let m0 = nominal.world().variants[0].model.clone();
    let mut env = common::env(cfg, &common::flat_terrain(), 9);
    env.reset();
    let world = env.world();
    for v in &world.variants {
        let m = &v.model;
        for j in &world.index.joints {
            let d = j.dof;
            let fl = m.dof_frictionloss()[d] - m0.dof_frictionloss()[d];
            assert!(
                (0.1 - 1e-12..=0.5 + 1e-12).contains(&fl),
                "friction loss {fl}"
            );
            let damping = m.dof_damping()[d] - m0.dof_damping()[d];
            assert!(
                (0.2 - 1e-12..=1.0 + 1e-12).contains(&damping),
                "damping {damping}"
            );
            let armature = m.dof_armature()[d] / m0.dof_armature()[d];
            assert!(
                (1.0 - 1e-12..=1.05 + 1e-12).contains(&armature),
                "armature ×{armature}"
            );
        }
        for b in 1..m.body_mass().len() {
            if m0.body_mass()[b] == 0.0 {
                continue;
            }
            let s = m.body_mass()[b] / m0.body_mass()[b];
            assert!(
                (0.9 - 1e-12..=1.1 + 1e-12).contains(&s),
                "body {b} mass ×{s}"
            );
            let si = m.body_inertia()[b][0] / m0.body_inertia()[b][0];
            assert!((si - s).abs() < 1e-9, "inertia scales with the mass");
        }
    }
    for e in env.envs() {
        let v = &world.variants[e.draw().variant];
        assert_eq!(
            e.data().model().dof_frictionloss(),
            v.model.dof_frictionloss()
        );
        assert_eq!(e.data().model().body_mass(), v.model.body_mass());
    }
}

/// An encoder offset is constant through an episode, shifts the observed joint positions (not
/// the simulated ones) by the drawn amount within its bound, and is drawn anew at reset.
#[test]
fn an_encoder_offset_shifts_the_joint_readings_for_an_episode() {
    let mut cfg = fixed_config(1);
    cfg.domain_rand.encoder_offset = 0.05;
    let scale = cfg.observations.dof_pos_scale as f32;
    let mut env = common::env(cfg, &common::flat_terrain(), 3);
    env.reset();
    let q_default = env.world().q_default.clone();
    let index = env.world().index.clone();
    let read = |env: &dppo_locomotion::LocomotionEnv| {
        let e = &env.envs()[0];
        let m = dppo_locomotion::env::measured_state(e.data(), &index);
        let p = env.observations().row("proprio", 0).unwrap();
        (0..q_default.len())
            .map(|i| p[9 + i] / scale - (m.q[i] - q_default[i]) as f32)
            .collect::<Vec<f32>>()
    };
    let first = env.envs()[0].encoder_offset().to_vec();
    assert_eq!(first.len(), q_default.len());
    assert!(first.iter().all(|o| o.abs() <= 0.05) && first.iter().any(|o| o.abs() > 0.005));
    let zero = vec![0.0f32; env.spec().action_dim];
    for _ in 0..3 {
        let seen = read(&env);
        for (s, o) in seen.iter().zip(&first) {
            assert!((*s as f64 - o).abs() < 1e-5, "{s} vs {o}");
        }
        env.step(&zero);
    }
    env.reset();
    let second = env.envs()[0].encoder_offset().to_vec();
    assert_ne!(first, second);
}

/// The initial joint noise moves the joints the default pose's relative jitter cannot: those
/// whose default is 0, within the bound.
#[test]
fn initial_joint_noise_moves_the_starting_pose_within_its_bound() {
    let start = |noise: f64| {
        let mut cfg = fixed_config(4);
        cfg.domain_rand.init_joint_noise = noise;
        let mut env = common::env(cfg, &common::flat_terrain(), 5);
        env.reset();
        let index = env.world().index.clone();
        let q0 = env.world().q_default.clone();
        env.envs()
            .iter()
            .flat_map(|e| {
                let m = dppo_locomotion::env::measured_state(e.data(), &index);
                m.q.iter()
                    .zip(&q0)
                    .filter(|&(_, &d)| d == 0.0)
                    .map(|(&q, _)| q)
                    .collect::<Vec<f64>>()
            })
            .collect::<Vec<f64>>()
    };
    let still = start(0.0);
    assert!(!still.is_empty() && still.iter().all(|&q| q == 0.0));
    let moved = start(0.05);
    assert!(moved.iter().all(|q| q.abs() <= 0.05 + 1e-12));
    assert!(moved.iter().any(|q| q.abs() > 0.005), "{moved:?}");
}

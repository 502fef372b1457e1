//! The simulated world agrees with the env's own bookkeeping: the heightfield MuJoCo collides with
//! is the surface the scan reads; episodes end and restart as reported; runs are reproducible.

mod common;

use dppo_locomotion::{LocomotionEnv, RobotDescription};
use dppo_terrain::{CurriculumConfig, TerrainConfig};
use dppo_vecenv::{EpisodeEnd, VecEnv};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[test]
fn mujoco_heightfield_is_the_surface_the_scan_reads() {
    // The full default terrain: every type at every level.
    let mut env = common::env(common::quiet_config(1), &TerrainConfig::default(), 5);
    env.reset();
    let terrain_geom = env.world().index.terrain_geom;
    let [ex, ey] = env.world().terrain.field().extent();
    let field_max = env.world().terrain.field().max_height();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut probes = Vec::new();
    for _ in 0..3000 {
        probes.push([
            rng.random_range(0.5..ex - 0.5),
            rng.random_range(0.5..ey - 0.5),
        ]);
    }
    let heights: Vec<f64> = probes
        .iter()
        .map(|p| env.world().terrain.field().height_at(p[0], p[1]))
        .collect();
    let data = env.envs_mut()[0].data_mut();
    let top = field_max + 10.0;
    let mut worst: f64 = 0.0;
    for (p, h) in probes.iter().zip(&heights) {
        // Straight down; the robot stands elsewhere, so only the terrain can be hit.
        let (geom, dist) = data.ray(
            &[p[0], p[1], top],
            &[0.0, 0.0, -1.0],
            None,
            true,
            Some(1),
            None,
        );
        assert_eq!(geom, Some(terrain_geom), "ray at {p:?} hit {geom:?}");
        worst = worst.max(((top - dist) - h).abs());
    }
    assert!(
        worst < 1e-4,
        "largest difference between MuJoCo's surface and height_at: {worst} m"
    );
}

fn random_actions(rng: &mut ChaCha8Rng, n: usize, scale: f32) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-scale..scale)).collect()
}

fn rollout(threads: usize, seed: u64, steps: usize) -> (Vec<f32>, Vec<f32>) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let cfg = dppo_locomotion::EnvConfig {
            num_envs: 8,
            ..Default::default()
        };
        let mut env = common::env(cfg, &TerrainConfig::default(), seed);
        env.reset();
        let mut rng = ChaCha8Rng::seed_from_u64(99);
        let (mut obs, mut rew) = (Vec::new(), Vec::new());
        for _ in 0..steps {
            let a = random_actions(&mut rng, 8 * 18, 1.0);
            let out = env.step(&a);
            rew.extend_from_slice(out.rewards);
            for b in &out.obs.buffers {
                obs.extend_from_slice(b);
            }
        }
        (obs, rew)
    })
}

#[test]
fn same_seed_gives_identical_runs_on_one_and_two_threads() {
    let a = rollout(2, 7, 200);
    let b = rollout(2, 7, 200);
    assert!(a == b, "two runs with the same seed and threads differ");
    let c = rollout(1, 7, 200);
    assert!(a == c, "1 and 2 threads differ");
    let d = rollout(2, 8, 20);
    assert!(
        a.1[..d.1.len()] != d.1[..],
        "a different seed gives the same rewards"
    );
}

/// The episode's `fall_tilt`, `fall_height`, `fall_contact` extras.
fn fall_causes(ep: &dppo_vecenv::EpisodeInfo) -> [f64; 3] {
    ["fall_tilt", "fall_height", "fall_contact"].map(|name| {
        ep.extras
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| *v)
            .unwrap_or_else(|| panic!("no {name} in {:?}", ep.extras))
    })
}

/// `env.termination.stall_seconds`: a robot standing at a walking command fails when the
/// first window closes, as a fall does; one standing at a standing command does not.
#[test]
fn standing_at_a_walking_command_stalls_and_fails() {
    let mut cfg = common::quiet_config(2);
    cfg.episode_length_s = 5.0;
    cfg.termination.stall_seconds = 1.0;
    let mut env = common::env(cfg, &common::flat_terrain(), 4);
    env.envs_mut()[0].pin_command(Some([0.5, 0.0, 0.0]));
    env.envs_mut()[1].pin_command(Some([0.0, 0.0, 0.0]));
    env.reset();
    // Zero actions: PD to the default pose, the robot stands.
    let zeros = vec![0.0f32; 2 * 18];
    for step in 1..=50 {
        let out = env.step(&zeros);
        let stall = |ep: &dppo_vecenv::EpisodeInfo| {
            ep.extras.iter().find(|(k, _)| k == "fall_stall").unwrap().1
        };
        if step < 50 {
            assert!(out.terminated.iter().all(|t| !t), "step {step}");
        } else {
            assert_eq!(
                out.terminated,
                &[true, false],
                "the 1 s window closes at step 50"
            );
            assert_eq!(out.episodes.len(), 1);
            assert_eq!(out.episodes[0].end, EpisodeEnd::Terminated);
            assert_eq!(stall(&out.episodes[0]), 1.0);
            assert_eq!(fall_causes(&out.episodes[0]), [0.0; 3]);
        }
    }
}

#[test]
fn time_outs_and_falls_are_reported_apart() {
    let mut cfg = common::quiet_config(4);
    cfg.episode_length_s = 0.5;
    cfg.commands.standing_fraction = 1.0;
    let mut env = common::env(cfg, &common::flat_terrain(), 4);
    env.reset();
    let zeros = vec![0.0f32; 4 * 18];
    let mut time_outs = 0;
    for step in 1..=25 {
        let out = env.step(&zeros);
        if step < 25 {
            assert!(out.truncated.iter().all(|t| !t));
        } else {
            assert!(
                out.truncated.iter().all(|&t| t),
                "all envs time out at 0.5 s"
            );
            assert!(out.terminated.iter().all(|&t| !t));
            for ep in out.episodes {
                assert_eq!(ep.end, EpisodeEnd::TimeOut);
                assert_eq!(ep.length, 25);
                assert_eq!(fall_causes(ep), [0.0; 3], "a time-out has no fall cause");
                time_outs += 1;
            }
            // final_obs holds the last state before the reset, obs the new episode's first.
            let last = out.final_obs.row("history", 0).unwrap();
            let first = out.obs.row("history", 0).unwrap();
            assert_ne!(last, first);
            let d = out.obs.dims[0];
            assert!(
                first.chunks(d).all(|f| f == &first[..d]),
                "the new history is all first frame"
            );
        }
    }
    assert_eq!(time_outs, 4);
    assert_eq!(env.counters().time_outs, 4);

    // Large random actions make the robots fall: terminations, not time-outs.
    let mut cfg = common::quiet_config(4);
    cfg.episode_length_s = 20.0;
    let mut env = common::env(cfg, &common::flat_terrain(), 4);
    env.reset();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut falls = 0;
    for _ in 0..300 {
        let out = env.step(&random_actions(&mut rng, 4 * 18, 8.0));
        for (i, ep) in out.episodes.iter().enumerate() {
            assert_eq!(ep.end, EpisodeEnd::Terminated);
            assert!(
                out.terminated[ep.env] && !out.truncated[ep.env],
                "episode {i}"
            );
            // Exactly one cause; a contact names a termination body.
            let causes = fall_causes(ep);
            assert_eq!(causes.iter().sum::<f64>(), 1.0, "{:?}", ep.extras);
            let bodies: Vec<&str> = ep
                .extras
                .iter()
                .filter_map(|(k, _)| k.strip_prefix("fall_contact/"))
                .collect();
            assert_eq!(bodies.len(), causes[2] as usize, "{:?}", ep.extras);
            for b in bodies {
                assert!(
                    RobotDescription::default_humanoid()
                        .config
                        .termination_contacts
                        .iter()
                        .any(|t| t == b),
                    "{b}"
                );
            }
            falls += 1;
        }
    }
    assert!(falls > 0);
    assert_eq!(env.counters().terminations, falls);
    assert_eq!(env.counters().time_outs, 0);
}

#[test]
fn an_unstable_simulation_is_reset_and_its_step_marked_invalid() {
    let mut env = common::env(common::quiet_config(2), &common::flat_terrain(), 6);
    env.reset();
    env.envs_mut()[1].data_mut().qvel_mut()[0] = f64::NAN;
    let out = env.step(&[0.0; 2 * 18]);
    assert_eq!(out.invalid, &[false, true]);
    assert!(!out.terminated[1] && !out.truncated[1]);
    assert_eq!(out.episodes.len(), 1);
    assert_eq!(out.episodes[0].end, EpisodeEnd::Unstable);
    assert!(
        out.obs
            .buffers
            .iter()
            .all(|b| b.iter().all(|v| v.is_finite())),
        "no NaN reaches the learner"
    );
    assert_eq!(env.counters().unstable_resets, 1);
    // The env was reset and steps normally again.
    let out = env.step(&[0.0; 2 * 18]);
    assert_eq!(out.invalid, &[false, false]);
}

#[test]
fn restart_depends_only_on_the_seed_and_the_curriculum() {
    let cfg = dppo_locomotion::EnvConfig {
        num_envs: 4,
        ..Default::default()
    };
    let mut a = common::env(cfg.clone(), &TerrainConfig::default(), 3);
    let mut b = common::env(cfg, &TerrainConfig::default(), 3);
    a.reset();
    b.reset();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    // `a` runs for a while first; after the same restart both continue identically.
    for _ in 0..30 {
        a.step(&random_actions(&mut rng, 4 * 18, 1.0));
    }
    b.set_curriculum(a.curriculum().clone()).unwrap();
    let oa = a.restart(77).clone();
    let ob = b.restart(77).clone();
    assert_eq!(oa, ob);
    for _ in 0..20 {
        let act = random_actions(&mut rng, 4 * 18, 1.0);
        let ra = a.step(&act).rewards.to_vec();
        let rb = b.step(&act).rewards.to_vec();
        assert_eq!(ra, rb);
    }
    assert_eq!(a.observations(), b.observations());
}

#[test]
fn resets_place_the_lowest_foot_point_just_above_the_terrain() {
    // Every type and level, with the reset's joint randomisation on: the robot neither starts
    // inside the ground nor drops from a height.
    let mut env = common::env(common::quiet_config(64), &TerrainConfig::default(), 9);
    env.reset();
    let clearance = dppo_locomotion::robot::config::FOOT_CLEARANCE;
    let feet: Vec<usize> = env
        .world()
        .index
        .feet
        .iter()
        .flat_map(|f| f.geoms.clone())
        .collect();
    for e in env.envs() {
        let data = e.data();
        let lowest = feet
            .iter()
            .map(|&g| {
                let p = data.geom_xpos()[g];
                let ground = env.world().terrain.field().height_at(p[0], p[1]);
                dppo_locomotion::env::geom_lowest_z(data, g) - ground
            })
            .fold(f64::INFINITY, f64::min);
        assert!(
            (lowest - clearance).abs() < 1e-9,
            "env {}: {lowest}",
            e.env_id
        );
    }
}

#[test]
fn leaving_the_terrain_ends_the_episode_as_a_time_out() {
    let mut env = common::env(common::quiet_config(2), &common::flat_terrain(), 4);
    env.reset();
    // Carry env 0 to 0.3 m from the terrain's edge, standing: the next step ends its episode.
    let base = env.world().index.base_qpos;
    let [ex, _] = env.world().terrain.field().extent();
    env.envs_mut()[0].data_mut().qpos_mut()[base] = ex - 0.3;
    let out = env.step(&[0.0f32; 2 * 18]);
    assert!(out.truncated[0] && !out.terminated[0]);
    assert!(!out.truncated[1]);
    let ep = &out.episodes[0];
    assert_eq!((ep.env, ep.end), (0, EpisodeEnd::TimeOut));
    let oob = ep
        .extras
        .iter()
        .find(|(k, _)| k == "out_of_bounds")
        .unwrap()
        .1;
    assert_eq!(oob, 1.0);
}

#[test]
fn staggered_first_episodes_time_out_at_different_steps() {
    let time_outs = |stagger: bool| {
        let mut cfg = common::quiet_config(16);
        cfg.episode_length_s = 1.0;
        let mut env = common::env(cfg, &common::flat_terrain(), 5);
        env.set_stagger_first_episodes(stagger);
        env.reset();
        let mut at = Vec::new();
        for step in 1..=50 {
            let out = env.step(&vec![0.0; 16 * 18]);
            assert!(
                out.terminated.iter().all(|t| !t),
                "standing robots do not fall"
            );
            at.extend(out.episodes.iter().map(|e| (step, e.length)));
        }
        at
    };
    let together = time_outs(false);
    assert_eq!(together.len(), 16);
    assert!(together.iter().all(|&(step, len)| step == 50 && len == 50));
    let staggered = time_outs(true);
    assert_eq!(
        staggered.len(),
        16,
        "every first episode ends within one length"
    );
    let distinct: std::collections::BTreeSet<_> = staggered.iter().map(|e| e.0).collect();
    assert!(distinct.len() > 8, "time-outs spread over {distinct:?}");
    assert!(
        staggered.iter().all(|&(step, len)| step == len),
        "lengths are true lengths"
    );
}

#[test]
fn the_arena_holds_fallen_robots_on_rough_terrain() {
    use dppo_terrain::TerrainType;
    let terrain = TerrainConfig {
        types: vec![TerrainType::Obstacles, TerrainType::Rough],
        border: 1.0,
        ..Default::default()
    };
    let mut cfg = common::quiet_config(4);
    cfg.termination.max_tilt = 10.0; // let the robots lie on the ground
    cfg.termination.min_base_height = -1.0;
    cfg.termination.contact_force = 1e9;
    let mut env = common::env(cfg, &terrain, 7);
    env.reset();
    let narena = env.envs()[0].data().ffi().narena;
    // Every env on its side, dropped from 0.3 m, legs and arms flailing into the ground.
    for e in env.envs_mut() {
        let q = e.data_mut().qpos_mut();
        q[2] = 0.3;
        let h = std::f64::consts::FRAC_1_SQRT_2;
        q[3..7].copy_from_slice(&[h, h, 0.0, 0.0]);
    }
    let mut lcg = 99u64;
    for _ in 0..150 {
        let a: Vec<f32> = (0..4 * 18)
            .map(|_| {
                lcg = lcg.wrapping_mul(6364136223846793005).wrapping_add(1);
                ((lcg >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 8.0
            })
            .collect();
        env.step(&a);
    }
    let (mut arena, mut contacts) = (0, 0);
    for e in env.envs() {
        arena = arena.max(e.data().ffi().maxuse_arena);
        contacts = contacts.max(e.data().ffi().maxuse_con);
    }
    eprintln!("{contacts} contacts, {arena} of {narena} arena bytes");
    assert!(
        contacts > 20,
        "the robots lie on the ground ({contacts} contacts)"
    );
    assert!(
        (arena as f64) < 0.25 * narena as f64,
        "{arena} of {narena} bytes used with {contacts} contacts"
    );
    assert_eq!(env.counters().unstable_resets, 0);
}

/// How many episodes of flailing robots end by a contact of each knee link, over `steps`.
fn knee_contact_falls(penalise_only: Vec<String>, steps: usize) -> (usize, usize) {
    let mut cfg = common::quiet_config(8);
    cfg.termination.penalise_only = penalise_only;
    let mut env = common::env(cfg, &common::flat_terrain(), 5);
    env.reset();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (mut knee, mut falls) = (0, 0);
    for _ in 0..steps {
        let out = env.step(&random_actions(&mut rng, 8 * 18, 8.0));
        for ep in out.episodes {
            falls += usize::from(ep.end == EpisodeEnd::Terminated);
            knee += ep
                .extras
                .iter()
                .filter(|(k, v)| k.starts_with("fall_contact/knee") && *v > 0.0)
                .count();
        }
    }
    (knee, falls)
}

#[test]
fn penalise_only_contacts_no_longer_end_the_episode() {
    let knees = || {
        vec![
            "knee_pitch_l_link".to_string(),
            "knee_pitch_r_link".to_string(),
        ]
    };
    let (knee_before, _) = knee_contact_falls(Vec::new(), 300);
    assert!(knee_before > 0, "flailing robots fall on their knees");
    let (knee_after, falls) = knee_contact_falls(knees(), 300);
    assert_eq!(knee_after, 0, "knee contacts are only penalised");
    assert!(
        falls > 0,
        "the robots still fall, by tilt, height or another body"
    );

    let mut cfg = common::quiet_config(1);
    cfg.termination.penalise_only = vec!["thigh".to_string()];
    let err = LocomotionEnv::new(
        cfg,
        &common::flat_terrain(),
        &CurriculumConfig::default(),
        &RobotDescription::default_humanoid(),
        0,
    )
    .err()
    .expect("an unknown body is refused")
    .to_string();
    assert!(
        err.contains("penalise_only") && err.contains("`thigh`"),
        "{err}"
    );
}

/// Base height of env 0 after `steps` env steps of zero actions.
fn standing_height(plane: bool, terrain: &TerrainConfig, steps: usize) -> (f64, bool) {
    let mut cfg = common::quiet_config(1);
    cfg.plane_when_flat = plane;
    let mut env = common::env(cfg, terrain, 2);
    env.reset();
    for _ in 0..steps {
        env.step(&[0.0; 18]);
    }
    let g = env.world().index.terrain_geom;
    let is_plane = env.envs()[0].data().model().geom_type()[g]
        == mujoco_rs::prelude::MjtGeomBase::mjGEOM_PLANE;
    let adr = env.world().index.base_qpos;
    (env.envs()[0].data().qpos()[adr + 2], is_plane)
}

#[test]
fn a_flat_terrain_can_be_a_plane_at_the_same_height() {
    let flat = common::flat_terrain();
    let (on_field, field_is_plane) = standing_height(false, &flat, 50);
    let (on_plane, plane_is_plane) = standing_height(true, &flat, 50);
    assert!(!field_is_plane && plane_is_plane);
    // The robot stands on the plane where it stands on the heightfield (no sinking, no drop).
    assert!(on_plane > 0.8, "base at {on_plane} m on the plane");
    assert!(
        (on_plane - on_field).abs() < 0.01,
        "base {on_plane} m on the plane, {on_field} m on the heightfield"
    );
    // Terrain with relief keeps its heightfield whatever the setting.
    let (_, relief_is_plane) = standing_height(true, &TerrainConfig::default(), 1);
    assert!(!relief_is_plane);
}

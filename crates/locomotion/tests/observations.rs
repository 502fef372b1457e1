//! Observation groups read the world as documented: history order, scan dots over flat ground
//! and next to a step.

mod common;

use dppo_locomotion::observations::{HISTORY_LEN, group};
use dppo_terrain::{TerrainConfig, TerrainType};
use dppo_vecenv::VecEnv;

#[test]
fn history_starts_filled_with_the_first_frame_and_runs_oldest_to_newest() {
    let mut env = common::env(common::quiet_config(2), &common::flat_terrain(), 1);
    let obs = env.reset().clone();
    let d = obs.dims[group::PROPRIO];
    for e in 0..2 {
        let first = obs.row("proprio", e).unwrap().to_vec();
        let hist = obs.row("history", e).unwrap();
        assert_eq!(hist.len(), HISTORY_LEN * d);
        assert!(
            hist.chunks(d).all(|f| f == first.as_slice()),
            "every frame is the first frame at reset"
        );
    }
    let mut frames = vec![obs.row("proprio", 0).unwrap().to_vec()];
    let actions = vec![0.1f32; 2 * 18];
    for _ in 0..3 {
        let out = env.step(&actions);
        frames.push(out.obs.row("proprio", 0).unwrap().to_vec());
    }
    let hist = env.observations().row("history", 0).unwrap();
    let n = HISTORY_LEN;
    for (k, f) in frames.iter().rev().enumerate() {
        assert_eq!(
            &hist[(n - 1 - k) * d..(n - k) * d],
            f.as_slice(),
            "frame {k} from the end"
        );
    }
    // Before the reset frame, the history still holds copies of the first frame.
    assert_eq!(&hist[(n - 5) * d..(n - 4) * d], frames[0].as_slice());
}

#[test]
fn flat_ground_scan_reads_the_base_height() {
    let mut env = common::env(common::quiet_config(3), &common::flat_terrain(), 2);
    env.reset();
    env.step(&vec![0.0; 3 * 18]);
    for (e, state) in env.envs().iter().enumerate() {
        let z = state.data().qpos()[2];
        let ground = env
            .world()
            .terrain
            .field()
            .height_at(state.data().qpos()[0], state.data().qpos()[1]);
        for (name, tol) in [("scan_clean", 1e-5), ("scan", 1e-5)] {
            let row = env.observations().row(name, e).unwrap();
            assert_eq!(row.len(), 441);
            for &v in row {
                assert!(
                    (v as f64 - (z - ground)).abs() < tol,
                    "{name}: {v} vs {}",
                    z - ground
                );
            }
        }
    }
}

#[test]
fn scan_dots_over_a_step_read_its_height() {
    // Stairs up at the top level: 0.16 m steps, 0.30 m wide.
    let terrain = TerrainConfig {
        tile_length: 8.0,
        tile_width: 8.0,
        num_levels: 5,
        border: 2.0,
        types: vec![TerrainType::StairsUp],
        ..Default::default()
    };
    let mut cfg = common::quiet_config(1);
    cfg.observations.height_clip = [-10.0, 10.0];
    let mut env = common::env(cfg, &terrain, 3);
    env.reset();
    let placed: Vec<f64>;
    {
        let world = env.world();
        let [cx, cy] = world.terrain.tile_center(4, 0);
        // Place the base 1.3 m from the tile centre along +x, facing +x.
        let (x, y) = (cx + 1.3, cy);
        // High enough that the legs touch nothing during the step.
        let z = world.terrain.field().height_at(x, y) + 3.0;
        let state = &mut env.envs_mut()[0];
        let q = state.data_mut().qpos_mut();
        q[0..3].copy_from_slice(&[x, y, z]);
        q[3..7].copy_from_slice(&[1.0, 0.0, 0.0, 0.0]);
        placed = vec![x, y, z];
    }
    // One step writes the observations at the new pose (the base barely moves in 20 ms of fall).
    env.step(&[0.0; 18]);
    let world = env.world();
    let q = env.envs()[0].data().qpos().to_vec();
    let (x, y, z) = (q[0], q[1], q[2]);
    assert!((x - placed[0]).abs() < 0.01 && (y - placed[1]).abs() < 0.01);
    let scan = env.observations().row("scan_clean", 0).unwrap();
    let params = world.terrain.tile_params(4, 0);
    let dppo_terrain::TileParams::Stairs { step_height, .. } = params else {
        panic!("stairs expected")
    };
    let mut checked = 0;
    for iy in 0..21 {
        for ix in 0..21 {
            let (px, py) = (x + (ix as f64 - 10.0) * 0.1, y + (iy as f64 - 10.0) * 0.1);
            let truth = world.terrain.field().height_at(px, py);
            let cell = |dx: f64| world.terrain.field().height_at(px + dx, py);
            // Only dots well inside a tread (away from the one-cell ramp at each edge).
            if (cell(0.06) - truth).abs() > 1e-6 || (cell(-0.06) - truth).abs() > 1e-6 {
                continue;
            }
            let read = z - scan[iy * 21 + ix] as f64;
            assert!(
                (read - truth).abs() < 0.01,
                "dot ({ix},{iy}) reads {read}, tread at {truth}"
            );
            // Treads sit a whole number of steps above the tile's edge (height 0).
            let k = (read / step_height.abs()).round();
            assert!(
                (read - k * step_height.abs()).abs() < 0.01,
                "dot ({ix},{iy}) reads {read}: not on a tread"
            );
            checked += 1;
        }
    }
    // The patch spans several treads: readings differ by whole steps.
    let reads: Vec<f64> = scan.iter().map(|&s| z - s as f64).collect();
    let (lo, hi) = reads
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    assert!(
        hi - lo > 2.0 * step_height.abs() - 0.01,
        "patch covers {} m of height",
        hi - lo
    );
    assert!(checked > 150, "{checked} dots checked");
}

#[test]
fn the_default_robot_has_the_layout_the_networks_are_sized_for() {
    let env = common::env(common::quiet_config(1), &common::flat_terrain(), 0);
    let layout = dppo_obs::layout::ObsLayout::DEFAULT_ROBOT;
    assert_eq!(env.spec().obs_groups, layout.groups());
    assert_eq!(env.spec().action_dim, layout.joints);
}

#[test]
fn a_phase_rate_action_runs_the_clock_the_policy_sees_at_that_rate() {
    let mut cfg = common::quiet_config(1);
    cfg.gait.cycle_time = [0.8, 0.8];
    let mut plain = common::env(cfg.clone(), &common::flat_terrain(), 4);
    cfg.gait.phase_rate_action = Some([0.5, 1.5]);
    let mut env = common::env(cfg, &common::flat_terrain(), 4);
    assert_eq!(env.spec().action_dim, 19);
    let mirror = env
        .spec()
        .mirror
        .as_ref()
        .expect("the mirror covers the added action");
    assert_eq!((mirror.actions.src[18], mirror.actions.sign[18]), (18, 1.0));

    // The last four proprio values: sin 2πφ, cos 2πφ, ρ, cycle time.
    let clock = |o: &dppo_vecenv::Observations| {
        let p = o.row("proprio", 0).unwrap();
        let n = p.len();
        let phase = f64::atan2(p[n - 4] as f64, p[n - 3] as f64) / std::f64::consts::TAU;
        (phase, p[n - 1] as f64)
    };
    assert_eq!(
        env.reset(),
        plain.reset(),
        "same draws with the action added"
    );
    let dt = env.spec().step_dt;
    // Rate 1 at a zero phase action: the same run as without the action.
    let mut joints = vec![0.05f32; 18];
    let same = plain.step(&joints).obs.clone();
    joints.push(0.0);
    let first = env.step(&joints);
    assert_eq!(first.obs.clone(), same);
    // A rate taken at every step: every entry acts, so none is reported ignored.
    assert!(first.action_used.is_none());
    for (a, rate) in [(-0.5f32, 0.5), (-5.0, 0.5), (3.0, 1.5), (0.25, 1.25)] {
        let (before, _) = clock(env.observations());
        joints[18] = a;
        let (after, cycle) = clock(&env.step(&joints).obs.clone());
        let advanced = (after - before).rem_euclid(1.0);
        assert!((advanced - rate * dt / 0.8).abs() < 1e-5, "{a}: {advanced}");
        assert!((cycle - 0.8 / rate).abs() < 1e-5, "{a}: cycle time {cycle}");
    }
}

#[test]
fn a_per_swing_phase_rate_changes_only_where_a_swing_begins() {
    let mut cfg = common::quiet_config(1);
    cfg.gait.cycle_time = [0.8, 0.8];
    cfg.gait.phase_rate_action = Some([0.5, 1.5]);
    cfg.gait.phase_rate_per_swing = true;
    let offsets = cfg.gait.leg_offsets.clone();
    let mut env = common::env(cfg, &common::flat_terrain(), 4);
    let clock = |o: &dppo_vecenv::Observations| {
        let p = o.row("proprio", 0).unwrap();
        let n = p.len();
        let phase = f64::atan2(p[n - 4] as f64, p[n - 3] as f64) / std::f64::consts::TAU;
        (phase.rem_euclid(1.0), p[n - 1] as f64)
    };
    let began = |before: f64, after: f64| {
        offsets
            .iter()
            .any(|o| (after + o).rem_euclid(1.0) < (before + o).rem_euclid(1.0))
    };
    env.reset();
    let (start, _) = clock(env.observations());
    // A new episode's clock takes the first action at once.
    let mut joints = vec![0.05f32; 19];
    joints[18] = -0.25;
    let (mut phase, mut cycle) = clock(&env.step(&joints).obs.clone());
    assert!((cycle - 0.8 / 0.75).abs() < 1e-5, "{cycle}");
    let mut open = began(start, phase);
    let mut taken = 0;
    for step in 0..80 {
        // A new rate asked for at every step; only a step after a swing began takes it.
        let a = if step % 2 == 0 { 0.3 } else { -0.3 };
        joints[18] = a;
        let s = env.step(&joints);
        assert!(
            !s.terminated[0] && !s.truncated[0],
            "step {step}: the episode ended"
        );
        // The step reports the rate entry as used exactly where it was taken (joints always).
        let used = s
            .action_used
            .expect("a per-swing rate reports its use")
            .to_vec();
        assert_eq!(used[..18], [true; 18]);
        assert_eq!(
            used[18], open,
            "step {step}: rate entry reported used = {}",
            used[18]
        );
        let (after, now) = clock(&s.obs.clone());
        let expected = if open { 0.8 / (1.0 + a as f64) } else { cycle };
        assert!(
            (now - expected).abs() < 1e-5,
            "step {step}: cycle time {now}, expected {expected}"
        );
        taken += open as usize;
        open = began(phase, after);
        (phase, cycle) = (after, now);
    }
    // Two swings begin per cycle (0.7–1.3 × 0.8 s) over 80 steps of 0.02 s.
    assert!((3..=6).contains(&taken), "{taken} rates taken in 80 steps");
}

//! The evaluation suite on real MuJoCo episodes: a policy that holds the default pose stands
//! (time-outs, no falls, no success: it never leaves the tile); one that flails falls.

use dppo_locomotion::eval::{self, EvalCase, SuiteConfig};
use dppo_locomotion::{EnvConfig, RobotDescription};
use dppo_terrain::{TerrainConfig, TerrainType};

fn suite() -> SuiteConfig {
    SuiteConfig {
        cases: vec![
            EvalCase {
                terrain: TerrainType::Flat,
                level: 0,
            },
            EvalCase {
                terrain: TerrainType::StairsUp,
                level: 6,
            },
        ],
        episodes: 3,
        commands: eval::DEFAULT_COMMANDS.to_vec(),
        noise_scale: 0.0,
        seed: 3,
        perturbations: vec![dppo_locomotion::perturbation::Perturbation::nominal()],
    }
}

fn short_episodes() -> EnvConfig {
    EnvConfig {
        episode_length_s: 2.0,
        ..EnvConfig::default()
    }
}

#[test]
fn standing_still_times_out_without_falls_or_success() {
    let robot = RobotDescription::default_humanoid();
    let rows = eval::evaluate(
        &short_episodes(),
        &TerrainConfig::default(),
        &robot,
        &suite(),
        |_, actions| {
            actions.fill(0.0);
            Ok(())
        },
    )
    .unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[0].terrain, "flat");
    assert_eq!(rows[1].terrain, "stairs_up");
    assert!(
        (rows[1].parameter - 0.12).abs() < 1e-9,
        "{}",
        rows[1].parameter
    );
    for r in &rows {
        assert_eq!(r.episodes, 3);
        assert_eq!(r.fall_rate, 0.0, "{r:?}");
        assert_eq!(r.success_rate, 0.0, "{r:?}");
        assert!((r.mean_episode_s - 2.0).abs() < 1e-9, "{r:?}");
        assert!(r.mean_distance_m < 0.5, "{r:?}");
        // Commanded 0.4–1.0 m/s forward while standing: the error is about the command.
        assert!(
            (r.tracking_error.vx - 0.7).abs() < 0.1,
            "{:?}",
            r.tracking_error
        );
        assert!(r.success_ci95[0] == 0.0 && r.success_ci95[1] > 0.4);
    }
}

#[test]
fn flailing_falls_and_the_same_seed_repeats() {
    let robot = RobotDescription::default_humanoid();
    let run = || {
        let mut t = 0u32;
        eval::evaluate(
            &short_episodes(),
            &TerrainConfig::default(),
            &robot,
            &suite(),
            move |_, actions| {
                t += 1;
                for (i, a) in actions.iter_mut().enumerate() {
                    *a = if (i as u32 + t / 5).is_multiple_of(2) {
                        4.0
                    } else {
                        -4.0
                    };
                }
                Ok(())
            },
        )
        .unwrap()
    };
    let a = run();
    assert!(a.iter().all(|r| r.fall_rate == 1.0), "{a:?}");
    assert!(a.iter().all(|r| r.mean_episode_s < 2.0), "{a:?}");
    assert_eq!(a, run());
}

#[test]
fn a_missing_terrain_type_or_level_is_named() {
    let robot = RobotDescription::default_humanoid();
    let flat_only = TerrainConfig {
        types: vec![TerrainType::Flat],
        ..TerrainConfig::default()
    };
    let zero = |_: &dppo_vecenv::Observations, a: &mut [f32]| {
        a.fill(0.0);
        Ok(())
    };
    let err = eval::evaluate(&short_episodes(), &flat_only, &robot, &suite(), zero).unwrap_err();
    assert!(err.to_string().contains("no `stairs_up` tiles"), "{err}");
    let mut s = suite();
    s.cases = vec![EvalCase {
        terrain: TerrainType::Flat,
        level: 10,
    }];
    let err = eval::evaluate(&short_episodes(), &flat_only, &robot, &s, zero).unwrap_err();
    assert!(err.to_string().contains("level 10"), "{err}");
}

/// The `randomised` row keeps the config's own `[env.domain_rand]` (here strong pushes every
/// half second), where the nominal row turns it off; with randomisation off in the config the
/// two rows are the same episodes.
#[test]
fn a_randomised_row_keeps_the_configs_randomisation() {
    use dppo_locomotion::perturbation::Perturbation;
    let robot = RobotDescription::default_humanoid();
    let mut cfg = short_episodes();
    cfg.domain_rand.enabled = true;
    cfg.domain_rand.push_interval_s = [0.5, 0.5];
    cfg.domain_rand.push_vel_xy = 2.0;
    let mut s = suite();
    s.cases.truncate(1);
    s.perturbations = vec![
        Perturbation::nominal(),
        Perturbation::parse("randomised").unwrap(),
    ];
    let stand = |_: &_, actions: &mut [f32]| {
        actions.fill(0.0);
        Ok(())
    };
    let rows = eval::evaluate(&cfg, &TerrainConfig::default(), &robot, &s, stand).unwrap();
    assert_eq!(rows[1].perturbation, "randomised");
    assert_eq!(rows[0].fall_rate, 0.0, "{:?}", rows[0]);
    assert!(
        rows[1].fall_rate > 0.0,
        "pushed robots stood: {:?}",
        rows[1]
    );

    cfg.domain_rand.enabled = false;
    let rows = eval::evaluate(&cfg, &TerrainConfig::default(), &robot, &s, stand).unwrap();
    let mut same = rows[1].clone();
    same.perturbation = rows[0].perturbation.clone();
    assert_eq!(same, rows[0]);
    assert!(
        Perturbation::parse("randomised=1")
            .unwrap_err()
            .contains("takes no value")
    );
}

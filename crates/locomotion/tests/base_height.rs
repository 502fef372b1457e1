//! What the `base_height` reward measures the base's height above: from the feet, a base passing
//! over a ditch is not read as 0.6 m too high, as it is from the terrain under it (the default).

mod common;

use dppo_locomotion::LocomotionEnv;
use dppo_locomotion::config::BaseHeightReference;
use dppo_terrain::{Curriculum, TerrainConfig, TerrainType};
use dppo_vecenv::VecEnv;

/// One gap tile at its widest ditch (0.30 m wide, 0.6 m deep).
fn gap_tile() -> TerrainConfig {
    TerrainConfig {
        types: vec![TerrainType::Gap],
        ..Default::default()
    }
}

/// The `rew_base_height` of one step (per second: the episode lasts that step) of a robot
/// standing at its spawn point or, with `over_the_ditch`, moved so that its base is over the
/// middle of the ditch.
fn base_height_term(reference: BaseHeightReference, over_the_ditch: bool) -> f64 {
    let mut cfg = common::quiet_config(1);
    cfg.rewards.base_height_reference = reference;
    let terrain = gap_tile();
    let mut env = common::env(cfg, &terrain, 3);
    env.set_curriculum(Curriculum::fixed(&terrain, &[(9, 0)]).unwrap())
        .unwrap();
    env.envs_mut()[0].pin_heading(Some(0.0));
    env.reset();
    if over_the_ditch {
        let x = ditch_centre_ahead(&env);
        let adr = env.world().index.base_qpos;
        env.envs_mut()[0].data_mut().qpos_mut()[adr] = x;
    }
    common::one_step_reward(&mut env, "base_height")
}

/// World x of the middle of the first ditch in front of the base.
fn ditch_centre_ahead(env: &LocomotionEnv) -> f64 {
    let field = env.world().terrain.field();
    let data = env.envs()[0].data();
    let adr = env.world().index.base_qpos;
    let (x0, y) = (data.qpos()[adr], data.qpos()[adr + 1]);
    let ground = field.height_at(x0, y);
    let xs: Vec<f64> = (0..400)
        .map(|i| x0 + 0.01 * i as f64)
        .filter(|&x| field.height_at(x, y) < ground - 0.3)
        .collect();
    assert!(xs.len() >= 20, "no 0.3 m ditch within 4 m: {xs:?}");
    0.5 * (xs[0] + xs[xs.len() - 1])
}

#[test]
fn feet_reference_does_not_read_a_ditch_under_the_base_as_height() {
    let standing = base_height_term(BaseHeightReference::Feet, false);
    let over_feet = base_height_term(BaseHeightReference::Feet, true);
    let over_terrain = base_height_term(BaseHeightReference::Terrain, true);
    let standing_terrain = base_height_term(BaseHeightReference::Terrain, false);
    // Default weight −10 on (h − 0.89)²: a robot at its standing height reads about 0.
    assert!(standing > -0.05, "feet, on the spawn platform: {standing}");
    assert!(
        (standing - standing_terrain).abs() < 0.05,
        "on flat ground both agree: {standing} vs {standing_terrain}"
    );
    assert!(over_feet > -0.05, "feet, over the ditch: {over_feet}");
    // 0.6 m deeper under the base: −10 · 0.6² = −3.6.
    assert!(
        over_terrain < -3.0,
        "terrain, over the ditch: {over_terrain}"
    );
}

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

use dppo_locomotion::{EnvConfig, LocomotionEnv, RobotDescription};
use dppo_terrain::{CurriculumConfig, TerrainConfig, TerrainType};
use dppo_vecenv::VecEnv;
fn main() {
    let t = TerrainConfig {
        tile_length: 6.0,
        tile_width: 6.0,
        num_levels: 5,
        border: 2.0,
        types: vec![TerrainType::Flat],
        ..Default::default()
    };
    let mut cfg = EnvConfig {
        num_envs: 1,
        ..Default::default()
    };
    cfg.domain_rand.enabled = false;
    cfg.observations.noise_level = 0.0;
    let mut env = LocomotionEnv::new(
        cfg,
        &t,
        &CurriculumConfig::default(),
        &RobotDescription::default_humanoid(),
        0,
    )
    .unwrap();
    env.reset();
    for k in 0..60 {
        let d = env.envs()[0].data();
        let q = d.qpos();
        println!(
            "{k} z {:.3} quat {:.3} {:.3} {:.3} {:.3} ncon {} knee {:.3} ank {:.3}",
            q[2],
            q[3],
            q[4],
            q[5],
            q[6],
            d.ffi().ncon,
            q[7 + 3],
            q[7 + 4]
        );
        let out = env.step(&[0.0; 18]);
        if out.terminated[0] {
            println!("terminated at {k}");
        }
    }
}

use dppo_locomotion::robot::*;
use mujoco_rs::prelude::*;

#[test]
fn default_robot_compiles_with_flat_terrain() {
    let heights = vec![0.0f32; 41 * 41];
    let hf = HeightfieldInput { heights: &heights, nx: 41, ny: 41, scale: 0.05 };
    let robot = RobotDescription::default_humanoid();
    let (model, index) = build_model(&robot, &hf, SimSettings { dt: 0.005, memory_bytes: 1 << 20 }).unwrap();
    let mut data = MjData::new(&model);
    data.step();
    assert_eq!(index.joints.len(), 18);
    println!("mass {}", index.total_mass);
}

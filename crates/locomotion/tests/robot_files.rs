//! Robots described by files: torque motors with env-side PD, joints outside the policy held at
//! their default, and clear errors for every kind of bad description.

mod common;

use std::path::Path;

use dppo_locomotion::robot::Drive;
use dppo_locomotion::robot::config::{DEFAULT_MJCF, DEFAULT_ROBOT_TOML};
use dppo_locomotion::{LocomotionEnv, RobotDescription};
use dppo_terrain::CurriculumConfig;
use dppo_vecenv::VecEnv;

/// The default humanoid with `motor` actuators (ctrl in N·m), as MuJoCo Menagerie robots have,
/// and an extra unactuated `head_yaw` joint that the policy does not drive.
fn motor_humanoid_mjcf() -> String {
    let mut xml = String::new();
    for line in DEFAULT_MJCF.lines() {
        let t = line.trim_start();
        if t.starts_with("<position ") && t.contains("joint=") {
            let attr = |name: &str| {
                t.split(&format!("{name}=\""))
                    .nth(1)
                    .and_then(|r| r.split('"').next())
                    .unwrap()
                    .to_string()
            };
            let range = attr("forcerange");
            xml.push_str(&format!(
                "    <motor name=\"{}\" joint=\"{}\" ctrlrange=\"{}\"/>\n",
                attr("name"),
                attr("joint"),
                range
            ));
        } else if t.starts_with("<geom name=\"head\"") {
            xml.push_str("      <body name=\"head_link\" pos=\"0.01 0 0.62\">\n");
            xml.push_str("        <joint name=\"head_yaw\" axis=\"0 0 1\" range=\"-1 1\"/>\n");
            xml.push_str("        <inertial pos=\"0 0 0\" mass=\"0.5\" diaginertia=\"0.002 0.002 0.002\"/>\n");
            xml.push_str("        <geom name=\"head\" type=\"sphere\" size=\"0.1\"/>\n");
            xml.push_str("      </body>\n");
        } else {
            xml.push_str(line);
            xml.push('\n');
        }
    }
    xml
}

fn write_robot(dir: &Path, xml: &str, toml: &str) -> std::path::PathBuf {
    std::fs::create_dir_all(dir.join("mjcf")).unwrap();
    std::fs::write(dir.join("mjcf/robot.xml"), xml).unwrap();
    let p = dir.join("robot.toml");
    std::fs::write(
        &p,
        toml.replace("mjcf = \"tienkung18.xml\"", "mjcf = \"mjcf/robot.xml\""),
    )
    .unwrap();
    p
}

fn build(path: &Path, envs: usize) -> Result<LocomotionEnv, String> {
    let robot = RobotDescription::from_file(path).map_err(|e| e.to_string())?;
    LocomotionEnv::new(
        common::quiet_config(envs),
        &common::flat_terrain(),
        &CurriculumConfig::default(),
        &robot,
        0,
    )
    .map_err(|e| e.to_string())
}

#[test]
fn torque_motor_robot_from_a_file_stands_and_holds_extra_joints() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_robot(dir.path(), &motor_humanoid_mjcf(), DEFAULT_ROBOT_TOML);
    let mut env = build(&path, 2).unwrap();
    let idx = &env.world().index;
    assert!(
        idx.joints
            .iter()
            .all(|j| matches!(j.drive, Drive::Motor { .. }))
    );
    assert_eq!(idx.held.len(), 1, "head_yaw is held");
    let head = idx.held[0];
    let torque_limits: Vec<f64> = idx.joints.iter().map(|j| j.torque_limit).collect();
    env.reset();
    // Nudge the held joint; PD brings it back while the robot stands for 3 s.
    env.envs_mut()[0].data_mut().qpos_mut()[head.qpos] = 0.5;
    let zeros = vec![0.0f32; 2 * 18];
    for _ in 0..150 {
        let out = env.step(&zeros);
        assert!(out.terminated.iter().all(|t| !t), "fell");
        assert!(out.invalid.iter().all(|t| !t), "unstable");
        // Env-computed torques never exceed the effort limits.
        for e in env.envs() {
            let ctrl = e.data().ctrl();
            for (c, lim) in ctrl.iter().zip(&torque_limits) {
                assert!(c.abs() <= lim + 1e-9);
            }
        }
    }
    let q = env.envs()[0].data().qpos()[head.qpos];
    assert!(q.abs() < 0.05, "held joint at {q}");
}

fn error_for(xml: &str, toml: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    let path = write_robot(dir.path(), xml, toml);
    match build(&path, 1) {
        Ok(_) => panic!("expected an error"),
        Err(e) => e,
    }
}

#[test]
fn bad_robot_descriptions_give_one_line_errors() {
    let cases = [
        (DEFAULT_MJCF.to_string(), DEFAULT_ROBOT_TOML.replace("\"knee_pitch_l_joint\"", "\"knee_l\""), "knee_l"),
        (DEFAULT_MJCF.to_string(), DEFAULT_ROBOT_TOML.replace("base_body = \"pelvis\"", "base_body = \"torso\""), "torso"),
        (DEFAULT_MJCF.to_string(), DEFAULT_ROBOT_TOML.replace("base_body = \"pelvis\"", "base_body = \"hip_roll_l_link\""), "free joint"),
        (DEFAULT_MJCF.to_string(), DEFAULT_ROBOT_TOML.replace("\"foot_l_toe_l\"", "\"thigh_l\""), "thigh_l"),
        (DEFAULT_MJCF.replace("<site name=\"imu\" pos=\"0 0 0\"/>", "<site name=\"imu\" pos=\"0 0 0\"/><body name=\"b\"><joint name=\"ball\" type=\"ball\"/><inertial pos=\"0 0 0\" mass=\"0.1\" diaginertia=\"1e-4 1e-4 1e-4\"/></body>"),
            DEFAULT_ROBOT_TOML.replace("\"hip_roll_l_joint\"\ndefault", "\"ball\"\ndefault"), "ball"),
        (DEFAULT_MJCF.replace("</worldbody>", "<body><geom type=\"nosuchtype\"/></body></worldbody>"), DEFAULT_ROBOT_TOML.to_string(), "nosuchtype"),
        ("<mujoco><worldbody>".to_string(), DEFAULT_ROBOT_TOML.to_string(), "robot.xml"),
        (DEFAULT_MJCF.to_string(), DEFAULT_ROBOT_TOML.replace("action_scale = 0.25", "action_scale = \"big\""), "action_scale"),
    ];
    for (xml, toml, needle) in cases {
        let e = error_for(&xml, &toml);
        assert!(e.contains(needle), "error {e:?} does not name {needle:?}");
        assert!(!e.contains('\n'), "error is not one line: {e:?}");
    }
    let missing = RobotDescription::from_file(Path::new("/nonexistent/robot.toml"))
        .unwrap_err()
        .to_string();
    assert!(missing.contains("/nonexistent/robot.toml"));
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("robot.toml");
    std::fs::write(&p, DEFAULT_ROBOT_TOML).unwrap();
    assert!(
        RobotDescription::from_file(&p)
            .unwrap_err()
            .to_string()
            .contains("tienkung18.xml")
    );
}

/// A binary STL of an axis-aligned box with half-sizes `h`.
fn box_stl(h: [f32; 3]) -> Vec<u8> {
    let v = |x: f32, y: f32, z: f32| [x * h[0], y * h[1], z * h[2]];
    let faces: [[[f32; 3]; 3]; 12] = [
        [v(-1., -1., -1.), v(1., 1., -1.), v(1., -1., -1.)],
        [v(-1., -1., -1.), v(-1., 1., -1.), v(1., 1., -1.)],
        [v(-1., -1., 1.), v(1., -1., 1.), v(1., 1., 1.)],
        [v(-1., -1., 1.), v(1., 1., 1.), v(-1., 1., 1.)],
        [v(-1., -1., -1.), v(1., -1., -1.), v(1., -1., 1.)],
        [v(-1., -1., -1.), v(1., -1., 1.), v(-1., -1., 1.)],
        [v(-1., 1., -1.), v(1., 1., 1.), v(1., 1., -1.)],
        [v(-1., 1., -1.), v(-1., 1., 1.), v(1., 1., 1.)],
        [v(-1., -1., -1.), v(-1., 1., 1.), v(-1., 1., -1.)],
        [v(-1., -1., -1.), v(-1., -1., 1.), v(-1., 1., 1.)],
        [v(1., -1., -1.), v(1., 1., -1.), v(1., 1., 1.)],
        [v(1., -1., -1.), v(1., 1., 1.), v(1., -1., 1.)],
    ];
    let mut out = vec![0u8; 80];
    out.extend_from_slice(&(faces.len() as u32).to_le_bytes());
    for f in faces {
        out.extend_from_slice(&[0u8; 12]);
        for p in f {
            for c in p {
                out.extend_from_slice(&c.to_le_bytes());
            }
        }
        out.extend_from_slice(&[0u8; 2]);
    }
    out
}

#[test]
fn meshes_resolve_relative_to_the_mjcf() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("mjcf/meshes")).unwrap();
    std::fs::write(
        dir.path().join("mjcf/meshes/torso.stl"),
        box_stl([0.13, 0.15, 0.2]),
    )
    .unwrap();
    let xml = DEFAULT_MJCF
        .replace("<compiler angle=\"radian\" autolimits=\"true\"/>", "<compiler angle=\"radian\" autolimits=\"true\" meshdir=\"meshes\"/>\n  <asset><mesh name=\"torso\" file=\"torso.stl\"/></asset>")
        .replace("<geom name=\"torso\" type=\"box\" size=\"0.13 0.15 0.2\" pos=\"0.005 0 0.25\"/>", "<geom name=\"torso\" type=\"mesh\" mesh=\"torso\" pos=\"0.005 0 0.25\"/>");
    assert!(xml.contains("type=\"mesh\""));
    let path = write_robot(dir.path(), &xml, DEFAULT_ROBOT_TOML);
    let env = build(&path, 1).expect("a robot with a mesh in a subfolder loads");
    assert_eq!(env.world().index.joints.len(), 18);
}

#[test]
fn unnamed_foot_geoms_are_found_by_what_touches_the_terrain() {
    let dir = tempfile::tempdir().unwrap();
    // Menagerie style: feet given by body only; the collision geoms' names are not needed.
    let mut toml = String::new();
    for line in DEFAULT_ROBOT_TOML.lines() {
        if line.trim_start().starts_with("{ body = \"ankle_roll_") {
            let body = line.split('"').nth(1).unwrap();
            toml.push_str(&format!("  {{ body = \"{body}\" }},\n"));
        } else {
            toml.push_str(line);
            toml.push('\n');
        }
    }
    assert_ne!(toml, DEFAULT_ROBOT_TOML);
    let by_name = build(
        &write_robot(dir.path(), DEFAULT_MJCF, DEFAULT_ROBOT_TOML),
        1,
    )
    .unwrap();
    let by_body = build(&write_robot(dir.path(), DEFAULT_MJCF, &toml), 1).unwrap();
    let geoms = |e: &LocomotionEnv| -> Vec<Vec<usize>> {
        e.world()
            .index
            .feet
            .iter()
            .map(|f| {
                let mut g = f.geoms.clone();
                g.sort();
                g
            })
            .collect()
    };
    assert_eq!(geoms(&by_body), geoms(&by_name));
    assert!(geoms(&by_body).iter().all(|g| g.len() == 4));

    // A foot body with no colliding geom is named.
    let no_collision = DEFAULT_MJCF.replace(
        "class=\"foot\" pos=",
        "class=\"foot\" contype=\"0\" conaffinity=\"0\" pos=",
    );
    let err = match build(&write_robot(dir.path(), &no_collision, &toml), 1) {
        Ok(_) => panic!("expected an error"),
        Err(e) => e,
    };
    assert!(
        err.contains("ankle_roll_l_link") && err.contains("collides"),
        "{err}"
    );
}

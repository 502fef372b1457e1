//! `dppo compare --world` end to end: tiny students of the student's world
//! (`configs/student_world.toml`), their table against the teacher's two references, the cache
//! beside each run, and the runs it refuses.

mod common;

use std::path::Path;

use common::dppo;

const WORLD: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../configs/student_world.toml"
);
const OTHER: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../configs/student_terrain.toml"
);

fn student(out: &Path, config: &str, method: &str) {
    let o = dppo()
        .args(["train", "--stage", "student", "--method", method])
        .args(["--config", config, "--envs", "8", "--iterations", "1"])
        .args(["--threads", "2", "--seed", "1"])
        .args(["--set", "train.num_steps_per_env=8"])
        .args([
            "--set",
            "runner.eval_interval=1",
            "--set",
            "runner.eval_episodes=1",
        ])
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn compare(runs: &[&Path], out: &Path) -> std::process::Output {
    dppo()
        .args(["compare", "--world", "--threads", "2", "--episodes", "1"])
        .args(["--terrain", "gap:9"])
        // The noise model in place of the camera keeps the test short; the rows are the same.
        .args(["--set", "env.perception.source=\"noise-model\"", "--out"])
        .arg(out)
        .args(runs)
        .output()
        .unwrap()
}

#[test]
fn students_of_one_world_against_their_teacher() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (a, b) = (d.join("dppo"), d.join("distill"));
    student(&a, WORLD, "dppo");
    student(&b, WORLD, "distill");
    let out = d.join("cmp");
    let o = compare(&[&a, &b], &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(out.join("world.md")).unwrap();
    for row in [
        "| teacher (clean scan) | – |",
        "| teacher's weights (this world) | – |",
        "| dppo | 1 |",
        "| distill | 1 |",
    ] {
        assert!(md.contains(row), "{row}\n{md}");
    }
    // The hard row and the robustness suite's 17 perturbations on flat:0 and stairs_up:6,
    // once per rule.
    let rows = md.lines().filter(|l| l.starts_with("| gap:9 |")).count();
    assert_eq!(rows, 2, "{md}");
    let suite = md
        .lines()
        .filter(|l| l.starts_with("| flat:0 ") || l.starts_with("| stairs_up:6 "))
        .count();
    assert_eq!(suite, 2 * 34, "{md}");
    for png in [
        "world_curves.png",
        "world_rows.png",
        "world_rows_strict.png",
    ] {
        let len = std::fs::metadata(out.join(png)).unwrap().len();
        assert!(len > 10_000, "{png}: {len} bytes");
    }
    let table: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("world.json")).unwrap()).unwrap();
    assert_eq!(table["methods"].as_array().unwrap().len(), 2);
    assert_eq!(table["runs"][0]["curve"].as_array().unwrap().len(), 1);

    // Measured once: a second comparison reads every run's cache and gives the same table.
    assert!(a.join("world.json").is_file() && out.join("world_references.json").is_file());
    let o = compare(&[&a, &b], &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("episodes in"), "measured again: {err}");
    assert_eq!(std::fs::read_to_string(out.join("world.md")).unwrap(), md);

    // A student of another world is refused by name, before anything is measured.
    let other = d.join("other");
    student(&other, OTHER, "dppo");
    let o = compare(&[&a, &other], &out);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("another world") && err.contains("other"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    // The world's options need `--world`.
    let o = dppo()
        .args(["compare", "--episodes", "3"])
        .arg(&a)
        .output()
        .unwrap();
    assert!(!o.status.success());
}

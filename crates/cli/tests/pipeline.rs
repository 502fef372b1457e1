//! The built-in checkpoints and `dppo pipeline` end to end: the shipped teacher is reachable by
//! name from every command that takes a checkpoint, and the pipeline evaluates it, plays one
//! episode with a video, evaluates a student through the elevation map, continues the teacher's
//! training, and goes on where it stopped when rerun.

use std::path::Path;

mod common;

use common::dppo;

/// `dppo` with its built-ins unpacked under `cache`.
fn dppo_in(cache: &Path) -> std::process::Command {
    let mut c = dppo();
    c.env("DPPO_CACHE_DIR", cache);
    c
}

/// Runs `dppo ARGS --out OUT`, asserts that it succeeded and returns its stdout.
fn run_pipeline(cache: &Path, args: &[&str], out: &Path) -> String {
    let o = dppo_in(cache)
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    stdout
}

#[test]
fn the_pipeline_evaluates_plays_and_continues_the_built_in_teacher() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let out = dir.path().join("pipeline");

    // A student of the built-in teacher (no --teacher), for the pipeline's student step.
    let student = dir.path().join("student");
    let o = dppo_in(&cache)
        .args([
            "train",
            "--stage",
            "student",
            "--envs",
            "4",
            "--iterations",
            "1",
        ])
        .args([
            "--threads",
            "2",
            "--set",
            "train.num_steps_per_env=8",
            "--out",
        ])
        .arg(&student)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let cfg = std::fs::read_to_string(student.join("config.toml")).unwrap();
    let teacher = cfg
        .lines()
        .find(|l| l.starts_with("teacher = "))
        .unwrap_or_else(|| panic!("no teacher in {cfg}"));
    assert!(teacher.contains("cache/teacher-"), "{teacher}");
    // `dppo compare` evaluates humanoid runs with the robot they were trained with.
    let o = dppo_in(&cache)
        .args(["compare", "--robot"])
        .arg(dir.path().join("missing-robot.toml"))
        .arg(&student)
        .arg("--out")
        .arg(dir.path().join("cmp"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("missing-robot.toml"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    let args = [
        "pipeline",
        "--terrain",
        "flat:0",
        "--episodes",
        "1",
        "--iterations",
        "1",
        "--play-terrain",
        "flat:0",
        "--play-seconds",
        "1",
        "--threads",
        "2",
        "--student",
        student.to_str().unwrap(),
    ];
    run_pipeline(&cache, &args, &out);

    // The evaluation: the shipped teacher walks off a flat tile.
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("eval.json")).unwrap()).unwrap();
    let rows = report["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 1);
    assert_eq!(rows[0]["terrain"], "flat");
    assert_eq!(rows[0]["success_rate"], 1.0, "{report}");
    let eval_md = std::fs::read_to_string(out.join("eval.md")).unwrap();
    assert!(eval_md.contains("| flat | 0 |"));
    // A teacher acts on the clean scan: the perceived scan's error is labelled as not its own.
    assert_eq!(report["policy_reads_scan"], false);
    assert!(
        eval_md.contains("which this policy does not read"),
        "{eval_md}"
    );

    // The episode, with its charts and a video of 25 frames.
    for f in [
        "trajectory.csv",
        "velocity.png",
        "contacts.png",
        "video.gif",
        "still.png",
    ] {
        assert!(out.join("play").join(f).is_file(), "play/{f}");
    }
    let mut gif = gif::DecodeOptions::new()
        .read_info(std::fs::File::open(out.join("play/video.gif")).unwrap())
        .unwrap();
    let mut frames = 0;
    while gif.read_next_frame().unwrap().is_some() {
        frames += 1;
    }
    assert_eq!(frames, 25);

    // The training went one iteration past the shipped checkpoint, in the same run.
    let iteration = report["iteration"].as_u64().unwrap();
    let next = out
        .join("train")
        .join(format!("model_{}.json", iteration + 1));
    assert!(next.is_file(), "{} is missing", next.display());
    let csv = std::fs::read_to_string(out.join("train/progress.csv")).unwrap();
    assert_eq!(csv.lines().count(), 2, "{csv}");
    assert!(out.join("train/plots/return.png").is_file());

    // The student, through its depth camera and elevation map, on the same row.
    let student_report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("student_eval.json")).unwrap()).unwrap();
    assert_eq!(student_report["perception"], "elevation-map");
    assert_eq!(student_report["rows"].as_array().unwrap().len(), 1);
    assert!(student_report["scan_error"]["dots"].as_u64().unwrap() > 0);
    assert_eq!(student_report["policy_reads_scan"], true);
    assert!(
        !std::fs::read_to_string(out.join("student_eval.md"))
            .unwrap()
            .contains("does not read")
    );

    let readme = std::fs::read_to_string(out.join("README.md")).unwrap();
    assert!(
        readme.contains("## Student, through the elevation map"),
        "{readme}"
    );
    assert!(readme.contains("success 1.00"), "{readme}");
    // Rows by terrain type, level by level, not one name per row.
    assert!(readme.contains("| flat | 0 1.00 |"), "{readme}");
    let script = std::fs::read_to_string(out.join("commands.sh")).unwrap();
    assert!(
        script.contains("dppo eval --checkpoint teacher"),
        "{script}"
    );
    assert!(
        script.contains("dppo play --checkpoint teacher"),
        "{script}"
    );

    // Rerun: the finished steps are skipped, the training is already at its total.
    let stdout = run_pipeline(&cache, &args, &out);
    assert_eq!(stdout.matches("skipped (done:").count(), 3, "{stdout}");
    let csv_again = std::fs::read_to_string(out.join("train/progress.csv")).unwrap();
    assert_eq!(csv_again, csv);

    // Other settings in the same folder would mix two pipelines' results: refused.
    let mut other = args.to_vec();
    other[4] = "2";
    let o = dppo_in(&cache)
        .args(&other)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("episodes differs"), "{err}");
}

#[test]
fn the_built_in_teachers_and_student_export_by_name() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["teacher", "teacher-robust", "student"] {
        let onnx = dir.path().join(format!("{name}.onnx"));
        let o = dppo_in(&dir.path().join("cache"))
            .args(["export", "--checkpoint", name, "--onnx"])
            .arg(&onnx)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(
            &std::fs::read(dir.path().join(format!("{name}.vectors.json"))).unwrap(),
        )
        .unwrap();
        // The teachers read the clean scan, the student the perceived one.
        let scan = if name != "student" {
            "scan_clean"
        } else {
            "scan"
        };
        let inputs = &v["sets"][0]["inputs"];
        assert_eq!(
            inputs[scan].as_array().unwrap().len(),
            441,
            "{name}: {inputs}"
        );
    }
}

#[test]
fn a_name_that_is_not_a_built_in_stays_a_path() {
    let dir = tempfile::tempdir().unwrap();
    let o = dppo_in(dir.path())
        .args(["eval", "--checkpoint", "teachers", "--episodes", "1"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("no checkpoint at teachers"), "{err}");
    assert!(
        err.contains("built-in checkpoints: teacher, teacher-robust, student"),
        "{err}"
    );
}

/// A checkpoint whose run checkpointed closer together than an episode (each checkpoint
/// restarts the envs) cannot be trained on: refused before the pipeline evaluates anything.
#[test]
fn a_run_that_cannot_go_on_is_refused_before_the_pipeline_starts() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    // One iteration with a checkpoint every iteration: it ends by its first checkpoint.
    common::tiny_run_with(&run, &["runner.save_interval=1"]);
    let out = dir.path().join("pipeline");
    let o = dppo_in(&dir.path().join("cache"))
        .args(["pipeline", "--iterations", "3", "--checkpoint"])
        .arg(run.join("model_1"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        err.contains("cannot be continued") && err.contains("runner.save_interval = 1"),
        "{err}"
    );
    assert!(!out.exists(), "nothing was run");
}

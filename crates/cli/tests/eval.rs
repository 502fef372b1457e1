//! `dppo eval` end to end on a freshly trained checkpoint: JSON of the documented shape, the
//! same numbers for the same seed, and one-line errors for bad rows and missing checkpoints.

mod common;

use common::{dppo, tiny_run};

fn eval(args: &[&str]) -> std::process::Output {
    dppo()
        .args([
            "eval",
            "--threads",
            "2",
            "--set",
            "env.episode_length_s=2.0",
        ])
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn eval_reports_every_row_as_json_and_repeats_for_the_same_seed() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    tiny_run(&run);
    let run_s = run.to_str().unwrap();
    let args = [
        "--checkpoint",
        run_s,
        "--terrain",
        "flat:0",
        "--terrain",
        "stairs_up:6",
        "--episodes",
        "3",
        "--json",
    ];
    let o = eval(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(
        v["checkpoint"].as_str().unwrap().ends_with("model_1"),
        "{v}"
    );
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[0]["terrain"], "flat");
    assert_eq!(rows[1]["terrain"], "stairs_up");
    assert_eq!(rows[1]["level"], 6);
    assert!((rows[1]["parameter"].as_f64().unwrap() - 0.12).abs() < 1e-9);
    for r in rows {
        assert_eq!(r["episodes"], 3);
        let p = r["success_rate"].as_f64().unwrap();
        let ci = r["success_ci95"].as_array().unwrap();
        let (lo, hi) = (ci[0].as_f64().unwrap(), ci[1].as_f64().unwrap());
        assert!(lo <= p && p <= hi, "{r}");
        assert!((0.0..=1.0).contains(&r["fall_rate"].as_f64().unwrap()));
        assert!(r["mean_distance_m"].as_f64().unwrap() >= 0.0);
        for k in ["vx", "vy", "yaw"] {
            assert!(r["tracking_error"][k].as_f64().unwrap() >= 0.0, "{r}");
        }
    }
    let again = eval(&args);
    assert_eq!(o.stdout, again.stdout, "same seed, same report");

    // Pinned commands: a robot that barely moves is off by about the commanded speed.
    let slow = eval(&[
        "--checkpoint",
        run_s,
        "--terrain",
        "flat:0",
        "--episodes",
        "2",
        "--command",
        "0.1,0,0",
        "--json",
    ]);
    assert!(
        slow.status.success(),
        "{}",
        String::from_utf8_lossy(&slow.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&slow.stdout).unwrap();
    let err = v["rows"][0]["tracking_error"]["vx"].as_f64().unwrap();
    let default_err = rows[0]["tracking_error"]["vx"].as_f64().unwrap();
    assert!(
        err < default_err,
        "0.1 m/s: {err}, default commands: {default_err}"
    );

    // The Markdown table names every row.
    let md = eval(&args[..args.len() - 1]);
    let text = String::from_utf8_lossy(&md.stdout);
    assert!(
        text.contains("| flat | 0 |") && text.contains("| stairs_up | 6 |"),
        "{text}"
    );
}

#[test]
fn bad_rows_and_missing_checkpoints_are_one_line_errors() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().to_str().unwrap();
    let o = eval(&["--checkpoint", empty]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("holds no checkpoint"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");

    let run = dir.path().join("run");
    tiny_run(&run);
    let o = eval(&["--checkpoint", run.to_str().unwrap(), "--terrain", "stairs"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("unknown terrain type `stairs`"),
        "{err}"
    );
    let o = eval(&["--checkpoint", run.to_str().unwrap(), "--terrain", "gap:12"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("level 12"), "{err}");
}

/// Three iterations of a tiny training into `run`, evaluating every `eval_interval` (0: never).
fn train_tiny(run: &std::path::Path, eval_interval: u64) -> std::process::Output {
    dppo()
        .args([
            "train",
            "--envs",
            "4",
            "--iterations",
            "3",
            "--threads",
            "2",
        ])
        .args(["--set", "train.num_steps_per_env=8", "--set"])
        .arg(format!("runner.eval_interval={eval_interval}"))
        .args([
            "--set",
            "runner.eval_episodes=2",
            "--set",
            "env.episode_length_s=0.2",
        ])
        .arg("--out")
        .arg(run)
        .output()
        .unwrap()
}

#[test]
fn training_logs_the_suite_every_eval_interval_and_plot_draws_the_curves() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let o = train_tiny(&run, 2);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("eval at iteration 2") && !stdout.contains("eval at iteration 3"),
        "{stdout}"
    );
    let csv = std::fs::read_to_string(run.join("progress.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let col = header.iter().position(|h| *h == "Eval/episodes").unwrap();
    let evals: Vec<String> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(col).unwrap().to_string())
        .collect();
    // Every default terrain type at two levels, two episodes each; none at iteration 1.
    assert_eq!(evals, ["NaN", "36", "NaN"], "{csv}");
    assert!(header.contains(&"Episode/rew_tracking_x") && header.contains(&"Episode/distance_m"));

    // The evaluation is a monitor: without it the run trains to the same bytes (a training's
    // time budget may leave it out).
    let quiet = dir.path().join("quiet");
    let o = train_tiny(&quiet, 0);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in ["model_3.safetensors", "model_3.optim.safetensors"] {
        let (a, b) = (std::fs::read(run.join(f)), std::fs::read(quiet.join(f)));
        assert!(
            a.unwrap() == b.unwrap(),
            "{f} differs with the evaluation off"
        );
    }

    let o = dppo().arg("plot").arg(&run).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in [
        "return.png",
        "episode_length.png",
        "eval.png",
        "action_std.png",
    ] {
        let bytes = std::fs::read(run.join("plots").join(f)).unwrap();
        assert_eq!(&bytes[1..4], b"PNG", "{f}");
    }
    let o = dppo().arg("plot").arg(dir.path()).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("no progress.csv"),
        "{err}"
    );
}

/// `--perturb` runs every row under a perturbation, and the JSON rows name it; the robustness
/// suite runs its rows on flat:0 and stairs_up:6 plus the `--terrain` given; an unknown
/// perturbation, a value out of range or one the env cannot apply is a one-line error.
#[test]
fn perturbed_rows_name_their_perturbation_and_bad_ones_are_one_line_errors() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    tiny_run(&run);
    let run_s = run.to_str().unwrap();
    let o = eval(&[
        "--checkpoint",
        run_s,
        "--terrain",
        "flat:0",
        "--episodes",
        "1",
        "--json",
        "--perturb",
        "friction=0.3",
        "--perturb",
        "latency_ms=40",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rows = report["rows"].as_array().unwrap();
    let named: Vec<(String, f64)> = rows
        .iter()
        .map(|r| {
            (
                r["perturbation"].as_str().unwrap().to_string(),
                r["value"].as_f64().unwrap(),
            )
        })
        .collect();
    assert_eq!(
        named,
        [
            ("friction".to_string(), 0.3),
            ("latency_ms".to_string(), 40.0)
        ]
    );

    let o = eval(&[
        "--checkpoint",
        run_s,
        "--suite",
        "robustness",
        "--terrain",
        "gap:9",
        "--episodes",
        "1",
        "--json",
        "--set",
        "terrain.num_levels=10",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rows = report["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 17 * 3);
    assert_eq!(rows[0]["perturbation"], "nominal");
    assert!(rows[0]["value"].is_null());
    let terrains: Vec<&str> = rows[..3]
        .iter()
        .map(|r| r["terrain"].as_str().unwrap())
        .collect();
    assert_eq!(terrains, ["flat", "stairs_up", "gap"]);

    for (perturb, says) in [
        ("gravity=2", "unknown perturbation `gravity`"),
        ("friction=-1", "out of range"),
        ("payload", "needs a value"),
        ("latency_ms=12", "whole number of physics steps"),
    ] {
        let o = eval(&[
            "--checkpoint",
            run_s,
            "--terrain",
            "flat:0",
            "--perturb",
            perturb,
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains(says),
            "{perturb}: {err}"
        );
        assert_eq!(err.trim().lines().count(), 1, "{err}");
    }
    // A randomisation range the robot cannot take names its key.
    for (set, key) in [
        (
            "env.domain_rand.friction=[-0.5, 1.0]",
            "env.domain_rand.friction",
        ),
        (
            "env.domain_rand.action_latency_steps=[0, 40]",
            "env.domain_rand.action_latency_steps",
        ),
        (
            "env.domain_rand.pd_gain_scale=[0.0, 1.0]",
            "env.domain_rand.pd_gain_scale",
        ),
    ] {
        let o = eval(&["--checkpoint", run_s, "--terrain", "flat:0", "--set", set]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(key), "{set}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
    }
}

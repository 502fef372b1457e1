//! Resuming a run as a user would: no options needed, changed options refused, a damaged newest
//! checkpoint skipped by name, a run whose every minibatch fails stopped with a clear error, and
//! a student reading the elevation map in training resumed bit for bit.

use std::path::Path;
use std::process::{Command, Output};

fn dppo() -> Command {
    Command::new(env!("CARGO_BIN_EXE_dppo"))
}

fn train(out: &Path, args: &[&str]) -> Output {
    dppo()
        .args(["train", "--threads", "2", "--out"])
        .arg(out)
        .args(args)
        .output()
        .unwrap()
}

/// Episodes of 8 steps: every checkpoint (here every 8 steps) restarts the envs, and a config
/// whose episodes outlast that is refused.
const START: [&str; 10] = [
    "--envs",
    "4",
    "--iterations",
    "2",
    "--set",
    "runner.save_interval=1",
    "--set",
    "train.num_steps_per_env=8",
    "--set",
    "env.episode_length_s=0.16",
];

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn resume_needs_no_options_and_refuses_changed_ones() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let o = train(&run, &START);
    assert!(o.status.success(), "{}", stderr(&o));
    // The saved config supplies envs, steps and the save interval.
    let o = train(&run, &["--resume", "--iterations", "3"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(run.join("model_3.json").exists());
    assert!(String::from_utf8_lossy(&o.stdout).contains("4 envs × 8 steps"));
    // An explicit option that changes the run is an error naming it.
    let o = train(
        &run,
        &[
            "--resume",
            "--iterations",
            "4",
            "--set",
            "runner.save_interval=3",
        ],
    );
    assert!(!o.status.success());
    assert!(stderr(&o).contains("save_interval"), "{}", stderr(&o));
    // Repeating the original options is fine.
    let mut same = START.to_vec();
    same[3] = "4";
    same.push("--resume");
    let o = train(&run, &same);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn an_edited_config_toml_trains_the_resumed_run() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let o = train(&run, &START);
    assert!(o.status.success(), "{}", stderr(&o));
    // Going on from a checkpoint with other PPO settings: edit the run's config.toml.
    let cfg = run.join("config.toml");
    let text = std::fs::read_to_string(&cfg).unwrap();
    assert!(text.contains("entropy_coef = 0.01\n"));
    std::fs::write(
        &cfg,
        text.replace("entropy_coef = 0.01\n", "entropy_coef = 0.002\n"),
    )
    .unwrap();
    let o = train(&run, &["--resume", "--iterations", "3"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("entropy_coef = 0.002"),
        "{}",
        stderr(&o)
    );
    let sidecar = std::fs::read_to_string(run.join("model_3.json")).unwrap();
    assert!(
        sidecar.contains("\"entropy_coef\": 0.002") || sidecar.contains("\"entropy_coef\":0.002"),
        "the new checkpoint saved the new setting"
    );
}

#[test]
fn a_damaged_newest_checkpoint_is_skipped_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let base = dir.path().join("base");
    let o = train(&base, &START);
    assert!(o.status.success(), "{}", stderr(&o));
    for file in [
        "model_2.safetensors",
        "model_2.optim.safetensors",
        "model_2.json",
        "model_2.curriculum.json",
    ] {
        let run = dir.path().join(file);
        std::fs::create_dir(&run).unwrap();
        for e in std::fs::read_dir(&base).unwrap() {
            let p = e.unwrap().path();
            std::fs::copy(&p, run.join(p.file_name().unwrap())).unwrap();
        }
        let victim = run.join(file);
        let len = std::fs::metadata(&victim).unwrap().len();
        let f = std::fs::OpenOptions::new()
            .write(true)
            .open(&victim)
            .unwrap();
        f.set_len(len / 2).unwrap();
        let o = train(&run, &["--resume", "--iterations", "3"]);
        let err = stderr(&o);
        assert!(o.status.success(), "{file}: {err}");
        assert!(
            err.contains("resuming from") && err.contains("model_1") && err.contains("skipped"),
            "{file}: {err}"
        );
        assert!(err.contains("model_2"), "{file}: {err}");
        // The run went on from iteration 1 and rewrote model_2 whole.
        assert!(run.join("model_3.json").exists(), "{file}");
        let o = train(&run, &["--resume", "--iterations", "3"]);
        assert!(!stderr(&o).contains("skipped"), "{file}: {}", stderr(&o));
    }
}

#[test]
fn a_run_whose_every_minibatch_fails_stops_and_keeps_its_checkpoints() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut args = START.to_vec();
    args[3] = "8";
    args.extend(["--set", "env.rewards.orientation.weight=1e30"]);
    let o = train(&run, &args);
    let err = stderr(&o);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains("non-finite") && err.contains("last 3 iterations"),
        "{err}"
    );
    let errors: Vec<&str> = err.lines().filter(|l| l.starts_with("error: ")).collect();
    assert_eq!(errors.len(), 1, "{err}");
    assert!(errors[0].contains("model_2"), "{err}");
    // Stopped at iteration 3, before saving it; the earlier checkpoints are intact.
    assert!(run.join("model_2.json").exists());
    assert!(!run.join("model_3.json").exists());
}

#[test]
fn init_from_starts_a_new_run_from_a_checkpoint_with_its_own_config() {
    let dir = tempfile::tempdir().unwrap();
    let (first, next) = (dir.path().join("stage1"), dir.path().join("stage2"));
    let o = train(&first, &START);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = dppo()
        .args([
            "train",
            "--threads",
            "2",
            "--iterations",
            "3",
            "--init-from",
        ])
        .arg(&first)
        .arg("--out")
        .arg(&next)
        .args(["--envs", "4", "--set", "train.num_steps_per_env=8"])
        .args(["--set", "env.episode_length_s=0.16"])
        .args(["--set", "train.ppo.entropy_coef=0.002"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("starting from") && out.contains("model_2"),
        "{out}"
    );
    assert!(out.contains("iterations 2→3"), "counters go on: {out}");
    let sidecar = std::fs::read_to_string(next.join("model_3.json")).unwrap();
    assert!(
        sidecar.contains("\"total_env_steps\": 96"),
        "3 × 4 × 8 env steps"
    );
    assert!(sidecar.contains("0.002"), "the new run's settings");
    // A run length that is not past the checkpoint's iteration would train nothing.
    let o = train(
        &dir.path().join("short"),
        &[
            "--iterations",
            "2",
            "--init-from",
            first.to_str().unwrap(),
            "--envs",
            "4",
            "--set",
            "train.num_steps_per_env=8",
            "--set",
            "env.episode_length_s=0.16",
        ],
    );
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("pass --iterations above 2"),
        "{}",
        stderr(&o)
    );
    // A path that is no checkpoint is a one-line error.
    let o = dppo()
        .args(["train", "--iterations", "1", "--init-from"])
        .arg(dir.path().join("missing"))
        .arg("--out")
        .arg(dir.path().join("x"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert_eq!(stderr(&o).trim().lines().count(), 1, "{}", stderr(&o));
}

#[test]
fn resuming_a_folder_without_a_checkpoint_says_so_for_either_stage() {
    let dir = tempfile::tempdir().unwrap();
    for stage in ["teacher", "student"] {
        let o = train(
            dir.path(),
            &["--stage", stage, "--resume", "--iterations", "1"],
        );
        let err = stderr(&o);
        assert!(!o.status.success());
        assert!(err.contains("--resume: no checkpoint in"), "{stage}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{stage}: {err}");
    }
}

/// A student whose scan comes through the depth camera and the elevation map in training
/// (`configs/student_world.toml`): the camera's noise draws come from a stream of their own,
/// which the restart at a checkpoint boundary must re-seed with the env's stream, or a resumed
/// run drifts from one that ran straight through. The split run is started and resumed by one
/// command line, `--config` included (`--resume-or-start`): on the resume the run's own
/// `config.toml` (which names the teacher) is the config, not the file the run started from.
#[test]
fn a_student_reading_the_elevation_map_resumes_bit_for_bit() {
    let world = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/student_world.toml"
    );
    let dir = tempfile::tempdir().unwrap();
    let run = |out: &Path, iterations: &str, how: &[&str]| {
        let args = [
            "--stage",
            "student",
            "--config",
            world,
            "--envs",
            "4",
            "--iterations",
            iterations,
            "--set",
            "runner.save_interval=2",
            "--set",
            "runner.eval_interval=0",
            "--set",
            "train.num_steps_per_env=8",
            "--set",
            "env.episode_length_s=0.32",
        ];
        let o = train(out, &[how, &args[..]].concat());
        assert!(o.status.success(), "{}", stderr(&o));
    };
    let (straight, split) = (dir.path().join("straight"), dir.path().join("split"));
    run(&straight, "4", &[]);
    run(&split, "2", &["--resume-or-start"]);
    assert!(split.join("model_2.safetensors").is_file());
    run(&split, "4", &["--resume-or-start"]);
    let a = std::fs::read(straight.join("model_4.safetensors")).unwrap();
    let b = std::fs::read(split.join("model_4.safetensors")).unwrap();
    assert!(a == b, "the resumed student differs from the straight one");
}

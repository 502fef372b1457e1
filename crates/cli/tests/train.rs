//! The `dppo` binary end to end: a training run killed mid-way and resumed ends bit-identical to
//! one that ran straight through; logs are written; bad input is a one-line error.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn dppo() -> Command {
    Command::new(env!("CARGO_BIN_EXE_dppo"))
}

// With mirror augmentation on, so that the resume check covers the symmetric normaliser and
// the augmented update too. Episodes of 16 steps: no longer than the 16 steps between two
// checkpoints, each of which restarts the envs.
const SMALL: [&str; 14] = [
    "--envs",
    "4",
    "--iterations",
    "6",
    "--threads",
    "2",
    "--set",
    "runner.save_interval=2",
    "--set",
    "train.num_steps_per_env=8",
    "--set",
    "train.ppo.mirror_augmentation=true",
    "--set",
    "env.episode_length_s=0.32",
];

fn train(out: &Path, extra: &[&str]) -> std::process::Output {
    dppo()
        .arg("train")
        .args(SMALL)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn a_killed_and_resumed_run_matches_a_straight_run_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("straight"), dir.path().join("killed"));
    let straight = train(&a, &[]);
    assert!(
        straight.status.success(),
        "{}",
        String::from_utf8_lossy(&straight.stderr)
    );

    // Kill -9 the second run as soon as its first checkpoint is complete.
    let mut child = dppo()
        .arg("train")
        .args(SMALL)
        .arg("--out")
        .arg(&b)
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while !b.join("model_2.json").exists() {
        assert!(
            t.elapsed() < Duration::from_secs(120),
            "no checkpoint appeared"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let resumed = train(&b, &["--resume"]);
    assert!(
        resumed.status.success(),
        "{}",
        String::from_utf8_lossy(&resumed.stderr)
    );

    for file in [
        "model_6.safetensors",
        "model_6.optim.safetensors",
        "model_6.curriculum.json",
    ] {
        let x = std::fs::read(a.join(file)).unwrap();
        let y = std::fs::read(b.join(file)).unwrap();
        assert!(
            x == y,
            "{file} differs between the straight and the resumed run"
        );
    }
    // The learner's sidecars agree too (apart from nothing: they hold no wall-clock data).
    assert_eq!(
        std::fs::read(a.join("model_6.json")).unwrap(),
        std::fs::read(b.join("model_6.json")).unwrap()
    );

    // Logs: one CSV row per iteration in the straight run, TensorBoard events present.
    let csv = std::fs::read_to_string(a.join("progress.csv")).unwrap();
    assert_eq!(csv.lines().count(), 7, "{csv}");
    let events: Vec<_> = std::fs::read_dir(&a)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| {
            e.file_name()
                .to_string_lossy()
                .starts_with("events.out.tfevents")
        })
        .collect();
    assert_eq!(events.len(), 1);
    let scalars = dppo_metrics::read_scalars(&events[0].path()).unwrap();
    assert!(
        scalars
            .iter()
            .any(|(step, tag, _)| *step == 6 && tag == "Loss/value_function")
    );
    // The killed run's CSV has each iteration once, though iterations after its checkpoint ran twice.
    let csv_b = std::fs::read_to_string(b.join("progress.csv")).unwrap();
    let iters: Vec<&str> = csv_b
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert_eq!(iters, ["1", "2", "3", "4", "5", "6"], "{csv_b}");
    // The resumed run refuses to start over an existing run without --resume.
    let again = train(&b, &[]);
    assert!(!again.status.success());
}

#[test]
fn bad_input_is_a_one_line_error() {
    let cases: [&[&str]; 6] = [
        &["config", "show", "--set", "env.rewards.termination=nan"],
        &["config", "show", "--set", "env.num_env=3"],
        &["config", "show", "--set", "env.sim_dt=-1"],
        &["config", "show", "--config", "/nonexistent.toml"],
        &["train", "--resume", "--out", "/nonexistent-dppo-run"],
        &["demo", "--robot", "/nonexistent/robot.toml"],
    ];
    for args in cases {
        let out = dppo().args(args).output().unwrap();
        assert!(!out.status.success(), "{args:?} succeeded");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
        assert!(err.starts_with("error: "), "{args:?}: {err}");
    }
}

/// Every checkpoint restarts the envs, so a training whose checkpoints come closer together
/// than an episode would cut every episode: refused before it starts, leaving no folder.
#[test]
fn checkpoints_closer_than_an_episode_are_refused_before_training() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let o = dppo()
        .args(["train", "--envs", "4", "--iterations", "20", "--out"])
        .arg(&run)
        .args(["--set", "runner.save_interval=10"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        err.contains("runner.save_interval = 10") && err.contains("≥ 42"),
        "{err}"
    );
    assert!(!run.exists(), "a refused run leaves no folder");
}

/// A student whose observations mean something else than its teacher's — the scan grid's
/// spacing, an observation scale; the group widths alone would pass — is refused before it
/// trains, naming the key; a noisier world than the teacher's is a student's to have.
#[test]
fn a_student_that_observes_otherwise_than_its_teacher_is_refused_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let student = |set: &str, out: &str| {
        dppo()
            .args([
                "train", "--stage", "student", "--method", "dppo", "--envs", "4",
            ])
            .args([
                "--iterations",
                "1",
                "--threads",
                "1",
                "--set",
                "runner.eval_interval=0",
            ])
            .args(["--set", set, "--out"])
            .arg(dir.path().join(out))
            .output()
            .unwrap()
    };
    for (i, (set, key)) in [
        ("env.scan.spacing=0.12", "env.scan.spacing = 0.12"),
        (
            "env.observations.dof_vel_scale=0.1",
            "env.observations.dof_vel_scale = 0.1",
        ),
    ]
    .into_iter()
    .enumerate()
    {
        let o = student(set, &format!("refused-{i}"));
        assert!(!o.status.success(), "{set} trained");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(
            err.contains(key) && err.contains("differs from its teacher's"),
            "{err}"
        );
    }
    let o = student("env.observations.noise_level=1.0", "noisier");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// A run trained with `--robot` records it in its `config.toml`: a resume without `--robot`
/// builds that robot, a resume with another is refused, and a student of the built-in robot
/// is refused that teacher, naming both robots.
#[test]
fn a_run_remembers_its_robot() {
    let dir = tempfile::tempdir().unwrap();
    let robot = std::path::absolute(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../locomotion/assets/tienkung18/tienkung18.toml"
    ))
    .unwrap();
    let run = dir.path().join("run");
    let tiny = |extra: &[&str], out: &Path| {
        dppo()
            .args(["train", "--envs", "4", "--threads", "1"])
            .args([
                "--set",
                "runner.save_interval=1",
                "--set",
                "runner.eval_interval=0",
            ])
            .args(["--set", "train.num_steps_per_env=8"])
            .args(["--set", "env.episode_length_s=0.16", "--out"])
            .arg(out)
            .args(extra)
            .output()
            .unwrap()
    };
    let ok = |o: std::process::Output| {
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    ok(tiny(
        &["--iterations", "1", "--robot", robot.to_str().unwrap()],
        &run,
    ));
    let saved = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(
        saved.contains(&format!("robot = \"{}\"", robot.display())),
        "{saved}"
    );
    ok(tiny(&["--iterations", "2", "--resume"], &run));
    let copy = dir.path().join("copy");
    std::fs::create_dir(&copy).unwrap();
    for f in std::fs::read_dir(robot.parent().unwrap()).unwrap() {
        let f = f.unwrap().path();
        if f.is_file() {
            std::fs::copy(&f, copy.join(f.file_name().unwrap())).unwrap();
        }
    }
    let other = copy.join("tienkung18.toml");
    let o = tiny(
        &[
            "--iterations",
            "3",
            "--resume",
            "--robot",
            other.to_str().unwrap(),
        ],
        &run,
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("robot = "), "{err}");
    let o = dppo()
        .args(["train", "--stage", "student", "--teacher"])
        .arg(&run)
        .args([
            "--envs",
            "4",
            "--iterations",
            "1",
            "--threads",
            "1",
            "--out",
        ])
        .arg(dir.path().join("student"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "a student of another robot trained");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        err.contains("the built-in humanoid") && err.contains(&robot.display().to_string()),
        "{err}"
    );
}

#[test]
fn config_show_prints_the_effective_config() {
    let out = dppo()
        .args(["config", "show", "--set", "env.num_envs=7", "--seed", "5"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("num_envs = 7") && text.starts_with("task = \"humanoid\"\nseed = 5"),
        "{text}"
    );
}

/// A run folder is held by the training writing it: a second `dppo train` into it is refused
/// in one line naming the holder's pid, and once the holder is killed (its lock left behind)
/// the next training takes the lock over and resumes.
#[test]
fn a_run_folder_is_locked_while_a_training_writes_it() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut first = dppo()
        .args([
            "train",
            "--envs",
            "8",
            "--iterations",
            "100000",
            "--threads",
            "1",
        ])
        .args([
            "--set",
            "runner.save_interval=1",
            "--set",
            "runner.eval_interval=0",
            "--set",
            "env.episode_length_s=0.48",
        ])
        .arg("--out")
        .arg(&run)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let lock = run.join("dppo.lock");
    let t0 = std::time::Instant::now();
    while !(lock.is_file() && run.join("model_1.json").is_file()) {
        assert!(
            t0.elapsed().as_secs() < 300,
            "the first training never checkpointed"
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let o = dppo()
        .args(["train", "--resume", "--out"])
        .arg(&run)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    let holder = format!("in use by another training (pid {}", first.id());
    assert!(!o.status.success() && err.contains(&holder), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");

    first.kill().unwrap();
    first.wait().unwrap();
    assert!(lock.is_file(), "a killed training leaves its lock");
    let o = dppo()
        .args([
            "train",
            "--resume-or-start",
            "--iterations",
            "100001",
            "--out",
        ])
        .arg(&run)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .and_then(|mut c| {
            // It took the lock over and trains; stop it once it has written its own lock.
            let t0 = std::time::Instant::now();
            loop {
                let held = std::fs::read_to_string(&lock).unwrap_or_default();
                if held.starts_with(&format!("{} ", c.id())) {
                    break;
                }
                assert!(
                    t0.elapsed().as_secs() < 120,
                    "the lock was not taken over: {held}"
                );
                std::thread::sleep(std::time::Duration::from_millis(50));
            }
            c.kill()?;
            c.wait_with_output()
        })
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("taking over the lock"), "{err}");
}

/// A run with a `[[schedule]]` — a reward weight and the entropy changed at 2, the gait's
/// phase-rate action added and the terrain changed at 4 — ends bit-identical whether it ran
/// straight through, was resumed at the first boundary, or resumed at the second (where the
/// action is added from the checkpoint instead of in memory); the log and TensorBoard mark the
/// boundaries.
#[test]
fn a_scheduled_run_resumed_at_its_boundaries_matches_a_straight_run() {
    let dir = tempfile::tempdir().unwrap();
    let recipe = dir.path().join("recipe.toml");
    std::fs::write(
        &recipe,
        "[env.rewards]\ntracking_weights = [1.0, 0.5, 0.5]\n\
         [[schedule]]\nat = 2\nset.env.rewards.tracking_weights = [1.0, 0.5, 1.0]\n\
         set.train.ppo.entropy_coef = 0.0\n\
         [[schedule]]\nat = 4\nset.env.gait.phase_rate_action = [0.5, 1.5]\n\
         set.terrain.types = [\"flat\", \"stairs_up\"]\n",
    )
    .unwrap();
    let recipe = recipe.to_str().unwrap();
    // SMALL, stopping at `until` iterations.
    let run_until = |out: &Path, until: &str, extra: &[&str]| {
        let mut args: Vec<&str> = SMALL.to_vec();
        args[3] = until;
        let o = dppo()
            .arg("train")
            .args(&args)
            .args(["--config", recipe, "--out"])
            .arg(out)
            .args(extra)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    let run = |out: &Path, extra: &[&str]| run_until(out, "6", extra);
    let (a, b, c) = (
        dir.path().join("straight"),
        dir.path().join("resumed-at-2"),
        dir.path().join("resumed-at-4"),
    );
    let log = run(&a, &[]);
    assert!(
        log.contains("schedule: stage 1 of 2 begins after iteration 2")
            && log.contains("env.rewards.tracking_weights = [1.0, 0.5, 1.0]")
            && log.contains("schedule: stage 2 of 2 begins after iteration 4"),
        "{log}"
    );
    run_until(&b, "2", &[]);
    let log_b = run(&b, &["--resume"]);
    assert!(log_b.contains("stage 1 of 2 (from iteration 2)"), "{log_b}");
    run_until(&c, "4", &[]);
    run(&c, &["--resume"]);
    let meta = |run: &Path, n| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(run.join(format!("model_{n}.json"))).unwrap())
            .unwrap()
    };
    assert_eq!(meta(&a, 4)["action_dim"], 18);
    assert_eq!(meta(&a, 6)["action_dim"], 19);
    for run in [&b, &c] {
        for file in [
            "model_6.safetensors",
            "model_6.optim.safetensors",
            "model_6.json",
            "model_6.curriculum.json",
        ] {
            assert!(
                std::fs::read(a.join(file)).unwrap() == std::fs::read(run.join(file)).unwrap(),
                "{file} of {} differs from the straight run's",
                run.display()
            );
        }
    }
    // The run's config.toml keeps the whole schedule.
    let saved = std::fs::read_to_string(a.join("config.toml")).unwrap();
    assert_eq!(saved.matches("[[schedule]]").count(), 2, "{saved}");
    let events = std::fs::read_dir(&a)
        .unwrap()
        .filter_map(|e| e.ok())
        .find(|e| {
            e.file_name()
                .to_string_lossy()
                .starts_with("events.out.tfevents")
        })
        .unwrap();
    let stages: Vec<(i64, f64)> = dppo_metrics::read_scalars(&events.path())
        .unwrap()
        .into_iter()
        .filter(|(_, tag, _)| tag == "Train/stage")
        .map(|(step, _, v)| (step, v as f64))
        .collect();
    assert_eq!(
        stages,
        [(1, 0.0), (2, 0.0), (3, 1.0), (4, 1.0), (5, 2.0), (6, 2.0)]
    );
}

//! Stage 2 end to end through the binary, on the built-in perceptive task: a teacher, the three
//! students of the paper's table at one budget, `dppo compare` over their run folders (table,
//! JSON, plots), an exact student resume, and the refusals of runs that cannot be compared.

mod common;

use std::path::Path;

use common::dppo;

fn train(out: &Path, args: &[&str]) {
    let o = dppo()
        .args(["train", "--task", "pit-jumper", "--threads", "1", "--out"])
        .arg(out)
        .args(args)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

fn student(out: &Path, teacher: &Path, method: &str, iterations: &str) {
    let t = teacher.to_str().unwrap();
    train(
        out,
        &[
            "--stage",
            "student",
            "--method",
            method,
            "--teacher",
            t,
            "--iterations",
            iterations,
        ],
    );
}

/// The first iteration of `run` whose training-time evaluation returned at least `target`.
fn first_eval_reaching(run: &Path, target: f64) -> Option<u64> {
    let csv = std::fs::read_to_string(run.join("progress.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = header
        .iter()
        .position(|c| *c == "Eval/mean_return")
        .unwrap();
    lines.find_map(|l| {
        let v: Vec<&str> = l.split(',').collect();
        let ret: f64 = v[col].parse().unwrap_or(f64::NAN);
        (ret >= target).then(|| v[0].parse().unwrap())
    })
}

fn compare(runs: &[&Path], out: &Path) -> std::process::Output {
    dppo()
        .args(["compare", "--threads", "1", "--out"])
        .arg(out)
        .args(runs)
        .output()
        .unwrap()
}

#[test]
fn teacher_students_and_their_comparison() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let teacher = d.join("teacher");
    train(&teacher, &[]);
    let methods = ["dppo", "distill", "rl"];
    for m in methods {
        student(&d.join(m), &teacher, m, "50");
    }
    let text = std::fs::read_to_string(d.join("dppo/config.toml")).unwrap();
    assert!(
        text.contains("[train.student]") && text.contains("method = \"dppo\""),
        "{text}"
    );

    let out = d.join("cmp");
    let runs: Vec<_> = methods.iter().map(|m| d.join(m)).collect();
    let refs: Vec<&Path> = runs.iter().map(|p| p.as_path()).collect();
    let o = compare(&refs, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(out.join("comparison.md")).unwrap();
    for m in methods {
        assert!(md.contains(&format!("| {m} | 1 |")), "{md}");
    }
    for png in ["learning_curves.png", "noise_robustness.png"] {
        assert!(
            std::fs::metadata(out.join(png)).unwrap().len() > 10_000,
            "{png}"
        );
    }
    let table: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("comparison.json")).unwrap()).unwrap();
    // The mean of `field` in method `m`'s row (None where the table has null).
    let mean = |m: &str, field: &str| {
        table["rows"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["method"] == m)
            .unwrap()[field]["mean"]
            .as_f64()
    };
    let success = |m: &str| mean(m, "success").unwrap();
    // Without RL the student stays behind (measured with these seeds: dppo 0.94, distill 0.51).
    assert!(success("dppo") >= success("distill") + 0.1, "{md}");
    // From scratch, RL alone needs far more iterations to come near the teacher's return (the
    // paper's training difficulty), read off the training-time evaluations: the first at 80 %
    // of the teacher's return. Measured with two roundings of the kernels: dppo at iteration 5
    // both times (97 % and 82 % of it), rl never within the 50 (73 % at best) and at 50 (81 %).
    // The table's own difficulty (90 %, held to the end) and the final successes are not
    // compared: at one seed they swing with the rounding (dppo 0.95 and 0.79, rl 0.50 and
    // 0.64 have been measured).
    let teacher_return = table["teacher_return"].as_f64().unwrap();
    let first_near = |m: &str| first_eval_reaching(&d.join(m), 0.8 * teacher_return);
    let dppo_at = first_near("dppo").expect("dppo comes near the teacher's return");
    assert!(
        first_near("rl").is_none_or(|rl| rl >= 5 * dppo_at),
        "dppo at {dppo_at}, rl at {:?}\n{md}",
        first_near("rl")
    );
    // The robustness evaluations are cached beside each run.
    assert!(d.join("dppo/robustness.json").is_file());

    // A student killed and resumed ends where one that ran straight through does.
    let split = d.join("split");
    student(&split, &teacher, "dppo", "20");
    // The run's folder says it is a student's: `--resume` needs no `--stage`.
    train(&split, &["--resume", "--iterations", "50"]);
    let a = std::fs::read(d.join("dppo/model_50.safetensors")).unwrap();
    let b = std::fs::read(split.join("model_50.safetensors")).unwrap();
    assert!(
        a == b,
        "a resumed student differs from one that ran straight through"
    );

    // Runs that cannot be compared are refused by name.
    let short = d.join("short");
    student(&short, &teacher, "rl", "10");
    let o = compare(&[&runs[0], &short], &out);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("budget") && err.contains("short"),
        "{err}"
    );
    let cfg = short.join("config.toml");
    let text = std::fs::read_to_string(&cfg).unwrap();
    std::fs::write(&cfg, text.replace("iterations = 10", "iterations = 50")).unwrap();
    let o = compare(&[&runs[0], &short], &out);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("incomplete"), "{err}");
    // Naming the other stage on resume is refused.
    let o = dppo()
        .args([
            "train",
            "--task",
            "pit-jumper",
            "--threads",
            "1",
            "--stage",
            "teacher",
        ])
        .args(["--resume", "--out"])
        .arg(&split)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("student's run"),
        "{err}"
    );
    let o = compare(&[&teacher], &out);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("teacher's run"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}

//! Helpers shared by the `dppo` end-to-end tests.
#![allow(dead_code)]

use std::path::Path;
use std::process::Command;

/// The `dppo` binary under test.
pub fn dppo() -> Command {
    Command::new(env!("CARGO_BIN_EXE_dppo"))
}

/// A one-iteration training run of 4 envs × 8 steps into `out`: a fresh checkpoint to run.
pub fn tiny_run(out: &Path) {
    tiny_run_with(out, &[]);
}

/// [`tiny_run`] with config keys set (`KEY=VALUE`, as `--set` takes them).
pub fn tiny_run_with(out: &Path, sets: &[&str]) {
    let mut cmd = dppo();
    cmd.args([
        "train",
        "--envs",
        "4",
        "--iterations",
        "1",
        "--threads",
        "2",
    ]);
    for s in sets {
        cmd.args(["--set", s]);
    }
    let o = cmd
        .args(["--set", "train.num_steps_per_env=8", "--out"])
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

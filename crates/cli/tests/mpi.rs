//! Data-parallel training under `mpirun` (the `mpi` feature): two ranks train one policy, a
//! run of two ranks killed and resumed ends bit-identical to one that ran straight through,
//! the ranks' weights are checked equal at every checkpoint, and ranks that cannot train
//! together are refused in one line. Without the feature, a binary started by `mpirun` says
//! how to build one that can.

mod common;

#[cfg(feature = "mpi")]
use std::path::Path;
#[cfg(feature = "mpi")]
use std::process::{Command, Output};

use common::dppo;

/// A tiny run's options: `envs` envs in all, 8 steps, a checkpoint every 2 iterations (which
/// restarts the envs, so episodes last no longer: 16 steps).
fn tiny(envs: &str, iterations: &str) -> Vec<String> {
    [
        "train",
        "--envs",
        envs,
        "--iterations",
        iterations,
        "--threads",
        "1",
        "--seed",
        "3",
        "--set",
        "runner.save_interval=2",
        "--set",
        "runner.eval_interval=0",
        "--set",
        "train.num_steps_per_env=8",
        "--set",
        "env.episode_length_s=0.32",
    ]
    .map(String::from)
    .to_vec()
}

/// Every file of a two-rank run's checkpoint after 4 iterations.
#[cfg(feature = "mpi")]
const CHECKPOINT_4: [&str; 5] = [
    "model_4.safetensors",
    "model_4.optim.safetensors",
    "model_4.json",
    "model_4.curriculum.json",
    "model_4.curriculum.rank1.json",
];

/// `mpirun -np n dppo ARGS --out out`, or `None` (with the reason printed) where there is no
/// `mpirun`.
#[cfg(feature = "mpi")]
fn mpirun(n: usize, args: &[String], out: &Path) -> Option<Output> {
    if Command::new("mpirun").arg("--version").output().is_err() {
        eprintln!("skipped: no mpirun on this machine (scripts/setup installs OpenMPI)");
        return None;
    }
    Some(
        Command::new("mpirun")
            .args(["--allow-run-as-root", "--oversubscribe", "-np"])
            .arg(n.to_string())
            .arg(env!("CARGO_BIN_EXE_dppo"))
            .args(args)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap(),
    )
}

#[cfg(feature = "mpi")]
fn ok(o: Output) -> String {
    assert!(
        o.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[cfg(feature = "mpi")]
#[test]
fn two_ranks_train_one_policy_and_resume_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("straight"), dir.path().join("resumed"));
    let Some(o) = mpirun(2, &tiny("16", "4"), &a) else {
        return;
    };
    let log = ok(o);
    assert!(log.contains("8 envs × 8 steps on each of 2 ranks"), "{log}");
    // Rank 0 alone logs: one line per iteration.
    assert_eq!(log.matches("it     4/4").count(), 1, "{log}");
    ok(mpirun(2, &tiny("16", "2"), &b).unwrap());
    let mut resume = tiny("16", "4");
    resume.push("--resume".into());
    ok(mpirun(2, &resume, &b).unwrap());
    for file in CHECKPOINT_4 {
        assert!(
            std::fs::read(a.join(file)).unwrap() == std::fs::read(b.join(file)).unwrap(),
            "{file} differs between the straight and the resumed run"
        );
    }
    // The run counts every rank's env steps: 4 iterations × 16 envs × 8 steps.
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(a.join("model_4.json")).unwrap()).unwrap();
    assert_eq!(meta["total_env_steps"], 4 * 16 * 8);
    // Resumed by one process, the two ranks' curricula do not fit its 16 envs: a fresh one.
    let one = dppo()
        .args(tiny("16", "6"))
        .args(["--resume", "--out"])
        .arg(&a)
        .output()
        .unwrap();
    let text = ok(one);
    assert!(text.contains("the curriculum starts afresh"), "{text}");
}

#[cfg(feature = "mpi")]
#[test]
fn ranks_that_cannot_train_together_are_refused_in_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let Some(o) = mpirun(2, &tiny("15", "2"), &dir.path().join("odd")) else {
        return;
    };
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("does not split over 2 ranks"), "{err}");
    // Two ranks with different options (MPMD: `-np 1 A : -np 1 B`).
    let out = dir.path().join("mixed");
    let args = tiny("16", "2");
    let o = Command::new("mpirun")
        .args(["--allow-run-as-root", "--oversubscribe", "-np", "1"])
        .arg(env!("CARGO_BIN_EXE_dppo"))
        .args(&args)
        .arg("--out")
        .arg(&out)
        .args([":", "-np", "1"])
        .arg(env!("CARGO_BIN_EXE_dppo"))
        .args(&args)
        .args(["--set", "train.ppo.entropy_coef=0.5", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("rank 1 differs from rank 0 in its config")
            && err.contains("the ranks must be started with the same options"),
        "{err}"
    );
    assert!(!out.join("model_2.json").exists());
}

/// Two "hosts" on this machine: two network namespaces joined by a veth pair, each with its own
/// address. `mpirun` runs in the first; its remote-shell agent enters the second where `ssh`
/// would log in to another machine, and the ranks talk over TCP only (`btl tcp,self`), as
/// across a cluster's network. Removed again when the test ends.
#[cfg(feature = "mpi")]
struct TwoHosts {
    names: [String; 2],
    addrs: [String; 2],
    subnet: String,
    agent: std::path::PathBuf,
}

#[cfg(feature = "mpi")]
impl TwoHosts {
    /// The two namespaces, or `None` with the reason where they cannot be made (not root, no
    /// `ip`).
    fn new(dir: &Path) -> Option<Self> {
        let ip = |args: &[&str]| {
            Command::new("ip")
                .args(args)
                .output()
                .is_ok_and(|o| o.status.success())
        };
        let id = std::process::id();
        let net = id % 250 + 1;
        let names = [format!("dppo{id}a"), format!("dppo{id}b")];
        let addrs = [format!("10.77.{net}.1"), format!("10.77.{net}.2")];
        if !ip(&["netns", "add", &names[0]]) {
            eprintln!("skipped: cannot create network namespaces here (needs root and `ip`)");
            return None;
        }
        let hosts = Self {
            subnet: format!("10.77.{net}.0/24"),
            agent: dir.join("ns-agent.sh"),
            names,
            addrs,
        };
        let [a, b] = &hosts.names;
        let (va, vb) = (format!("v{id}a"), format!("v{id}b"));
        let made = ip(&["netns", "add", b])
            && ip(&["link", "add", &va, "type", "veth", "peer", "name", &vb])
            && ip(&["link", "set", &va, "netns", a])
            && ip(&["link", "set", &vb, "netns", b]);
        let made = made
            && [(a, &va, &hosts.addrs[0]), (b, &vb, &hosts.addrs[1])]
                .iter()
                .all(|(ns, dev, addr)| {
                    ip(&["-n", ns, "addr", "add", &format!("{addr}/24"), "dev", dev])
                        && ip(&["-n", ns, "link", "set", dev, "up"])
                        && ip(&["-n", ns, "link", "set", "lo", "up"])
                });
        assert!(made, "could not join the two namespaces");
        let script = format!(
            "#!/bin/sh\n# mpirun's remote shell: host {} is namespace {a}, {} is {b}.\nhost=\"$1\"; shift\ncase \"$host\" in\n  {}) ns={a} ;;\n  {}) ns={b} ;;\n  *) echo \"unknown host $host\" >&2; exit 1 ;;\nesac\nexec ip netns exec \"$ns\" sh -c \"$*\"\n",
            hosts.addrs[0], hosts.addrs[1], hosts.addrs[0], hosts.addrs[1]
        );
        std::fs::write(&hosts.agent, script).unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&hosts.agent, std::fs::Permissions::from_mode(0o755)).unwrap();
        Some(hosts)
    }

    /// `mpirun` of one rank on each host: `dppo ARGS --out out`.
    fn mpirun(&self, args: &[String], out: &Path) -> Output {
        Command::new("ip")
            .args([
                "netns",
                "exec",
                &self.names[0],
                "mpirun",
                "--allow-run-as-root",
            ])
            .args(["--host", &self.addrs.join(","), "-np", "2"])
            .args(["--mca", "plm_rsh_agent"])
            .arg(&self.agent)
            .args(["--mca", "btl", "tcp,self"])
            .args(["--mca", "btl_tcp_if_include", &self.subnet])
            .args(["--mca", "oob_tcp_if_include", &self.subnet])
            .arg(env!("CARGO_BIN_EXE_dppo"))
            .args(args)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap()
    }
}

#[cfg(feature = "mpi")]
impl Drop for TwoHosts {
    fn drop(&mut self) {
        // Deleting a namespace deletes its end of the veth pair, and with it the other end.
        for n in &self.names {
            let _ = Command::new("ip").args(["netns", "del", n]).output();
        }
    }
}

/// Two ranks on two hosts, over TCP, train the same tiny run as two ranks on one host do:
/// the same weights, optimiser state and curricula, byte for byte.
#[cfg(feature = "mpi")]
#[test]
fn two_hosts_over_tcp_train_what_one_host_trains() {
    let dir = tempfile::tempdir().unwrap();
    let Some(hosts) = TwoHosts::new(dir.path()) else {
        return;
    };
    let (one, two) = (dir.path().join("one-host"), dir.path().join("two-hosts"));
    let Some(o) = mpirun(2, &tiny("16", "4"), &one) else {
        return;
    };
    ok(o);
    let log = ok(hosts.mpirun(&tiny("16", "4"), &two));
    assert!(log.contains("on each of 2 ranks"), "{log}");
    for file in CHECKPOINT_4 {
        assert!(
            std::fs::read(one.join(file)).unwrap() == std::fs::read(two.join(file)).unwrap(),
            "{file} differs between one host and two"
        );
    }
}

/// A rank killed mid-run ends the run: `mpirun` stops the other ranks and names the rank and
/// the signal in one line, the checkpoints written before it are intact, and `--resume` goes on
/// from the newest.
#[cfg(feature = "mpi")]
#[test]
fn a_rank_killed_mid_run_ends_the_run_and_its_checkpoints_resume() {
    if Command::new("mpirun").arg("--version").output().is_err() {
        eprintln!("skipped: no mpirun on this machine (scripts/setup installs OpenMPI)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("killed");
    let child = Command::new("mpirun")
        .args(["--allow-run-as-root", "--oversubscribe", "-np", "2"])
        .arg(env!("CARGO_BIN_EXE_dppo"))
        .args(tiny("16", "400"))
        .arg("--out")
        .arg(&out)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    while !out.join("model_2.json").exists() {
        assert!(t0.elapsed().as_secs() < 120, "no checkpoint within 120 s");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    // The processes of this run (their command line names its folder; not mpirun itself).
    let ranks = || -> Vec<(u32, Vec<u8>)> {
        let has = |hay: &[u8], needle: &[u8]| hay.windows(needle.len()).any(|w| w == needle);
        std::fs::read_dir("/proc")
            .unwrap()
            .filter_map(|e| e.ok()?.file_name().to_str()?.parse::<u32>().ok())
            .filter_map(|pid| {
                let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
                let ours = has(&cmd, out.as_os_str().as_encoded_bytes()) && !has(&cmd, b"mpirun");
                let env = std::fs::read(format!("/proc/{pid}/environ")).ok()?;
                ours.then_some((pid, env))
            })
            .collect()
    };
    let rank1 = ranks()
        .into_iter()
        .find(|(_, env)| env.windows(23).any(|w| w == b"OMPI_COMM_WORLD_RANK=1\0"))
        .expect("rank 1's process")
        .0;
    assert!(
        Command::new("kill")
            .args(["-KILL", &rank1.to_string()])
            .status()
            .unwrap()
            .success()
    );
    let o = child.wait_with_output().unwrap();
    assert!(!o.status.success(), "the run went on without rank 1");
    let err = String::from_utf8_lossy(&o.stderr);
    let line = err
        .lines()
        .find(|l| l.contains("rank 1") && l.contains("signal 9"))
        .unwrap_or_else(|| panic!("no line names rank 1 and its signal:\n{err}"));
    eprintln!("mpirun said: {}", line.trim());
    // mpirun may return while it still tears rank 0 down; the lock is free once it is gone.
    let t0 = std::time::Instant::now();
    while !ranks().is_empty() {
        assert!(
            t0.elapsed().as_secs() < 60,
            "the ranks outlived mpirun by 60 s"
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    // Resumed, the run goes on from its newest intact checkpoint.
    let newest = (1..)
        .map(|k| 2 * k)
        .take_while(|it| out.join(format!("model_{it}.json")).exists())
        .last()
        .unwrap();
    let mut resume = tiny("16", &(newest + 2).to_string());
    resume.push("--resume".into());
    let log = ok(mpirun(2, &resume, &out).unwrap());
    assert!(
        log.contains(&format!("iterations {newest}→{}", newest + 2)),
        "{log}"
    );
}

/// Without the feature, a binary that an MPI launcher started as one of several ranks stops
/// at once and says how to build one that trains with them (instead of N independent runs).
#[cfg(not(feature = "mpi"))]
#[test]
fn a_binary_without_mpi_started_as_a_rank_says_how_to_build_one() {
    let dir = tempfile::tempdir().unwrap();
    let o = dppo()
        .args(tiny("16", "2"))
        .arg("--out")
        .arg(dir.path().join("run"))
        .env("OMPI_COMM_WORLD_SIZE", "2")
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("--features mpi"), "{err}");
}

/// Scale-out does not change learning beyond seed noise: on the toy task, two ranks of half
/// the envs each learn as one process with all of them — over 3 seeds, every run ends at a
/// success of 0.95 or more, and the mean success over the training-time evaluations (the area
/// under the learning curve) differs by at most 0.15 (measured: 0.778 for one process, 0.708
/// for two ranks; seeds of one process spread 0.758–0.795, of two ranks 0.625–0.790).
#[cfg(feature = "mpi")]
#[test]
fn two_ranks_learn_the_toy_task_as_one_process_does() {
    let dir = tempfile::tempdir().unwrap();
    // The training-time evaluations' success, from the log.
    let successes = |log: &str| -> Vec<f64> {
        log.lines()
            .filter_map(|l| l.strip_prefix("eval at iteration "))
            .map(|l| {
                let s = l.split("success ").nth(1).unwrap();
                s.split(',').next().unwrap().parse().unwrap()
            })
            .collect()
    };
    let mut area = [0.0, 0.0];
    for seed in ["1", "2", "3"] {
        let args: Vec<String> = [
            "train",
            "--task",
            "pit-jumper",
            "--threads",
            "1",
            "--seed",
            seed,
        ]
        .map(String::from)
        .to_vec();
        let one = dppo()
            .args(&args)
            .arg("--out")
            .arg(dir.path().join(format!("one-{seed}")))
            .output()
            .unwrap();
        let Some(two) = mpirun(2, &args, &dir.path().join(format!("two-{seed}"))) else {
            return;
        };
        for (k, o) in [one, two].into_iter().enumerate() {
            let s = successes(&ok(o));
            assert!(s.len() >= 10, "{s:?}");
            assert!(
                *s.last().unwrap() >= 0.95,
                "seed {seed}, {} rank(s): {s:?}",
                k + 1
            );
            area[k] += s.iter().sum::<f64>() / s.len() as f64 / 3.0;
        }
    }
    assert!(
        (area[0] - area[1]).abs() <= 0.15,
        "mean success over the evaluations: one process {:.3}, two ranks {:.3}",
        area[0],
        area[1]
    );
}

//! Build script of the `dppo` binary: MuJoCo's link path and rpath (shared with the env crate),
//! and the built-in checkpoints (`checkpoints/teacher`, `checkpoints/teacher-robust`,
//! `checkpoints/student`) embedded in the binary, so `--checkpoint teacher` works wherever the
//! binary is copied.

#[path = "../../build/mujoco_rpath.rs"]
mod mujoco_rpath;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Names a checkpoint folder of the repository may be embedded under.
const BUILTIN_NAMES: [&str; 3] = ["teacher", "teacher-robust", "student"];

fn main() {
    mujoco_rpath::main();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../checkpoints");
    println!("cargo::rerun-if-changed={}", root.display());
    let mut code = String::from("&[\n");
    for name in BUILTIN_NAMES {
        let dir = root.join(name);
        println!("cargo::rerun-if-changed={}", dir.display());
        if let Some(files) = builtin_files(&dir) {
            write_builtin(&mut code, name, &files);
        }
    }
    code.push(']');
    let out = PathBuf::from(std::env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    std::fs::write(out.join("builtins.rs"), code).expect("OUT_DIR is writable");
}

/// The folder's files (sorted), or `None` when it does not exist. The training log
/// (`progress.csv`, megabytes) stays in the repository: loading, evaluating or continuing the
/// checkpoint does not read it.
fn builtin_files(dir: &Path) -> Option<Vec<PathBuf>> {
    let entries = std::fs::read_dir(dir).ok()?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && !is_training_log(p))
        .collect();
    files.sort();
    Some(files)
}

/// `progress.csv` and its rotated parts (`progress.1.csv`, …).
fn is_training_log(path: &Path) -> bool {
    path.file_name()
        .and_then(|n| n.to_str())
        .is_some_and(|n| n.starts_with("progress") && n.ends_with(".csv"))
}

/// One `Builtin { … }` literal: its files by name and a hash of names and contents (all but the
/// README), which names the folder the binary unpacks it to (a changed checkpoint never reuses
/// an old folder).
fn write_builtin(code: &mut String, name: &str, files: &[PathBuf]) {
    let mut hash = Fnv::new();
    let mut list = String::new();
    for path in files {
        let file = path
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_else(|| {
                panic!("{}: file names must be UTF-8", path.display());
            });
        let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        // The README describes the checkpoint; editing it must not move the folder that a
        // student's run names its built-in teacher by.
        if file != "README.md" {
            hash.add(file.as_bytes());
            hash.add(&bytes);
        }
        let abs = path.canonicalize().expect("the file exists");
        writeln!(
            list,
            "        ({file:?}, include_bytes!({:?})),",
            abs.display().to_string()
        )
        .expect("write to String");
    }
    writeln!(
        code,
        "    Builtin {{\n        name: {name:?},\n        hash: \"{:016x}\",\n        files: &[\n{list}        ],\n    }},",
        hash.0
    )
    .expect("write to String");
}

/// 64-bit FNV-1a: a content fingerprint, not a security measure.
struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }

    fn add(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
        // Separate fields so ("ab", "c") and ("a", "bc") differ.
        self.0 ^= 0xff;
        self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
    }
}

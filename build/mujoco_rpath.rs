//! Build script shared by every crate whose binaries link MuJoCo: checks that `scripts/setup`
//! has put `libmujoco.so.3.17.0` where `.cargo/config.toml` says, adds that folder to the link
//! search path (the linker script in `build/mujoco-link` names the library) and bakes it into
//! the binaries' rpath so `cargo run` / `cargo test` find the library with nothing set by hand.
use std::path::PathBuf;

const MUJOCO_VERSION: &str = "3.17.0";

pub fn main() {
    println!("cargo::rerun-if-env-changed=DPPO_MUJOCO_LIB_DIR");
    let Some(dir) = std::env::var_os("DPPO_MUJOCO_LIB_DIR") else {
        fail("DPPO_MUJOCO_LIB_DIR is not set (see .cargo/config.toml)");
    };
    let dir = PathBuf::from(dir);
    let lib = dir.join(format!("libmujoco.so.{MUJOCO_VERSION}"));
    let stamp = dir.join("VERSION");
    println!("cargo::rerun-if-changed={}", lib.display());
    println!("cargo::rerun-if-changed={}", stamp.display());
    if !lib.is_file() {
        fail(&format!(
            "MuJoCo {MUJOCO_VERSION} not found ({} is missing)",
            lib.display()
        ));
    }
    let version = std::fs::read_to_string(&stamp).unwrap_or_default();
    if version.trim() != MUJOCO_VERSION {
        fail(&format!("{} is not MuJoCo {MUJOCO_VERSION}", dir.display()));
    }
    println!("cargo::rustc-link-search=native={}", dir.display());
    println!("cargo::rustc-link-arg=-Wl,-rpath,{}", dir.display());
}

fn fail(why: &str) -> ! {
    // `cargo::error` fails the build with this one line; a non-zero exit would add cargo's dump
    // of the script's whole output.
    println!("cargo::error={why}: run scripts/setup");
    std::process::exit(0);
}

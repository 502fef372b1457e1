//! Build script shared by every crate whose binaries link MuJoCo: checks that `scripts/setup`
//! has put `libmujoco.so` where `.cargo/config.toml` says, and bakes that folder into the
//! binaries' rpath so `cargo run` / `cargo test` find the library with nothing set by hand.
use std::path::PathBuf;

const MUJOCO_VERSION: &str = "3.17.0";

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    let Some(dir) = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR") else {
        fail("MUJOCO_DYNAMIC_LINK_DIR is not set (see .cargo/config.toml)");
    };
    let dir = PathBuf::from(dir);
    let lib = dir.join("libmujoco.so");
    println!("cargo::rerun-if-changed={}", lib.display());
    if !lib.is_file() {
        fail(&format!("{} not found", lib.display()));
    }
    let stamp = std::fs::read_to_string(dir.join("VERSION")).unwrap_or_default();
    if stamp.trim() != MUJOCO_VERSION {
        fail(&format!("{} is not MuJoCo {MUJOCO_VERSION}", lib.display()));
    }
    println!("cargo::rustc-link-arg=-Wl,-rpath,{}", dir.display());
}

fn fail(why: &str) -> ! {
    eprintln!("error: {why}: run scripts/setup");
    println!("cargo::error={why}: run scripts/setup");
    std::process::exit(1);
}

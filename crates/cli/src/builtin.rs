//! The built-in checkpoints: `checkpoints/teacher`, `checkpoints/teacher-robust` and
//! `checkpoints/student` (each where the repository holds it),
//! embedded in the binary by the build script and unpacked on first use into a cache folder
//! named by their content hash, so every command that takes a checkpoint path also takes the
//! name.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

/// One embedded checkpoint folder: its files (config, weights, optimiser, sidecar, curriculum,
/// README) by name.
pub struct Builtin {
    /// The name that stands for it where a checkpoint is taken (`teacher`, `teacher-robust`,
    /// `student`).
    pub name: &'static str,
    /// Hash of its files' names and contents, all but the README (hex): the cache folder's
    /// suffix.
    pub hash: &'static str,
    /// `(file name, contents)`.
    pub files: &'static [(&'static str, &'static [u8])],
}

/// Every built-in checkpoint this binary carries.
pub const BUILTINS: &[Builtin] = include!(concat!(env!("OUT_DIR"), "/builtins.rs"));

/// Names a built-in may have, shipped or not (`--checkpoint student` before a student is
/// shipped says so instead of "no such file").
const KNOWN_NAMES: [&str; 3] = ["teacher", "teacher-robust", "student"];

/// The built-in `arg` stands for, unpacked (its folder), or `None` when `arg` is a path: an
/// existing path always wins, so a run folder called `teacher` is still reachable.
pub fn resolve(arg: &Path) -> Result<Option<PathBuf>> {
    let Some(name) = arg.to_str().filter(|n| KNOWN_NAMES.contains(n)) else {
        return Ok(None);
    };
    if arg.exists() {
        return Ok(None);
    }
    match BUILTINS.iter().find(|b| b.name == name) {
        Some(b) => unpack(b, &cache_root()).map(Some),
        None => bail!(
            "no built-in {name} is shipped with this binary (built-in: {}); pass a checkpoint path",
            shipped_names()
        ),
    }
}

/// The path to read `path` by, where `path` may name a file of a built-in's cache folder
/// (`…/NAME-HASH/FILE`, as a student's run names its built-in teacher): `path` itself when its
/// folder exists or is no built-in's; else the folder is unpacked again from this binary (when
/// it carries that content) where it was, or, where that cannot be written (the run came from
/// another machine or user), into this machine's cache, and the path there is returned.
pub fn restore(path: &Path) -> Result<PathBuf> {
    let (Some(dir), Some(file)) = (path.parent(), path.file_name()) else {
        return Ok(path.to_path_buf());
    };
    if dir.exists() {
        return Ok(path.to_path_buf());
    }
    let (Some(folder), Some(root)) = (dir.file_name().and_then(|n| n.to_str()), dir.parent())
    else {
        return Ok(path.to_path_buf());
    };
    let Some(b) = BUILTINS
        .iter()
        .find(|b| folder == format!("{}-{}", b.name, b.hash))
    else {
        return Ok(path.to_path_buf());
    };
    match unpack(b, root) {
        Ok(d) => Ok(d.join(file)),
        Err(_) => Ok(unpack(b, &cache_root())?.join(file)),
    }
}

/// The names this binary ships, comma-separated, for messages.
pub fn shipped_names() -> String {
    let names: Vec<&str> = BUILTINS.iter().map(|b| b.name).collect();
    if names.is_empty() {
        "none".into()
    } else {
        names.join(", ")
    }
}

/// Where built-ins are unpacked: `$DPPO_CACHE_DIR`, else `$XDG_CACHE_HOME/dppo`, else
/// `~/.cache/dppo`, else the system's temporary folder.
fn cache_root() -> PathBuf {
    let var = |k: &str| {
        std::env::var_os(k)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    };
    var("DPPO_CACHE_DIR")
        .or_else(|| var("XDG_CACHE_HOME").map(|d| d.join("dppo")))
        .or_else(|| var("HOME").map(|d| d.join(".cache").join("dppo")))
        .unwrap_or_else(|| std::env::temp_dir().join("dppo-cache"))
}

/// Unpacks `b` into `root/NAME-HASH` unless it is there: written to a temporary folder, then
/// renamed, so a folder of that name is always whole (two processes unpacking at once both
/// succeed; one rename wins).
fn unpack(b: &Builtin, root: &Path) -> Result<PathBuf> {
    let dir = root.join(format!("{}-{}", b.name, b.hash));
    if dir.is_dir() {
        return Ok(dir);
    }
    std::fs::create_dir_all(root)
        .with_context(|| format!("cannot create the cache folder {}", root.display()))?;
    let tmp = root.join(format!(".{}-{}.{}.tmp", b.name, b.hash, std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    for (file, bytes) in b.files {
        let path = tmp.join(file);
        std::fs::write(&path, bytes).with_context(|| format!("cannot write {}", path.display()))?;
    }
    if let Err(e) = std::fs::rename(&tmp, &dir) {
        let _ = std::fs::remove_dir_all(&tmp);
        if !dir.is_dir() {
            return Err(e).with_context(|| format!("cannot create {}", dir.display()));
        }
    }
    Ok(dir)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The built-in teacher, unpacked into a fresh temporary cache: `(built-in, cache, folder)`.
    fn unpacked_teacher() -> (&'static Builtin, tempfile::TempDir, PathBuf) {
        let teacher = BUILTINS
            .iter()
            .find(|b| b.name == "teacher")
            .expect("shipped");
        let root = tempfile::tempdir().unwrap();
        let dir = unpack(teacher, root.path()).unwrap();
        (teacher, root, dir)
    }

    #[test]
    fn the_teacher_is_built_in_and_unpacks_whole() {
        let (teacher, root, dir) = unpacked_teacher();
        for (file, bytes) in teacher.files {
            assert_eq!(std::fs::read(dir.join(file)).unwrap(), *bytes, "{file}");
        }
        assert!(dir.join("config.toml").is_file());
        // A second unpack reuses the folder; no temporary folder is left behind.
        assert_eq!(unpack(teacher, root.path()).unwrap(), dir);
        let left: Vec<_> = std::fs::read_dir(root.path()).unwrap().collect();
        assert_eq!(left.len(), 1);
    }

    #[test]
    fn a_cleared_cache_folder_is_restored_from_the_binary() {
        let (_, root, dir) = unpacked_teacher();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(restore(&dir.join("model_1")).unwrap(), dir.join("model_1"));
        assert!(dir.join("config.toml").is_file());
        // A folder of another content is left alone.
        let other = root.path().join("teacher-0000000000000000");
        assert_eq!(
            restore(&other.join("model_1")).unwrap(),
            other.join("model_1")
        );
        assert!(!other.exists());
        // Where the folder cannot be written again (a file blocks its parent), the built-in is
        // unpacked into this machine's cache instead.
        let blocked = root.path().join("not-a-folder");
        std::fs::write(&blocked, b"").unwrap();
        let moved = blocked.join(dir.file_name().unwrap()).join("model_1");
        let found = restore(&moved).unwrap();
        assert_eq!(
            found,
            cache_root().join(dir.file_name().unwrap()).join("model_1")
        );
        assert!(found.with_file_name("config.toml").is_file());
    }

    /// Each shipped checkpoint unpacks into a folder of its own name, and the teacher and the
    /// robust teacher (two checkpoints of one lineage, 5400 and 7500) are not confused.
    #[test]
    fn every_built_in_unpacks_under_its_own_name() {
        let root = tempfile::tempdir().unwrap();
        for (name, newest) in [("teacher", "model_5400"), ("teacher-robust", "model_7500")] {
            let b = BUILTINS.iter().find(|b| b.name == name).expect("shipped");
            let dir = unpack(b, root.path()).unwrap();
            assert_eq!(
                dir.file_name().unwrap().to_str().unwrap(),
                format!("{name}-{}", b.hash)
            );
            assert!(
                dir.join(format!("{newest}.safetensors")).is_file(),
                "{name}"
            );
        }
        let hashes: std::collections::HashSet<_> = BUILTINS.iter().map(|b| b.hash).collect();
        assert_eq!(hashes.len(), BUILTINS.len(), "{}", shipped_names());
    }

    #[test]
    fn paths_win_over_names_and_other_words_are_paths() {
        let here = tempfile::tempdir().unwrap();
        let run = here.path().join("teacher");
        std::fs::create_dir(&run).unwrap();
        // An absolute path is never a name; only the bare word is.
        assert!(resolve(&run).unwrap().is_none());
        assert!(resolve(Path::new("runs/teacher")).unwrap().is_none());
        assert!(resolve(Path::new("model_10")).unwrap().is_none());
    }
}

//! The crate's error type: every failure names the file, field or object at fault.

use std::path::PathBuf;

/// Errors of the locomotion env.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A malformed config (TOML syntax, unknown key, bad value).
    #[error("config error: {0}")]
    Config(String),
    /// A robot description that does not fit its MJCF.
    #[error("robot error: {0}")]
    Robot(String),
    /// MuJoCo rejected the model or could not simulate it.
    #[error("MuJoCo error: {0}")]
    Mujoco(String),
    /// The terrain could not be built.
    #[error("terrain error: {0}")]
    Terrain(String),
    /// Frames could not be rendered (no OpenGL context, a bad frame size).
    #[error("render error: {0}")]
    Render(String),
    /// The policy driving an evaluation failed.
    #[error("policy error: {0}")]
    Policy(String),
}

/// Result alias of the crate.
pub type Result<T> = std::result::Result<T, Error>;

/// A multi-line parser message (TOML's, with its source excerpt) on one line:
/// `TOML parse error at line 3, column 7: `key = "x"`: invalid type: …`.
pub fn one_line(msg: &str) -> String {
    let mut parts: Vec<String> = Vec::new();
    for line in msg.lines().map(str::trim).filter(|l| !l.is_empty()) {
        if let Some((num, code)) = line.split_once('|') {
            // The excerpt line `17 | key = value` names the key; the caret lines are noise.
            if num.trim().chars().all(|c| c.is_ascii_digit()) && !num.trim().is_empty() {
                parts.push(format!("`{}`", code.trim()));
            }
            continue;
        }
        if line.chars().all(|c| c == '^' || c == ' ') {
            continue;
        }
        parts.push(line.to_string());
    }
    parts.join(": ")
}

#[cfg(test)]
mod tests {
    #[test]
    fn toml_errors_become_one_line_naming_the_key() {
        let err =
            toml::from_str::<std::collections::BTreeMap<String, f64>>("a = 1.0\nscale = \"big\"\n")
                .unwrap_err();
        let line = super::one_line(&err.to_string());
        assert!(
            !line.contains('\n') && line.contains("scale = \"big\""),
            "{line}"
        );
    }
}

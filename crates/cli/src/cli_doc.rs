//! docs/CLI.md, rendered from the clap definitions: every command with its one-line purpose,
//! its usage and its options with their help and defaults. A test renders it anew and fails
//! when the file in the repository differs, so the reference cannot drift from the binary.

use std::fmt::Write as _;

use clap::{Arg, Command};

/// The Markdown reference of `root` and every subcommand under it.
pub fn render(root: &Command) -> String {
    let mut out = String::from(
        "# Command reference\n\n\
         Generated from the `dppo` binary's argument definitions \
         (`crates/cli/src/cli_doc.rs`; a test fails when this file and the binary disagree: \
         `DPPO_WRITE_CLI_DOC=1 cargo test -p dppo-cli cli_doc` rewrites it). Every command that \
         builds an env also takes the common options: `--config FILE`, `--set KEY=VALUE` \
         (repeatable), `--robot FILE`, `--seed S`, `--threads T`.\n",
    );
    let mut root = root.clone();
    root.build();
    for sub in root.get_subcommands() {
        command(&mut out, sub, "dppo");
    }
    out
}

fn command(out: &mut String, cmd: &Command, parent: &str) {
    let path = format!("{parent} {}", cmd.get_name());
    if cmd.get_name() == "help" {
        return;
    }
    let subs: Vec<&Command> = cmd
        .get_subcommands()
        .filter(|c| c.get_name() != "help")
        .collect();
    if !subs.is_empty() {
        for sub in subs {
            command(out, sub, &path);
        }
        return;
    }
    let _ = write!(out, "\n## `{path}`\n\n");
    if let Some(about) = cmd.get_long_about().or(cmd.get_about()) {
        let text = about.to_string();
        let paragraphs: Vec<String> = text
            .split("\n\n")
            .map(one_paragraph)
            .filter(|p| !p.is_empty())
            .collect();
        let _ = writeln!(out, "{}\n", paragraphs.join("\n\n"));
    }
    let args: Vec<&Arg> = cmd
        .get_arguments()
        .filter(|a| !a.is_hide_set() && !matches!(a.get_id().as_str(), "help" | "version"))
        .collect();
    if args.is_empty() {
        return;
    }
    out.push_str("| option | what it does | default |\n| --- | --- | --- |\n");
    for a in args {
        let name = match (a.get_long(), a.get_value_names()) {
            (Some(l), Some(v)) if a.get_action().takes_values() => format!(
                "`--{l} {}`",
                v.iter()
                    .map(|s| s.to_string())
                    .collect::<Vec<_>>()
                    .join(" ")
            ),
            (Some(l), _) if a.get_action().takes_values() => {
                format!("`--{l} {}`", a.get_id().as_str().to_uppercase())
            }
            (Some(l), _) => format!("`--{l}`"),
            (None, _) => format!("`{}`", a.get_id().as_str().to_uppercase()),
        };
        let help = a
            .get_long_help()
            .or(a.get_help())
            .map(|h| one_paragraph(&h.to_string()))
            .unwrap_or_default();
        let mut help = help.replace('|', "\\|");
        let values: Vec<String> = a
            .get_possible_values()
            .iter()
            .filter(|v| !v.is_hide_set())
            .map(|v| format!("`{}`", v.get_name()))
            .collect();
        if !values.is_empty() && a.get_action().takes_values() {
            let _ = write!(help, " (one of {})", values.join(", "));
        }
        if a.is_required_set() {
            help.push_str(" (required)");
        }
        let default: Vec<String> = a
            .get_default_values()
            .iter()
            .map(|v| v.to_string_lossy().into_owned())
            .collect();
        let default = if default.is_empty() || !a.get_action().takes_values() {
            String::new()
        } else {
            format!("`{}`", default.join(" "))
        };
        let _ = writeln!(out, "| {name} | {help} | {default} |");
    }
}

/// Help text on one line (clap keeps the doc comment's line breaks).
fn one_paragraph(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    /// docs/CLI.md is what the binary's definitions render to; with `DPPO_WRITE_CLI_DOC=1`
    /// the test writes it instead.
    #[test]
    fn cli_doc_matches_the_binary() {
        let want = super::render(&crate::Cli::command());
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/CLI.md");
        if std::env::var_os("DPPO_WRITE_CLI_DOC").is_some() {
            std::fs::write(&path, &want).unwrap();
            return;
        }
        let have = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(
            have == want,
            "docs/CLI.md differs from the binary's arguments: run \
             `DPPO_WRITE_CLI_DOC=1 cargo test -p dppo-cli cli_doc` and commit it"
        );
    }
}

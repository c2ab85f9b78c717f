//! Every `rally ...` command line the README and docs/*.md show in a shell block parses with
//! the current command line (issue 34: a renamed or removed flag breaks this test, not a
//! reader's first try). Lines with shell syntax beyond words (pipes, quotes, substitutions)
//! are skipped; placeholders such as RUN or HOST:PORT are values and parse as any.

use super::Cli;
use clap::Parser;
use std::path::{Path, PathBuf};

/// The markdown files a user reads: the README and docs/ (not the dated log, whose commands
/// are history).
fn documents() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut files = vec![root.join("README.md")];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(root.join("docs"))
        .expect("docs/")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "md"))
        .collect();
    docs.sort();
    files.extend(docs);
    files
}

/// The `rally` command lines of a markdown text's shell blocks (continuations joined,
/// comments cut), with their line numbers.
fn command_lines(text: &str) -> Vec<(usize, String)> {
    let mut found = Vec::new();
    let mut in_shell = false;
    let mut pending: Option<(usize, String)> = None;
    for (i, line) in text.lines().enumerate() {
        let trimmed = line.trim();
        if trimmed.starts_with("```") {
            in_shell = matches!(trimmed, "```sh" | "```bash" | "```shell");
            continue;
        }
        if !in_shell {
            continue;
        }
        let code = trimmed.split(" # ").next().unwrap_or("").trim_end();
        let (code, continues) = match code.strip_suffix('\\') {
            Some(code) => (code.trim_end(), true),
            None => (code, false),
        };
        let joined = match pending.take() {
            Some((at, before)) => (at, format!("{before} {code}")),
            None => (i + 1, code.to_string()),
        };
        if continues {
            pending = Some(joined);
        } else {
            found.push(joined);
        }
    }
    found
        .into_iter()
        .filter_map(|(at, line)| {
            let words: Vec<&str> = line.split_whitespace().collect();
            let start = words
                .iter()
                .position(|w| *w == "rally" || w.ends_with("/rally") && !w.contains("rally/"))?;
            Some((at, words[start..].join(" ")))
        })
        .collect()
}

/// Whether a line needs a shell to mean what it says (then it is not checked).
fn needs_a_shell(line: &str) -> bool {
    [
        '|', '"', '\'', '$', '<', '>', '`', '(', ')', ';', '&', '*', '[',
    ]
    .iter()
    .any(|c| line.contains(*c))
        || line.contains("...")
}

#[test]
fn every_documented_command_line_parses() {
    let mut checked = 0;
    let mut failures = Vec::new();
    for path in documents() {
        let text = std::fs::read_to_string(&path).unwrap();
        for (at, line) in command_lines(&text) {
            if needs_a_shell(&line) {
                continue;
            }
            let mut words: Vec<&str> = line.split_whitespace().collect();
            words[0] = "rally";
            checked += 1;
            if let Err(err) = Cli::try_parse_from(&words) {
                // --help and --version "fail" by printing.
                if !matches!(
                    err.kind(),
                    clap::error::ErrorKind::DisplayHelp | clap::error::ErrorKind::DisplayVersion
                ) {
                    let first = err.to_string().lines().next().unwrap_or("").to_string();
                    failures.push(format!("{}:{at}: {line}\n    {first}", path.display()));
                }
            }
        }
    }
    assert!(
        checked >= 30,
        "only {checked} documented command lines found"
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

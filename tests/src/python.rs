//! The project's Python for the tests that need the `rally_gym` package (python/): where it is,
//! and whether the package is installed, so that a machine without the Python extras skips
//! those tests with a clear line instead of failing.

use crate::docker::repo_root;
use std::path::PathBuf;
use std::process::Command;

/// `$RALLY_PYTHON` (set by .cargo/config.toml), else the repository's `.venv/bin/python`.
pub fn python() -> PathBuf {
    match std::env::var_os("RALLY_PYTHON") {
        Some(path) => {
            let path = PathBuf::from(path);
            if path.is_absolute() {
                path
            } else {
                repo_root().join(path)
            }
        }
        None => repo_root().join(".venv/bin/python"),
    }
}

/// The Python that imports `rally_gym`; `None`, after printing why and how to install it, when
/// there is none (`test` names the test that skips).
pub fn with_rally_gym(test: &str) -> Option<PathBuf> {
    let python = python();
    let imported = Command::new(&python)
        .args(["-c", "import rally_gym"])
        .current_dir(repo_root())
        .output();
    match imported {
        Ok(out) if out.status.success() => Some(python),
        outcome => {
            let why = match outcome {
                Ok(out) => String::from_utf8_lossy(&out.stderr)
                    .lines()
                    .last()
                    .unwrap_or("failed")
                    .to_string(),
                Err(err) => err.to_string(),
            };
            println!(
                "skipping {test}: `{} -c \"import rally_gym\"` fails ({why}); install the Python \
                 package with `scripts/python-tests.sh install` (pip install ./python into .venv)",
                python.display()
            );
            None
        }
    }
}

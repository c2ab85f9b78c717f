//! The project's Python for the tests that need the `rally_gym` package (python/): where it is
//! (whether the package is installed is `require::Need::Python`).

use crate::docker::repo_root;
use std::path::PathBuf;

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

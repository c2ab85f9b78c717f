//! What the Docker tests (compose, swarm) share: commands that must succeed,
//! and the image they run.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The workspace root (deploy/ lives there).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ lives in the workspace")
        .to_path_buf()
}

/// Runs `command`, whatever its exit status; panics only when it cannot be started.
pub fn output(command: &mut Command) -> Output {
    command
        .output()
        .unwrap_or_else(|e| panic!("cannot run {command:?}: {e}"))
}

/// Runs `command` and returns its stdout; panics with its output when it fails.
pub fn checked(command: &mut Command) -> String {
    let out = output(command);
    assert!(
        out.status.success(),
        "{command:?} failed ({}):\n{}{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// `docker ARGS`, checked.
pub fn docker(args: &[&str]) -> String {
    checked(Command::new("docker").args(args))
}

/// The rally image to run. `RALLY_IMAGE` names one that is already there (CI's swarm step
/// reuses the compose step's); otherwise deploy/build-images.sh builds `rally:latest` from the
/// binary these tests run (or `RALLY_BINARY`), so no release build is needed.
pub fn rally_image() -> String {
    if let Ok(image) = std::env::var("RALLY_IMAGE") {
        let there = output(Command::new("docker").args(["image", "inspect", &image]));
        assert!(
            there.status.success(),
            "RALLY_IMAGE={image}, but the engine has no such image (build it with deploy/build-images.sh {image})"
        );
        return image;
    }
    let binary = std::env::var_os("RALLY_BINARY")
        .map(PathBuf::from)
        .unwrap_or_else(crate::rally_binary);
    checked(Command::new(repo_root().join("deploy/build-images.sh")).env("RALLY_BINARY", &binary));
    "rally:latest".into()
}

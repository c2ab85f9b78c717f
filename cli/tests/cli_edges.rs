//! The command line's edges, run as a user runs them: wrong paths, bad budgets, failed starts
//! and the respawn flag's spellings give clear errors, exit non-zero and leave nothing behind.

use std::path::Path;
use std::process::{Command, Output};

fn rally(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rally"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("rally runs")
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

#[test]
fn plot_on_a_mistyped_path_fails_in_one_line_and_creates_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("runs").join("typo");
    let output = rally(&["plot", missing.to_str().unwrap()]);
    assert!(!output.status.success());
    let err = stderr(&output);
    assert!(err.contains(missing.to_str().unwrap()), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(!dir.path().join("runs").exists(), "plot created folders");
}

/// `rally train` with `extra` flags into `runs_dir/r`; must fail before training.
fn failed_train(runs_dir: &Path, extra: &[&str]) -> String {
    let mut args = vec![
        "train",
        "--name",
        "r",
        "--runs-dir",
        runs_dir.to_str().unwrap(),
    ];
    args.extend(["--no-progress", "--encoder", "mnih", "--image-size", "32"]);
    args.extend(extra);
    let output = rally(&args);
    assert!(!output.status.success(), "rally {args:?} succeeded");
    assert!(
        !runs_dir.join("r").exists(),
        "rally {args:?} left a run folder"
    );
    stderr(&output)
}

#[test]
fn a_failed_train_start_leaves_no_run_folder_to_resume() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    let err = failed_train(&runs, &["--track", "no-such-stage", "--minutes", "1"]);
    assert!(err.contains("no-such-stage"), "{err}");
    let err = failed_train(&runs, &["--workers", "0", "--minutes", "1"]);
    assert!(err.contains("--workers"), "{err}");
    let resume = rally(&["train", "--resume", "--runs-dir", runs.to_str().unwrap()]);
    assert!(!resume.status.success());
    assert!(!runs.join("r").exists());
}

#[test]
fn budgets_must_be_positive() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    for budget in [
        &["--minutes", "-1"][..],
        &["--minutes=-1"],
        &["--minutes", "0"],
    ] {
        let err = failed_train(&runs, budget);
        assert!(
            err.contains("positive number of minutes"),
            "{budget:?}: {err}"
        );
    }
    let err = failed_train(&runs, &["--steps", "0"]);
    assert!(err.contains("--steps"), "{err}");
    // A config file's budget is checked too.
    let config = dir.path().join("run.toml");
    std::fs::write(&config, "[train]\nminutes = -2.0\n").unwrap();
    let err = failed_train(&runs, &["--config", config.to_str().unwrap()]);
    assert!(err.contains("positive number of minutes"), "{err}");
}

#[test]
fn respawn_is_spelled_random_checkpoint_everywhere_and_random_still_works() {
    for command in ["train", "eval", "drive"] {
        let help = String::from_utf8_lossy(&rally(&[command, "--help"]).stdout).into_owned();
        assert!(help.contains("random-checkpoint"), "{command}:\n{help}");
    }
    let dir = tempfile::tempdir().unwrap();
    for spelling in ["random", "random-checkpoint"] {
        let output = rally(&[
            "drive",
            "--respawn",
            spelling,
            "--max-frames",
            "5",
            "--width",
            "32",
            "--height",
            "24",
        ]);
        assert!(output.status.success(), "{spelling}: {}", stderr(&output));
    }
    // A bad spelling names the good ones.
    let err = stderr(&rally(&["drive", "--respawn", "anywhere"]));
    assert!(err.contains("random-checkpoint"), "{err}");
    drop(dir);
}

#[test]
fn drive_says_when_the_recording_stops_before_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let gif = dir.path().join("run.gif");
    let output = rally(&[
        "drive",
        "--record",
        gif.to_str().unwrap(),
        "--record-seconds",
        "0.5",
        "--max-frames",
        "60",
        "--width",
        "32",
        "--height",
        "24",
    ]);
    let printed = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{}", stderr(&output));
    assert!(printed.contains("the first 0.5 s only"), "{printed}");
    assert!(std::fs::metadata(&gif).unwrap().len() > 0);
    let help = String::from_utf8_lossy(&rally(&["drive", "--help"]).stdout).into_owned();
    assert!(help.contains("first --record-seconds"), "{help}");
}

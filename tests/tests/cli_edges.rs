//! The command line as a user meets it (issue 35): each case runs the real `rally` binary and
//! checks its exit code and what it said. Config keys refused per section, endpoints that do
//! not answer, one vocabulary for limits, each command's own flags, a quiet console, a
//! reader that goes away, and the small edges (negative counts, empty folders, wrong files).

use rally_tests::{csv_rows, rally_binary};
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Output, Stdio};

/// Runs `rally <args>` as a person would: no RUST_LOG, so the default console is checked.
fn rally(args: &[&str]) -> Output {
    Command::new(rally_binary())
        .args(args)
        .env_remove("RUST_LOG")
        .env_remove("NO_COLOR")
        .output()
        .expect("rally runs")
}

fn stdout(output: &Output) -> String {
    String::from_utf8_lossy(&output.stdout).into_owned()
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

/// Asserts that `rally args` ended with `code` and its stderr holds every one of `words`.
fn fails_with(args: &[&str], code: i32, words: &[&str]) -> Output {
    let output = rally(args);
    let err = stderr(&output);
    assert_eq!(output.status.code(), Some(code), "rally {args:?}:\n{err}");
    for word in words {
        assert!(err.contains(word), "rally {args:?}: no {word:?} in:\n{err}");
    }
    assert!(!err.contains("panicked"), "rally {args:?} panicked:\n{err}");
    output
}

/// `rally train` into `runs/r` that must fail before training: exit 1, one error line with
/// `words`, and no run folder left.
fn train_fails(runs: &Path, extra: &[&str], words: &[&str]) {
    let mut args = vec!["train", "--name", "r", "--runs-dir", runs.to_str().unwrap()];
    args.extend(["--minutes", "1", "--no-progress", "--workers", "1"]);
    args.extend(extra);
    let output = fails_with(&args, 1, words);
    let errors = stderr(&output)
        .lines()
        .filter(|l| l.starts_with("error:"))
        .count();
    assert_eq!(errors, 1, "rally {args:?}:\n{}", stderr(&output));
    assert!(!runs.join("r").exists(), "rally {args:?} left a run folder");
}

/// One run of the expert, evaluated into `out` with `extra` flags; it must succeed.
fn expert_eval(out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "eval",
        "--expert",
        "--runs",
        "1",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend(extra);
    let output = rally(&args);
    assert!(
        output.status.success(),
        "rally {args:?}:\n{}",
        stderr(&output)
    );
    output
}

#[test]
fn every_config_section_refuses_unknown_keys_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    for (section, key) in [
        ("[a3c]", "gama"),
        ("[optimizer]", "learning_rate"),
        ("[model]", "encodr"),
        ("[train]", "minuts"),
        ("[actor]", "worker"),
        ("[learner]", "max_stalenes"),
        ("[bus]", "conect"),
        ("[evaluator]", "every_minute"),
        ("", "rnu"),
    ] {
        let file = dir.path().join("config.toml");
        std::fs::write(&file, format!("{section}\n{key} = 1\n")).unwrap();
        let place = if section.is_empty() {
            "top level".to_string()
        } else {
            format!("section {section}")
        };
        let config = file.to_str().unwrap();
        train_fails(
            &runs,
            &["--config", config],
            &[&format!("unknown field `{key}`"), &place],
        );
    }
}

#[test]
fn a_connect_endpoint_nobody_answers_ends_train_without_a_run_folder() {
    let dir = tempfile::tempdir().unwrap();
    let endpoint = format!("tcp/127.0.0.1:{}", rally_tests::nobody_port());
    train_fails(
        &dir.path().join("runs"),
        &["--connect", &endpoint],
        &[&format!("--connect {endpoint}"), "within 10 s"],
    );
    let help = stdout(&rally(&["train", "--help"]));
    assert!(help.contains("within 10 s"), "{help}");
}

#[test]
fn a_game_server_nobody_answers_ends_train_without_a_run_folder() {
    let dir = tempfile::tempdir().unwrap();
    let game = format!("127.0.0.1:{}", rally_tests::nobody_port());
    train_fails(
        &dir.path().join("runs"),
        &["--game", &game],
        &[&format!("--game {game}"), "within 10 s"],
    );
}

#[test]
fn monitor_counts_connecting_in_its_timeout_and_finds_runs_without_run() {
    let endpoint = format!("tcp/127.0.0.1:{}", rally_tests::nobody_port());
    let args = [
        "monitor",
        "--run",
        "x",
        "--connect",
        &endpoint,
        "--timeout-s",
        "2",
    ];
    fails_with(&args, 1, &["within 2 s", &endpoint]);
    // No --run: every run's status on the bus, and the way to pick one.
    fails_with(
        &["monitor", "--timeout-s", "1"],
        1,
        &["rally/*/status", "--run NAME"],
    );
    // Only the bus flags: a training flag is refused.
    fails_with(&["monitor", "--encoder", "impala"], 2, &["--encoder"]);
    // The learner and the evaluator build the network but drive nothing: the actors' flags
    // are refused, the network's taken.
    for (command, flag, value) in [
        ("learner", "--reward", "game"),
        ("learner", "--crash-penalty", "1"),
        ("evaluator", "--augment", "random-shift"),
        ("evaluator", "--envs-per-worker", "2"),
    ] {
        let args = [command, "--run-dir", "unused", flag, value];
        fails_with(&args, 2, &[flag]);
    }
    let help = stdout(&rally(&["learner", "--help"]));
    assert!(
        help.contains("--encoder") && help.contains("--seed"),
        "{help}"
    );
}

#[test]
fn train_takes_run_as_its_name_and_refuses_two_names() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    train_fails(&runs, &["--run", "other"], &["--name r and --run other"]);
    // --run alone names the run: resuming it looks for that folder.
    let runs_dir = runs.to_str().unwrap();
    let args = [
        "train",
        "--resume",
        "--run",
        "missing",
        "--runs-dir",
        runs_dir,
    ];
    fails_with(&args, 1, &["cannot resume missing"]);
    let help = stdout(&rally(&["train", "--help"]));
    assert!(help.contains("the same as --name"), "{help}");
}

#[test]
fn a_short_train_shows_no_info_line_and_no_debug_text() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    let output = rally(&[
        "train",
        "--name",
        "quiet",
        "--runs-dir",
        runs.to_str().unwrap(),
        "--minutes",
        "0.05",
        "--workers",
        "1",
        "--encoder",
        "mnih",
        "--image-size",
        "32",
        "--no-eval",
    ]);
    let (said, err) = (stdout(&output), stderr(&output));
    assert!(output.status.success(), "{said}{err}");
    assert!(!err.contains(" INFO "), "INFO on the terminal:\n{err}");
    for debug in ["Some(", "None", "{\""] {
        assert!(!said.contains(debug), "{debug} in:\n{said}");
    }
    // The services' INFO lines went to the run's log instead.
    let log = std::fs::read_to_string(runs.join("quiet").join("train.log")).unwrap();
    assert!(log.contains("INFO"), "{log}");
}

#[test]
fn limits_are_frames_with_one_end_reason() {
    for command in [
        &["eval"][..],
        &["explain"],
        &["drive"],
        &["experiment", "speed-limit"],
    ] {
        let mut args = command.to_vec();
        args.push("--help");
        let help = stdout(&rally(&args));
        assert!(
            help.contains("--max-frames <FRAMES>"),
            "{command:?}:\n{help}"
        );
        assert!(!help.contains("--max-steps"), "{command:?}:\n{help}");
    }
    // drive's cap and eval's cap end a run alike.
    let drive = rally(&[
        "drive",
        "--max-frames",
        "20",
        "--width",
        "32",
        "--height",
        "24",
    ]);
    assert!(drive.status.success(), "{}", stderr(&drive));
    assert!(
        stdout(&drive).contains("end            step_limit"),
        "{}",
        stdout(&drive)
    );
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("eval");
    expert_eval(&out, &["--max-frames", "20"]);
    let rows = csv_rows(&out.join("runs.csv"));
    assert_eq!(rows[0]["end_reason"], "step_limit", "{rows:?}");
}

#[test]
fn eval_says_its_protocol_and_defaults_to_the_docs_one() {
    let help = stdout(&rally(&["eval", "--help"]));
    for default in [
        "[default: 20]",
        "[default: random-checkpoint]",
        "[default: 3000]",
        "[default: 1]",
    ] {
        assert!(help.contains(default), "no {default}:\n{help}");
    }
    let dir = tempfile::tempdir().unwrap();
    let eval = expert_eval(&dir.path().join("eval"), &[]);
    let said = stdout(&eval);
    assert!(
        said.contains("protocol: 1 run from random checkpoints, at most 3000 frames each, seed 1, actions sampled from the policy"),
        "{said}"
    );
    // The files are written before the table is printed.
    let wrote = said.find("wrote ").expect("a wrote line");
    assert!(wrote < said.find("| stage |").expect("a table"), "{said}");
    // A quiet console: no INFO line on the terminal, no debug text.
    assert!(!stderr(&eval).contains("INFO"), "{}", stderr(&eval));
    assert!(!said.contains("Some(") && !said.contains("None"), "{said}");
}

#[test]
fn eval_picks_a_run_folders_checkpoint_by_which() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("checkpoints")).unwrap();
    let run = dir.path().to_str().unwrap();
    fails_with(
        &["eval", "--checkpoint", run, "--which", "best"],
        1,
        &["has no best checkpoint", "--which newest"],
    );
    fails_with(&["eval", "--checkpoint", run], 1, &["holds no checkpoint"]);
    fails_with(
        &["eval", "--expert", "--which", "newest"],
        2,
        &["--which", "--expert"],
    );
}

#[test]
fn a_reader_that_goes_away_ends_eval_quietly_with_its_files_written() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("eval");
    let mut child = Command::new(rally_binary())
        .args(["eval", "--expert", "--runs", "2", "--max-frames", "30"])
        .args(["--out", out.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // `| head -1`: one line read, then the pipe is closed.
    let mut first = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut first)
        .unwrap();
    let output = child.wait_with_output().unwrap();
    let err = stderr(&output);
    assert!(output.status.success(), "{first}{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(out.join("summary.json").is_file(), "the files were lost");

    // A full stdout: one error line, no panic.
    let full = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/full")
        .unwrap();
    let output = Command::new(rally_binary())
        .args(["track", "list"])
        .stdout(full)
        .output()
        .unwrap();
    let err = stderr(&output);
    assert_eq!(output.status.code(), Some(1), "{err}");
    assert!(err.starts_with("error: cannot write to stdout"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn counts_and_sizes_are_checked_by_flag_name() {
    fails_with(
        &["eval", "--expert", "--runs", "-1"],
        2,
        &["--runs", "at least 1, got -1"],
    );
    let zero = fails_with(
        &["eval", "--expert", "--runs", "0"],
        2,
        &["at least 1, got 0"],
    );
    assert!(
        stdout(&zero).is_empty(),
        "a header before the error: {}",
        stdout(&zero)
    );
    let workers = ["actor", "--local-games", "--workers", "-1"];
    fails_with(&workers, 2, &["--workers", "at least 1, got -1"]);
    let frames = ["explain", "--checkpoint", "x", "--frames", "0"];
    fails_with(&frames, 2, &["--frames", "at least 1, got 0"]);
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    let args = [
        "train",
        "--runs-dir",
        runs.to_str().unwrap(),
        "--action-repeat",
        "0",
    ];
    fails_with(&args, 2, &["--action-repeat", "at least 1, got 0"]);
    assert!(!runs.exists(), "a run folder for a refused flag");
    let map = dir.path().join("map.png");
    let map_path = map.to_str().unwrap();
    fails_with(
        &["track", "show", "coast", "--size", "0", "--out", map_path],
        2,
        &["--size"],
    );
    assert!(!map.exists());
}

#[test]
fn plot_and_eval_name_folders_and_files_that_are_not_theirs() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    fails_with(&["plot", empty.to_str().unwrap()], 1, &["not a run folder"]);
    assert!(
        !empty.join("plots").exists(),
        "plot wrote into an empty folder"
    );
    let config = dir.path().join("config.toml");
    std::fs::write(&config, "run = \"coast-1\"\n[model]\nencoder = \"mnih\"\n").unwrap();
    let output = fails_with(
        &["eval", "--checkpoint", config.to_str().unwrap()],
        1,
        &["is not a checkpoint"],
    );
    assert!(
        !stderr(&output).contains("byte header"),
        "{}",
        stderr(&output)
    );
}

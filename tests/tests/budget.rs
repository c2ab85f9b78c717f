//! `rally train`'s budget across sessions, with the real binary: a resumed run goes on with
//! what is left of its budget and of its learning-rate schedule, and a spent one says so.

use rally_tests::cluster::SMALL_MODEL;
use rally_tests::{csv_rows, rally, rally_fails};

fn train(runs_dir: &str, extra: &[&str]) -> String {
    let mut args = vec![
        "train",
        "--name",
        "budget",
        "--runs-dir",
        runs_dir,
        "--track",
        "coast",
        "--workers",
        "1",
        "--envs-per-worker",
        "2",
        "--no-eval",
        "--no-progress",
    ];
    args.extend(SMALL_MODEL);
    args.extend(extra);
    rally(&args)
}

#[test]
fn a_resumed_run_goes_on_with_the_rest_of_its_budget_and_schedule() {
    let dir = tempfile::tempdir().unwrap();
    let runs_dir = dir.path().join("runs");
    let runs = runs_dir.to_str().unwrap();
    let first = train(runs, &["--minutes", "0.3"]);
    assert!(first.contains("budget spent after"), "{first}");
    let metrics = runs_dir.join("budget").join("metrics.csv");
    let first_rows = csv_rows(&metrics).len();

    // The whole run's budget raised to 0.6 min: 0.3 of them are left, and the clock and the
    // schedule go on from 0.3 (the rate is already at its late, slow part).
    let second = train(runs, &["--resume", "--minutes", "0.6"]);
    assert!(
        second.contains("after 0.3 min of training"),
        "says what it resumed: {second}"
    );
    assert!(second.contains("budget spent after"), "{second}");
    let rows = csv_rows(&metrics);
    let resumed = &rows[first_rows..];
    assert!(!resumed.is_empty());
    let uptime = |row: &std::collections::BTreeMap<String, String>| -> f64 {
        row["uptime_s"].parse().unwrap()
    };
    let lr = |row: &std::collections::BTreeMap<String, String>| -> f64 {
        row["learning_rate"].parse().unwrap()
    };
    assert!(
        uptime(&resumed[0]) >= 18.0,
        "uptime_s goes on from the first session: {}",
        uptime(&resumed[0])
    );
    // At half the budget the schedule [[0, 1], [0.25, 0.2], [1, 0]] gives 0.2 * 2/3 of 7e-4;
    // a schedule started over would be near the full 7e-4.
    assert!(
        lr(&resumed[0]) < 7e-4 * 0.2,
        "the schedule goes on: {}",
        lr(&resumed[0])
    );
    assert!(lr(resumed.last().unwrap()) < 7e-4 * 0.05);

    // Nothing is left: resuming again names the budget instead of stopping at once.
    let mut args = vec!["train", "--name", "budget", "--runs-dir", runs, "--resume"];
    args.extend(SMALL_MODEL);
    let err = rally_fails(&args);
    assert!(
        err.contains("has spent its budget") && err.contains("--minutes"),
        "{err}"
    );
}

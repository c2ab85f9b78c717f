//! `rally eval`, `rally experiment ...` and `rally bench compute` on tiny budgets, as a user
//! runs them: real processes, their files checked for sane values.

use rally_tests::{csv_rows, png_size, rally, rally_binary, rally_fails};
use serde_json::Value;
use std::path::Path;
use std::process::Command;

/// Small images and the small encoder keep the networks fast.
const MODEL: [&str; 4] = ["--encoder", "mnih", "--image-size", "32"];

fn read_json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

/// A tiny trained run to evaluate.
fn tiny_run(runs_dir: &Path) -> std::path::PathBuf {
    let mut args = vec![
        "train",
        "--name",
        "tiny",
        "--runs-dir",
        runs_dir.to_str().unwrap(),
        "--minutes",
        "0.15",
        "--workers",
        "1",
        "--no-progress",
    ];
    args.extend(MODEL);
    rally(&args);
    runs_dir.join("tiny")
}

#[test]
fn eval_and_speed_limit_study_report_consistent_figures() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path());
    // Training runs are logged: a table with its header (a tiny run may finish none).
    let header = csv::Reader::from_path(run.join("runs.csv"))
        .and_then(|mut reader| reader.headers().cloned())
        .expect("runs.csv with a header");
    assert!(header.iter().any(|h| h == "stage"), "{header:?}");

    let out = dir.path().join("eval");
    let printed = rally(&[
        "eval",
        "--checkpoint",
        run.to_str().unwrap(),
        "--track",
        "forest",
        "--runs",
        "3",
        "--respawn",
        "random",
        "--max-steps",
        "120",
        "--speed-limit",
        "design",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(printed.contains("| forest |"), "{printed}");
    let report = read_json(&out.join("summary.json"));
    let figures = &report["figures"];
    assert_eq!(figures["runs"], 3);
    let runs = report["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 3);
    let crashed = runs.iter().filter(|r| r["crashed"] == true).count() as u64;
    assert_eq!(figures["crashes"].as_u64(), Some(crashed));
    let map_total: u64 = report["segments"]["crashes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_u64().unwrap())
        .sum();
    assert_eq!(map_total, crashed, "the crash map adds up to the crashes");
    for r in runs {
        let steps = r["steps"].as_u64().unwrap();
        assert!((1..=120).contains(&steps), "{r}");
        assert!(r["distance_m"].as_f64().unwrap() >= 0.0);
    }
    let rows = csv_rows(&out.join("runs.csv"));
    assert_eq!(rows.len(), 3, "one row per evaluation run: {rows:?}");

    let study = dir.path().join("limits");
    rally(&[
        "experiment",
        "speed-limit",
        "--checkpoint",
        run.to_str().unwrap(),
        "--tracks",
        "coast",
        "--limits",
        "20,60",
        "--runs",
        "1",
        "--max-steps",
        "90",
        "--out",
        study.to_str().unwrap(),
    ]);
    let rows = csv_rows(&study.join("speed-limit.csv"));
    let limits: Vec<(&str, &str, &str)> = rows
        .iter()
        .map(|r| (r["stage"].as_str(), r["limit"].as_str(), r["runs"].as_str()))
        .collect();
    assert_eq!(
        limits,
        [
            ("coast", "20", "1"),
            ("coast", "60", "1"),
            ("coast", "design", "1")
        ],
        "2 caps + design: {rows:?}"
    );
    for png in ["speed-limit.png", "design-speed.png"] {
        let (width, height) = png_size(&study.join(png));
        assert!(width >= 600 && height >= 400, "{png}: {width}x{height}");
    }
}

#[test]
fn untrained_eval_and_a_bad_speed_limit_are_told_apart() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path());
    let bad = Command::new(rally_binary())
        .args(["eval", "--checkpoint", run.to_str().unwrap()])
        .args(["--speed-limit", "fast"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    let message = String::from_utf8_lossy(&bad.stderr);
    assert!(message.contains("\"fast\""), "{message}");
    let out = dir.path().join("untrained");
    let printed = rally(&[
        "eval",
        "--checkpoint",
        run.to_str().unwrap(),
        "--untrained",
        "--runs",
        "1",
        "--max-steps",
        "60",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(read_json(&out.join("summary.json"))["figures"]["runs"], 1);
    // The checkpoint only shapes the fresh network; the first line must not read as if its
    // weights were evaluated.
    assert!(
        printed.contains("evaluating an untrained network shaped as"),
        "{printed}"
    );
}

#[test]
fn experiment_trains_each_variant_and_writes_a_report() {
    let dir = tempfile::tempdir().unwrap();
    let mut args = vec![
        "experiment",
        "respawn",
        "--minutes",
        "0.1",
        "--eval-runs",
        "1",
        "--eval-max-steps",
        "60",
        "--out",
        dir.path().to_str().unwrap(),
        "--",
        "--workers",
        "1",
    ];
    args.extend(MODEL);
    rally(&args);
    let experiment = std::fs::read_dir(dir.path())
        .unwrap()
        .next()
        .expect("an experiment folder")
        .unwrap()
        .path();
    let report = std::fs::read_to_string(experiment.join("report.md")).unwrap();
    for variant in ["| start | coast |", "| random-checkpoint | coast |"] {
        assert!(report.contains(variant), "{report}");
    }
    let (width, height) = png_size(&experiment.join("eval-distance.png"));
    assert!(width >= 600 && height >= 400, "{width}x{height}");
    // Training curves need finished runs; a tiny budget may have none, and the report says so.
    let curves = experiment.join("training-speed.png").is_file();
    if curves {
        png_size(&experiment.join("training-speed.png"));
    }
    assert_eq!(
        curves,
        !report.contains("No variant finished a training run")
    );
    for variant in ["respawn-start", "respawn-random-checkpoint"] {
        let config =
            std::fs::read_to_string(experiment.join("runs").join(variant).join("config.toml"))
                .unwrap();
        assert!(config.contains("seed = 0"), "same seed for every variant");
    }
}

#[test]
fn bench_compute_prints_a_positive_limit() {
    let printed = rally(&["bench", "compute", "--updates", "2"]);
    let line = printed
        .lines()
        .find(|l| l.starts_with('='))
        .unwrap_or_else(|| panic!("{printed}"));
    let per_core: f64 = line[2..]
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(per_core > 1.0, "{line}");
    let batched = rally(&[
        "bench",
        "compute",
        "--updates",
        "1",
        "--t-max",
        "4",
        "--batch",
        "3",
    ]);
    assert!(batched.contains("batch 3"), "{batched}");
    let refused = rally_fails(&["bench", "compute", "--batch", "0"]);
    assert!(refused.contains("--batch"), "{refused}");
}

/// `rally train --track TRACK` for MINUTES into RUNS_DIR/NAME with one worker of two games.
/// Trains one worker of two games on `track` for `steps` env steps (a budget of steps, not of
/// minutes: what the assertions count, runs, must not depend on the machine's load).
fn train_two_games(runs_dir: &Path, name: &str, track: &str, steps: &str) {
    let mut args = vec![
        "train",
        "--track",
        track,
        "--name",
        name,
        "--runs-dir",
        runs_dir.to_str().unwrap(),
        "--steps",
        steps,
        "--workers",
        "1",
        "--envs-per-worker",
        "2",
        "--no-progress",
    ];
    args.extend(MODEL);
    rally(&args);
}

#[test]
fn a_run_over_two_stages_reports_each_stage_and_they_add_up() {
    let dir = tempfile::tempdir().unwrap();
    train_two_games(dir.path(), "two", "coast,snow", "3000");
    let run = dir.path().join("two");

    // Game 0 drives coast, game 1 snow: every run is on one of them, and both have runs.
    let runs = csv_rows(&run.join("runs.csv"));
    let on = |stage: &str| runs.iter().filter(|r| r["stage"] == stage).count() as u64;
    assert_eq!(on("coast") + on("snow"), runs.len() as u64);
    assert!(on("coast") > 0 && on("snow") > 0, "runs: {runs:?}");

    // stages.csv: at each status, the stages' run counts add up to metrics.csv's.
    let stages = csv_rows(&run.join("stages.csv"));
    let metrics = csv_rows(&run.join("metrics.csv"));
    let mut checked = 0;
    for row in &metrics {
        let at = |r: &std::collections::BTreeMap<String, String>| {
            r["uptime_s"] == row["uptime_s"] && r["env_steps"] == row["env_steps"]
        };
        let per_stage: u64 = stages
            .iter()
            .filter(|r| at(r))
            .map(|r| r["runs_total"].parse::<u64>().unwrap())
            .sum();
        let total: u64 = row["runs_total"].parse().unwrap();
        if total > 0 {
            assert_eq!(per_stage, total, "at {row:?}");
            checked += 1;
        }
    }
    assert!(checked > 0, "no status with finished runs");
    // The last row of each stage counts that stage's runs in runs.csv.
    for stage in ["coast", "snow"] {
        let last = stages.iter().rev().find(|r| r["stage"] == stage).unwrap();
        assert_eq!(
            last["runs_total"].parse::<u64>().unwrap(),
            on(stage),
            "{stage}"
        );
    }

    // One evaluation row per stage, and a table of all of them.
    let out = dir.path().join("eval");
    let printed = rally(&[
        "eval",
        "--checkpoint",
        run.to_str().unwrap(),
        "--track",
        "coast,snow",
        "--runs",
        "1",
        "--max-steps",
        "60",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(printed.contains("all stages"), "{printed}");
    for stage in ["coast", "snow"] {
        assert!(
            printed.matches(&format!("| {stage} |")).count() >= 2,
            "{printed}"
        );
        let folder = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().path())
            .find(|p| {
                p.file_name()
                    .unwrap()
                    .to_string_lossy()
                    .starts_with(&format!("{stage}-v"))
            })
            .unwrap_or_else(|| panic!("no evaluation folder of {stage} in {}", out.display()));
        assert_eq!(read_json(&folder.join("summary.json"))["stage"], stage);
    }

    // The expert, the ceiling, evaluated the same way.
    let expert = dir.path().join("expert");
    let printed = rally(&[
        "eval",
        "--expert",
        "--track",
        "snow",
        "--runs",
        "1",
        "--max-steps",
        "60",
        "--out",
        expert.to_str().unwrap(),
    ]);
    assert!(
        printed.contains("the expert driver") && printed.contains("| snow |"),
        "{printed}"
    );
    assert_eq!(
        read_json(&expert.join("summary.json"))["figures"]["runs"],
        1
    );

    // One curve per stage.
    let plots = dir.path().join("plots");
    rally(&[
        "plot",
        run.to_str().unwrap(),
        "--out",
        plots.to_str().unwrap(),
    ]);
    let (width, height) = png_size(&plots.join("stages.png"));
    assert!(width >= 600 && height >= 400, "{width}x{height}");
}

#[test]
fn a_generated_pool_gives_each_run_a_stage_of_the_pool() {
    let dir = tempfile::tempdir().unwrap();
    train_two_games(dir.path(), "pool", "generated:20..40", "4000");
    let runs = csv_rows(&dir.path().join("pool").join("runs.csv"));
    let seeds: std::collections::BTreeSet<u64> = runs
        .iter()
        .map(|r| {
            let seed = r["stage"]
                .strip_prefix("generated:")
                .unwrap_or_else(|| panic!("{r:?}"));
            seed.parse().unwrap()
        })
        .collect();
    assert!(seeds.iter().all(|s| (20..40).contains(s)), "{seeds:?}");
    // A fresh draw per run: two games and several runs cover several stages of the pool.
    assert!(
        runs.len() >= 10 && seeds.len() >= 3,
        "{} runs on {seeds:?}",
        runs.len()
    );
    // Each run's session has a seed of its own: the random checkpoints it starts from spread
    // over the stages (a shared seed would start every run at the same share of its stage).
    let shares: Vec<f64> = runs
        .iter()
        .map(|r| r["start_m"].parse::<f64>().unwrap() / r["stage_length_m"].parse::<f64>().unwrap())
        .collect();
    let spread = shares.iter().cloned().fold(f64::MIN, f64::max)
        - shares.iter().cloned().fold(f64::MAX, f64::min);
    assert!(spread > 0.4, "starts at {shares:?}");
    // One family in the per-stage figures.
    let stages = csv_rows(&dir.path().join("pool").join("stages.csv"));
    assert!(
        stages.iter().all(|r| r["stage"] == "generated"),
        "{stages:?}"
    );
}

//! The evaluator with real processes: `rally train` evaluating held-out stages while it
//! trains and once more when its budget is spent, and a `rally evaluator` beside a learner
//! and an actor, killed with SIGKILL, leaving training going.

use rally_records::evaluations::{read_eval_rows, EvalRow};
use rally_tests::cluster::{LoopbackRun, SMALL_MODEL};
use rally_tests::{query_weights, rally, wait_for, zenoh_session, Service};
use std::collections::BTreeSet;
use std::path::Path;
use std::time::Duration;

/// Evaluations every 12 s of 2 short runs per stage: several fit in a one-minute budget.
const QUICK_EVAL: &str =
    "[evaluator]\nevery_minutes = 0.2\nruns = 2\nmax_frames = 240\nvideo_decisions = 20\n";

/// The `__metadata__` of a safetensors file (its JSON header), as PyTorch's loader reads it.
fn safetensors_metadata(path: &Path) -> serde_json::Value {
    let bytes = std::fs::read(path).unwrap();
    let len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + len]).unwrap();
    header["__metadata__"].clone()
}

/// The number of frames of a GIF file, and its size.
fn gif_frames(path: &Path) -> (usize, (u16, u16)) {
    let file = std::fs::File::open(path).unwrap();
    let mut decoder = gif::DecodeOptions::new().read_info(file).unwrap();
    let size = (decoder.width(), decoder.height());
    let mut frames = 0;
    while decoder.read_next_frame().unwrap().is_some() {
        frames += 1;
    }
    (frames, size)
}

#[test]
fn rally_train_evaluates_held_out_stages_keeps_the_best_and_stops_at_its_budget() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("eval.toml");
    std::fs::write(&config, QUICK_EVAL).unwrap();
    let runs_dir = dir.path().join("runs");
    let mut args = vec![
        "train",
        "--name",
        "ev",
        "--runs-dir",
        runs_dir.to_str().unwrap(),
        "--config",
        config.to_str().unwrap(),
        "--minutes",
        "0.8",
        "--track",
        "coast",
        "--workers",
        "1",
        "--envs-per-worker",
        "2",
        "--no-progress",
    ];
    args.extend(SMALL_MODEL);
    let out = rally(&args);
    assert!(
        out.contains("budget 0.8 min; learning rate 7.0e-4"),
        "{out}"
    );
    assert!(out.contains("budget spent after"), "{out}");
    let run_dir = runs_dir.join("ev");

    // eval.csv: the held-out stages first, then the training stage, every evaluation; the
    // last one is the final checkpoint's.
    let rows: Vec<EvalRow> = read_eval_rows(&run_dir.join("eval.csv")).unwrap();
    let versions: BTreeSet<u64> = rows.iter().map(|r| r.version).collect();
    assert!(versions.len() >= 2, "{rows:?}");
    for version in &versions {
        let stages: Vec<(&str, &str)> = rows
            .iter()
            .filter(|r| r.version == *version)
            .map(|r| (r.stage.as_str(), r.group.as_str()))
            .collect();
        assert_eq!(
            stages,
            [
                ("desert", "held-out"),
                ("forest", "held-out"),
                ("coast", "training")
            ],
            "version {version}"
        );
    }
    for row in &rows {
        assert_eq!(row.runs, 2);
        let ends = row.stuck + row.off_road + row.wrong_way + row.finished + row.cut_by_clock;
        assert!(
            (ends - 1.0).abs() < 0.02,
            "every run ended somehow: {row:?}"
        );
        assert!(row.distance_m >= 0.0 && row.speed_kmh >= 0.0, "{row:?}");
    }
    let checkpoints = run_dir.join("checkpoints");
    let newest = std::fs::read_dir(&checkpoints)
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.starts_with("ckpt-"))
        .max()
        .unwrap();
    let final_version = safetensors_metadata(&checkpoints.join(newest))["version"]
        .as_str()
        .unwrap()
        .parse::<u64>()
        .unwrap();
    assert_eq!(
        versions.last(),
        Some(&final_version),
        "the final evaluation"
    );

    // The best checkpoint is the evaluation with the best held-out mean.
    let best: serde_json::Value =
        serde_json::from_slice(&std::fs::read(checkpoints.join("best.json")).unwrap()).unwrap();
    let held_out_mean = |version: u64| {
        let d: Vec<f64> = rows
            .iter()
            .filter(|r| r.version == version && r.group == "held-out")
            .map(|r| r.distance_m)
            .collect();
        d.iter().sum::<f64>() / d.len() as f64
    };
    let best_version = best["version"].as_u64().unwrap();
    let top = versions
        .iter()
        .map(|v| held_out_mean(*v))
        .fold(f64::MIN, f64::max);
    assert!((held_out_mean(best_version) - top).abs() < 0.05, "{best}");
    let meta = safetensors_metadata(&checkpoints.join("best.safetensors"));
    assert_eq!(meta["version"].as_str().unwrap(), best_version.to_string());
    assert_eq!(meta["format"].as_str().unwrap(), "rally-agent/1");

    // A GIF per evaluation, of the recorded decisions at the network's image size.
    let videos: Vec<_> = std::fs::read_dir(run_dir.join("videos"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(videos.len(), versions.len(), "{videos:?}");
    for video in &videos {
        assert_eq!(gif_frames(video), (20, (32, 32)), "{}", video.display());
    }

    // TensorBoard holds the evaluation's tags and the video as an image.
    let tb = run_dir.join("tensorboard").join("eval");
    let events: Vec<u8> = std::fs::read_dir(&tb)
        .unwrap()
        .flat_map(|e| std::fs::read(e.unwrap().path()).unwrap())
        .collect();
    let text = String::from_utf8_lossy(&events);
    for tag in [
        "eval/desert/distance_m",
        "eval/forest/ends/stuck",
        "eval/held-out/distance_m",
        "eval/coast/speed_kmh",
        "eval/desert/video",
    ] {
        assert!(text.contains(tag), "{tag} in {}", tb.display());
    }

    // The schedule reached its end: the last learning rate is near 0.
    let metrics = rally_tests::csv_rows(&run_dir.join("metrics.csv"));
    let last_lr: f64 = metrics.last().unwrap()["learning_rate"].parse().unwrap();
    assert!(last_lr < 7e-4 * 0.05, "learning rate at the end {last_lr}");
}

#[test]
fn a_killed_evaluator_leaves_training_going() {
    let dir = tempfile::tempdir().unwrap();
    let run = LoopbackRun::new(dir.path(), "evkill", 1);
    let _games = run.start_games();
    let _learner = run.start_learner("learner", &[]);
    let _actor = run.start_actor("actor", "a", 1);
    let config = dir.path().join("eval.toml");
    std::fs::write(
        &config,
        "[evaluator]\nevery_minutes = 0.05\nruns = 1\nmax_frames = 120\nvideo_decisions = 0\n",
    )
    .unwrap();
    let eval_dir = dir.path().join("eval-run");
    let mut args = vec![
        "evaluator",
        "--run",
        "evkill",
        "--connect",
        run.endpoint(),
        "--config",
        config.to_str().unwrap(),
        "--run-dir",
        eval_dir.to_str().unwrap(),
    ];
    args.extend(SMALL_MODEL);
    let mut evaluator = Service::start("evaluator", dir.path(), &args);

    // It evaluates a trained version, then dies without a word.
    let csv = eval_dir.join("eval.csv");
    wait_for(
        "an evaluation in eval.csv",
        Duration::from_secs(120),
        || {
            read_eval_rows(&csv)
                .ok()
                .filter(|rows| rows.iter().any(|r| r.version > 0))
        },
    );
    evaluator.kill();

    let session = zenoh_session(run.endpoint());
    let at_kill = query_weights(&session, "evkill").map_or(0, |w| w.version);
    wait_for(
        "the learner's version to move on after the kill",
        Duration::from_secs(60),
        || {
            query_weights(&session, "evkill")
                .map(|w| w.version)
                .filter(|v| *v >= at_kill + 20)
        },
    );
}

//! A game from elsewhere trains with `rally train`: the Python package's server
//! (`python -m rally_gym.serve`) serves the tiny Gymnasium pixel env `rally_gym/Tiny-v0` over
//! rally.game.v1 on real TCP, and `rally train --game ADDR --reward game` learns on it a few
//! rollouts, with the game's own rewards; then `rally eval --game` and `rally plot` take the
//! run (a stage rally does not know). Runs when RALLY_REQUIRE names `python` (.ci/run does;
//! the package goes into .venv with `scripts/python-tests.sh install`), skipped otherwise. Also: `--reward game` on rally's own game, which sends no reward, stops
//! with an error naming the game and the fix.

use rally_tests::docker::repo_root;
use rally_tests::require::{need, Need};
use rally_tests::{csv_rows, png_size, python, rally, run_rally, Service};

/// Small images and the small encoder keep the network fast.
const MODEL: [&str; 4] = ["--encoder", "mnih", "--image-size", "32"];

/// The number before `what` in `text` (e.g. "12 applied").
fn number_before(text: &str, what: &str) -> Option<u64> {
    let at = text.find(what)?;
    text[..at].split_whitespace().last()?.parse().ok()
}

#[test]
#[cfg_attr(
    not(rally_require_python),
    ignore = "needs the Python package rally_gym: RALLY_REQUIRE=python runs it"
)]
fn a_gymnasium_game_served_over_the_protocol_trains_with_rally_train() {
    need(Need::Python);
    let python = python::python();
    let dir = tempfile::tempdir().unwrap();
    // One worker of two games, plus the evaluation's session. Port 0: the server prints the
    // port the OS gave it once it listens.
    let mut server = Service::start_program(
        &python,
        &repo_root(),
        "serve",
        dir.path(),
        &[
            "-m",
            "rally_gym.serve",
            "--env",
            "rally_gym/Tiny-v0",
            "--listen",
            "127.0.0.1:0",
            "--max-connections",
            "8",
        ],
    );
    let listen = server.printed_address();

    let runs_dir = dir.path().join("runs");
    let mut args = vec![
        "train",
        "--game",
        &listen,
        "--reward",
        "game",
        "--steps",
        // Several status intervals: the learner stops at the budget itself, and runs finished
        // within its last interval may still be on their way.
        "4000",
        "--workers",
        "1",
        "--envs-per-worker",
        "2",
        "--name",
        "tiny",
        "--runs-dir",
        runs_dir.to_str().unwrap(),
        "--no-progress",
    ];
    args.extend(MODEL);
    let printed = rally(&args);
    let bus = printed
        .lines()
        .find(|line| line.starts_with("bus: ") && line.contains("gradients received"))
        .expect("the bus line");
    let applied = number_before(bus, "applied").expect("the applied count");
    assert!(applied >= 1, "no gradient applied:\n{printed}");

    let run = runs_dir.join("tiny");
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(config.contains("reward = \"game\""), "{config}");
    let runs = csv_rows(&run.join("runs.csv"));
    assert!(!runs.is_empty(), "no finished run in runs.csv");
    for row in &runs {
        assert_eq!(row["stage"], "rally_gym/Tiny-v0", "{row:?}");
        let total: f64 = row["total_reward"].parse().unwrap();
        assert!(total.is_finite(), "{row:?}");
        let end = row["end_reason"].as_str();
        assert!(["game_over", "time_limit"].contains(&end), "{row:?}");
    }
    // The game's own rewards: every step of the tiny game costs or earns something.
    assert!(
        runs.iter().any(|r| r["total_reward"] != "0.0000"),
        "{runs:?}"
    );
    let metrics = csv_rows(&run.join("metrics.csv"));
    let last = metrics.last().expect("metrics.csv has rows");
    assert!(last["runs_total"].parse::<u64>().unwrap() >= 1, "{last:?}");
    assert!(last["mean_reward"].parse::<f64>().unwrap().is_finite());

    // The run's pictures and an evaluation on the same server, for a stage rally does not know.
    let plotted = rally(&["plot", run.to_str().unwrap()]);
    // A chart of plot/src/charts.rs's size, decoded.
    assert_eq!(
        png_size(&run.join("plots").join("distance.png")),
        (1200, 700),
        "{plotted}"
    );
    assert!(plotted.contains("not a stage rally can load"), "{plotted}");
    let evaluated = rally(&[
        "eval",
        "--checkpoint",
        run.to_str().unwrap(),
        "--game",
        &listen,
        "--reward",
        "game",
        "--runs",
        "2",
        "--out",
        dir.path().join("eval").to_str().unwrap(),
    ]);
    assert!(evaluated.contains("mean return per run"), "{evaluated}");
    let summary = std::fs::read_to_string(dir.path().join("eval").join("summary.json")).unwrap();
    assert!(summary.contains("\"mean_return\""), "{summary}");
}

#[test]
fn the_games_reward_on_rallys_own_game_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let runs_dir = dir.path().join("runs");
    let mut args = vec![
        "train",
        "--reward",
        "game",
        "--steps",
        "200",
        "--workers",
        "1",
        "--envs-per-worker",
        "1",
        "--name",
        "no-reward",
        "--runs-dir",
        runs_dir.to_str().unwrap(),
        "--no-progress",
    ];
    args.extend(MODEL);
    let (ok, printed) = run_rally(&args);
    assert!(
        !ok,
        "rally train --reward game on rally's game succeeded:\n{printed}"
    );
    assert!(
        printed.contains("sends no reward of its own")
            && printed.contains("127.0.0.1:")
            && printed.contains("--reward ours"),
        "{printed}"
    );
}

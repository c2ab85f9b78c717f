//! An untrained network on a real stage: the report's figures agree with its runs.

use rally_agent::{ActorCritic, EncoderKind, HeadKind, ModelConfig, Sampling};
use rally_eval::{evaluate, EvalConfig, EvalStart, SpeedLimit};
use rally_sim::Stage;
use std::sync::Arc;

#[test]
fn report_figures_add_up_over_real_runs() {
    tch::manual_seed(3);
    let model = ActorCritic::new(
        &ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete),
        tch::Device::Cpu,
    );
    let stage = Arc::new(Stage::load("coast").unwrap());
    let config = EvalConfig {
        runs: 4,
        start: EvalStart::Random,
        seed: 7,
        speed_limit: SpeedLimit::Kmh(40.0),
        sampling: Sampling::Sample,
        max_frames_per_run: 200,
        action_repeat: 3,
    };
    let mut seen = 0;
    let report = evaluate(&model, stage.clone(), &config, |_| seen += 1).unwrap();
    assert_eq!(seen, 4);
    assert_eq!(report.runs.len(), 4);
    let f = &report.figures;
    assert_eq!(f.runs, 4);
    assert_eq!(report.segments.total_crashes(), f.crashes);
    for run in &report.runs {
        assert!(run.steps >= 1 && run.steps <= 200, "{run:?}");
        assert!(run.max_speed_kmh < 40.0 + 15.0, "the cap holds: {run:?}");
        assert!(run.distance_m >= 0.0 && run.distance_m <= stage.length_m());
        assert!((run.time_s - f64::from(run.steps) / 30.0).abs() < 1e-9);
    }
    let total: f64 = report.runs.iter().map(|r| r.distance_m).sum();
    assert!((f.total_km * 1000.0 - total).abs() < 1e-6);
    assert!(
        f.exploration > 0.0 && f.exploration < 0.5,
        "{}",
        f.exploration
    );
    let starts: std::collections::BTreeSet<i64> =
        report.runs.iter().map(|r| r.start_m as i64).collect();
    assert!(starts.len() > 1, "random starts differ: {starts:?}");
    assert_eq!(report.runs_csv().unwrap().lines().count(), 5);
    assert!(report.table().contains("coast"));
}

/// A game server of rally's on a free loopback port.
fn rally_server() -> rally_game_bridge::ServerHandle {
    rally_game_bridge::ServerHandle::spawn(rally_game_bridge::ServerConfig {
        listen: "127.0.0.1:0".parse().unwrap(),
        ..rally_game_bridge::ServerConfig::default()
    })
    .unwrap()
}

#[test]
fn a_game_server_is_evaluated_like_a_local_game_with_returns_when_asked() {
    use rally_agent::{RewardKind, RewardSource};
    use rally_eval::{evaluate_on_game, EvalError, GameEval};
    tch::manual_seed(3);
    let model = ActorCritic::new(
        &ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete),
        tch::Device::Cpu,
    );
    let server = rally_server();
    let config = EvalConfig {
        runs: 2,
        max_frames_per_run: 60,
        ..EvalConfig::default()
    };
    let game = GameEval {
        addr: server.local_addr().to_string(),
        stage: "coast".into(),
        reward: Some(RewardSource::Telemetry(RewardKind::Ours)),
        timeout: std::time::Duration::from_secs(10),
    };
    let report = evaluate_on_game(&model, &game, &config, |_| {}).unwrap();
    assert_eq!((report.stage.as_str(), report.runs.len()), ("coast", 2));
    assert!(report.runs.iter().all(|r| r.total_reward.is_some()));
    let mean = report.figures.mean_return.expect("a reward was asked for");
    assert!(mean.is_finite());
    assert!(
        report.figures.exploration > 0.0,
        "the Welcome gives the length"
    );

    // Rally's game sends no reward of its own: the game's reward is a clear error naming it.
    let err = evaluate_on_game(
        &model,
        &GameEval {
            reward: Some(RewardSource::Game),
            ..game.clone()
        },
        &config,
        |_| {},
    )
    .unwrap_err();
    assert!(matches!(err, EvalError::GameServer { .. }), "{err}");
    let text = err.to_string();
    assert!(
        text.contains(&game.addr) && text.contains("--reward ours"),
        "{text}"
    );
    let limited = EvalConfig {
        speed_limit: SpeedLimit::Kmh(40.0),
        ..config
    };
    assert!(evaluate_on_game(&model, &game, &limited, |_| {}).is_err());
}

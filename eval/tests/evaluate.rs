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
        max_steps_per_run: 200,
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

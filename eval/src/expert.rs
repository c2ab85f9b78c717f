//! The expert driver evaluated like a policy: the same runs (start, seed, run cap, speed limit)
//! and the same figures as [`crate::evaluate`], so that its report is the ceiling a trained
//! policy's is read against (the untrained network is the floor).

use crate::{check, EvalConfig, EvalError, EvalReport, EvalStart, RunLog};
use rally_game_bridge::play::{end_reason_to_proto, telemetry_to_proto};
use rally_records::{EvalRun, RunEnd};
use rally_runner::{end_of, RunFigures};
use rally_sim::{Expert, Game, GameConfig, ResetPosition, Stage, FRAME_RATE_HZ};
use std::sync::Arc;

/// The `model` an expert's report names.
pub const EXPERT_MODEL: &str = "expert";

/// Drives `config.runs` runs of `stage` with the expert driver; `on_run` sees each run as it
/// ends. The expert decides every frame on the game's privileged telemetry, as `rally drive`
/// does: `config.sampling` and `config.action_repeat` are a policy's and do not apply.
pub fn evaluate_expert(
    stage: Arc<Stage>,
    config: &EvalConfig,
    mut on_run: impl FnMut(&EvalRun),
) -> Result<EvalReport, EvalError> {
    check(config)?;
    // The game a policy's evaluation plays (same seed, same limits), without the camera: the
    // expert never looks at it.
    let game_config = GameConfig {
        seed: config.seed,
        ..GameConfig::default()
    };
    let mut game = Game::new(Arc::clone(&stage), game_config)?;
    game.set_rendering(false);
    let expert = Expert::new(game.car_params());
    let at = match config.start {
        EvalStart::Start => ResetPosition::Start,
        EvalStart::Random => ResetPosition::RandomCheckpoint,
    };
    let cap = config.max_frames_per_run;
    let mut log = RunLog::new(stage.length_m(), config.runs);
    for run in 0..config.runs {
        let mut frame = game.reset(at)?;
        // Summed by the runner's code, frame by frame, as a policy's runs are.
        let mut figures = RunFigures::new(&telemetry_to_proto(&frame.telemetry));
        let end = loop {
            if let Some(end) = frame.end {
                break end_of(end_reason_to_proto(end)).unwrap_or(RunEnd::TimeLimit);
            }
            if cap > 0 && figures.frames() >= cap {
                break RunEnd::StepLimit;
            }
            let controls = expert.drive(&stage, &frame.telemetry);
            let controls = config.speed_limit.apply(controls, &frame.telemetry);
            frame = game.step_without_image(controls)?;
            figures.add_frame(&telemetry_to_proto(&frame.telemetry), 0.0);
        };
        let last = telemetry_to_proto(&frame.telemetry);
        let finished = figures.finish(&last, end, FRAME_RATE_HZ);
        log.add(finished.to_eval_run(run), &mut on_run);
    }
    Ok(log.into_report(stage.name(), EXPERT_MODEL.to_string(), config))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_expert_drives_every_run_to_finite_figures() {
        let stage = Arc::new(Stage::load("coast").unwrap());
        let config = EvalConfig {
            runs: 3,
            start: EvalStart::Random,
            seed: 7,
            max_frames_per_run: 150,
            ..EvalConfig::default()
        };
        let mut seen = 0;
        let report = evaluate_expert(stage, &config, |_| seen += 1).unwrap();
        assert_eq!((seen, report.runs.len()), (3, 3));
        assert_eq!(report.model, EXPERT_MODEL);
        let f = &report.figures;
        assert_eq!(f.runs, 3);
        assert!(
            f.mean_distance_m.is_finite() && f.mean_distance_m > 10.0,
            "{f:?}"
        );
        assert!(
            f.mean_speed_kmh.is_finite() && f.mean_speed_kmh > 5.0,
            "{f:?}"
        );
        assert!(f.hits_per_km.is_some_and(f64::is_finite), "{f:?}");
        assert!(f.exploration > 0.0 && f.exploration <= 1.0, "{f:?}");
        for run in &report.runs {
            // 5 s of game time cannot end a run for being stuck, and the expert stays on the
            // road: every run reaches the cap.
            assert_eq!((run.steps, run.end_reason.as_str()), (150, "step_limit"));
        }
        let again =
            evaluate_expert(Arc::new(Stage::load("coast").unwrap()), &config, |_| {}).unwrap();
        assert_eq!(
            again.runs, report.runs,
            "the same seed drives the same runs"
        );

        let none = EvalConfig { runs: 0, ..config };
        assert!(evaluate_expert(Arc::new(Stage::load("coast").unwrap()), &none, |_| {}).is_err());
    }
}

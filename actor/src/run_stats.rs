//! One finished run as the worker publishes it in `RunStats`.

use rally_bus::RunStats;
use rally_proto::game::Welcome;
use rally_runner::FinishedRun;

/// The bus message of a run the runner finished on the game `welcome` describes, driven with
/// weights `version` (0 when none were loaded).
pub fn run_stats(run: &FinishedRun, welcome: &Welcome, version: Option<u64>) -> RunStats {
    RunStats {
        stage: welcome.stage.clone(),
        start_m: run.start_m,
        end_m: run.end_m,
        distance_m: run.distance_m,
        avg_speed_kmh: run.avg_speed_kmh,
        hits: run.hits,
        end_reason: run.end.to_string(),
        end_x_m: run.end_x_m,
        end_y_m: run.end_y_m,
        steps: run.frames,
        weights_version: version.unwrap_or(0),
        total_reward: run.total_reward,
        stage_length_m: welcome.stage_length_m,
        ..Default::default()
    }
}

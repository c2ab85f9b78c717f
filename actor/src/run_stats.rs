//! One run's figures (reset to end) as the worker sends them in `RunStats`.

use rally_bus::RunStats;
use rally_proto::game::{EndReason, Welcome};

/// Sums over one run (reset to end).
pub struct RunTracker {
    start_m: f64,
    steps: u32,
    speed_sum_mps: f64,
    total_reward: f64,
}

impl RunTracker {
    pub fn new(first: &rally_proto::game::Telemetry) -> RunTracker {
        RunTracker {
            start_m: first.distance_m,
            steps: 0,
            speed_sum_mps: 0.0,
            total_reward: 0.0,
        }
    }

    pub fn step(&mut self, telemetry: &rally_proto::game::Telemetry, reward: f32) {
        self.steps += 1;
        self.speed_sum_mps += f64::from(telemetry.speed_mps);
        self.total_reward += f64::from(reward);
    }

    pub fn finish(
        &self,
        last: &rally_game_bridge::Observation,
        welcome: &Welcome,
        version: Option<u64>,
    ) -> RunStats {
        let t = &last.telemetry;
        RunStats {
            stage: welcome.stage.clone(),
            start_m: self.start_m,
            end_m: t.distance_m,
            distance_m: t.distance_m - self.start_m,
            avg_speed_kmh: if self.steps == 0 {
                0.0
            } else {
                self.speed_sum_mps / f64::from(self.steps) * 3.6
            },
            hits: t.hits,
            end_reason: end_reason_name(last.end_reason).to_string(),
            end_x_m: t.x_m,
            end_y_m: t.y_m,
            steps: self.steps,
            weights_version: version.unwrap_or(0),
            total_reward: self.total_reward,
            stage_length_m: welcome.stage_length_m,
            ..Default::default()
        }
    }
}

/// The names RunStats.end_reason documents.
pub fn end_reason_name(reason: EndReason) -> &'static str {
    match reason {
        EndReason::None => "none",
        EndReason::Finished => "finished",
        EndReason::Stuck => "stuck",
        EndReason::WrongWay => "wrong_way",
        EndReason::OffRoad => "off_road",
        EndReason::TimeLimit => "time_limit",
    }
}

//! A run's figures, summed frame by frame as the game reports them: one definition for the
//! actor's run stats and the evaluation's runs.

use rally_proto::game::{EndReason, Telemetry};
use rally_records::{EvalRun, RunEnd};

/// How a game's end reason reads in the records; `None` while the run goes on.
pub fn end_of(reason: EndReason) -> Option<RunEnd> {
    match reason {
        EndReason::None => None,
        EndReason::Finished => Some(RunEnd::Finished),
        EndReason::Stuck => Some(RunEnd::Stuck),
        EndReason::WrongWay => Some(RunEnd::WrongWay),
        EndReason::OffRoad => Some(RunEnd::OffRoad),
        EndReason::TimeLimit => Some(RunEnd::TimeLimit),
        EndReason::GameOver => Some(RunEnd::GameOver),
    }
}

/// Sums over the frames of one run so far (reset to now).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunFigures {
    start_m: f64,
    frames: u32,
    /// Sum of |speed| over the frames, m/s: the time average is this over `frames`.
    speed_sum_mps: f64,
    max_speed_mps: f64,
    total_reward: f64,
}

impl RunFigures {
    /// A run starting at the reset frame's telemetry.
    pub fn new(first: &Telemetry) -> Self {
        Self {
            start_m: first.distance_m,
            ..Self::default()
        }
    }

    /// One frame of the game and its reward.
    pub fn add_frame(&mut self, telemetry: &Telemetry, reward: f32) {
        let speed = f64::from(telemetry.speed_mps.abs());
        self.frames += 1;
        self.speed_sum_mps += speed;
        self.max_speed_mps = self.max_speed_mps.max(speed);
        self.total_reward += f64::from(reward);
    }

    /// A reward earned over frames already added (the game's own, one per step).
    pub fn add_reward(&mut self, reward: f32) {
        self.total_reward += f64::from(reward);
    }

    pub fn frames(&self) -> u32 {
        self.frames
    }

    /// The finished run, ended by `end` at the frame whose telemetry is `last`.
    pub fn finish(&self, last: &Telemetry, end: RunEnd, frame_rate_hz: f32) -> FinishedRun {
        let time_average = |sum: f64| {
            if self.frames == 0 {
                0.0
            } else {
                sum / f64::from(self.frames)
            }
        };
        FinishedRun {
            start_m: self.start_m,
            end_m: last.distance_m,
            distance_m: (last.distance_m - self.start_m).max(0.0),
            frames: self.frames,
            time_s: f64::from(self.frames) / f64::from(frame_rate_hz.max(1e-3)),
            avg_speed_kmh: time_average(self.speed_sum_mps) * 3.6,
            max_speed_kmh: self.max_speed_mps * 3.6,
            hits: last.hits,
            end,
            end_x_m: last.x_m,
            end_y_m: last.y_m,
            total_reward: self.total_reward,
        }
    }
}

/// One run from its reset to its end, as the actor reports it and the evaluation records it.
#[derive(Clone, Debug, PartialEq)]
pub struct FinishedRun {
    pub start_m: f64,
    pub end_m: f64,
    /// Progress along the stage, m (0 for a car that went backwards).
    pub distance_m: f64,
    /// Game frames.
    pub frames: u32,
    pub time_s: f64,
    /// Time average of |speed|, km/h.
    pub avg_speed_kmh: f64,
    pub max_speed_kmh: f64,
    pub hits: u32,
    pub end: RunEnd,
    pub end_x_m: f64,
    pub end_y_m: f64,
    /// Sum of the rewards of the run's decisions (the frames' rewards, or the game's own with
    /// `--reward game`; 0 where the runner computes no reward). No crash penalty in it.
    pub total_reward: f64,
}

impl FinishedRun {
    /// The evaluation's record of this run, numbered `run`.
    pub fn to_eval_run(&self, run: usize) -> EvalRun {
        EvalRun {
            run,
            start_m: self.start_m,
            end_m: self.end_m,
            distance_m: self.distance_m,
            steps: self.frames,
            time_s: self.time_s,
            avg_speed_kmh: self.avg_speed_kmh,
            max_speed_kmh: self.max_speed_kmh,
            hits: self.hits,
            end_reason: self.end.to_string(),
            crashed: self.end.is_crash(),
            end_x_m: self.end_x_m,
            end_y_m: self.end_y_m,
            // The caller knows whether a reward was computed (`rally eval --reward`).
            total_reward: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(distance_m: f64, speed_mps: f32, hits: u32) -> Telemetry {
        Telemetry {
            distance_m,
            speed_mps,
            hits,
            ..Telemetry::default()
        }
    }

    #[test]
    fn speeds_are_time_averaged_and_reversing_counts_as_speed() {
        let mut run = RunFigures::new(&at(100.0, 0.0, 0));
        for speed in [10.0, -10.0, 20.0, 0.0] {
            run.add_frame(&at(100.0, speed, 0), 0.5);
        }
        let done = run.finish(&at(90.0, 0.0, 2), RunEnd::OffRoad, 30.0);
        assert_eq!(done.frames, 4);
        assert!((done.avg_speed_kmh - 10.0 * 3.6).abs() < 1e-9);
        assert!((done.max_speed_kmh - 20.0 * 3.6).abs() < 1e-9);
        assert_eq!(done.distance_m, 0.0, "went backwards: no progress");
        assert!((done.time_s - 4.0 / 30.0).abs() < 1e-12);
        assert_eq!(done.total_reward, 2.0);
        let record = done.to_eval_run(3);
        assert!(record.crashed && record.end_reason == "off_road" && record.hits == 2);
        assert!(end_of(EndReason::None).is_none());
        assert_eq!(end_of(EndReason::TimeLimit), Some(RunEnd::TimeLimit));
        assert_eq!(end_of(EndReason::GameOver), Some(RunEnd::GameOver));
    }
}

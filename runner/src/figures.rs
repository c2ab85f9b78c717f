//! A run's figures, summed frame by frame as the game reports them: one definition for the
//! actor's run stats and the evaluation's runs.

use rally_agent::Action;
use rally_proto::game::{EndReason, Telemetry};
use rally_records::{EvalRun, LastSeconds, RunEnd};
use std::collections::VecDeque;

/// Frames of [`LastSeconds`]: the game's stuck rule (5 s at 30 frames a second) ...
const LAST_FRAMES: usize = 150;
/// ... and 1 s more for the hits, so that the knock that stopped a car counts.
const LAST_HIT_FRAMES: usize = 180;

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
    /// The last [`LAST_HIT_FRAMES`] frames, newest last.
    recent_frames: VecDeque<FrameNote>,
    /// The decisions over the last [`LAST_FRAMES`] frames or more, newest last, and their frames.
    recent_decisions: VecDeque<DecisionNote>,
    recent_decision_frames: u32,
}

/// What [`LastSeconds`] needs of a frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct FrameNote {
    speed_mps: f32,
    on_road: bool,
    heading_error_rad: f32,
    hits: u32,
    reward: f32,
}

/// What [`LastSeconds`] needs of a decision: its controls, the critic's value, its frames.
#[derive(Clone, Copy, Debug, PartialEq)]
struct DecisionNote {
    gas: bool,
    brake: bool,
    hand_brake: bool,
    value: f32,
    frames: u32,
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
        if self.recent_frames.len() == LAST_HIT_FRAMES {
            self.recent_frames.pop_front();
        }
        self.recent_frames.push_back(FrameNote {
            speed_mps: telemetry.speed_mps,
            on_road: telemetry.on_road,
            heading_error_rad: telemetry.heading_error_rad,
            hits: telemetry.hits,
            reward,
        });
    }

    /// One decision of the policy, held for `frames` frames, with the critic's `value`.
    pub fn add_decision(&mut self, action: Action, value: f32, frames: u32) {
        let controls = action.controls();
        self.recent_decisions.push_back(DecisionNote {
            gas: controls.gas > 0.0,
            brake: controls.brake > 0.0,
            hand_brake: controls.hand_brake > 0.0,
            value,
            frames,
        });
        self.recent_decision_frames += frames;
        // Keep just enough decisions to cover the last LAST_FRAMES frames.
        while let Some(oldest) = self.recent_decisions.front() {
            let without = self.recent_decision_frames - oldest.frames;
            if without < LAST_FRAMES as u32 {
                break;
            }
            self.recent_decision_frames = without;
            self.recent_decisions.pop_front();
        }
    }

    /// The run's last seconds so far (fewer where the run is younger).
    pub fn last_seconds(&self) -> LastSeconds {
        let frames: Vec<&FrameNote> = self.recent_frames.iter().rev().take(LAST_FRAMES).collect();
        let n = frames.len().max(1) as f64;
        let hits_before = self.recent_frames.front().map_or(0, |f| f.hits);
        let hits_now = self.recent_frames.back().map_or(0, |f| f.hits);
        // The decisions whose frames fall in the window: the newest, back to LAST_FRAMES.
        let mut decisions = Vec::new();
        let mut covered = 0;
        for d in self.recent_decisions.iter().rev() {
            if covered >= LAST_FRAMES as u32 {
                break;
            }
            covered += d.frames;
            decisions.push(d);
        }
        let share = |f: fn(&DecisionNote) -> bool| {
            (!decisions.is_empty())
                .then(|| decisions.iter().filter(|d| f(d)).count() as f64 / decisions.len() as f64)
        };
        LastSeconds {
            // A run's first frame may already carry hits from before it (none in rally's
            // game, which counts from the reset); only the window's new ones count.
            hits: hits_now.saturating_sub(hits_before),
            on_road_share: frames.iter().filter(|f| f.on_road).count() as f64 / n,
            heading_error_deg: frames
                .iter()
                .map(|f| f64::from(f.heading_error_rad.abs()).to_degrees())
                .sum::<f64>()
                / n,
            max_speed_kmh: frames
                .iter()
                .map(|f| f64::from(f.speed_mps.abs()) * 3.6)
                .fold(0.0, f64::max),
            gas_share: share(|d| d.gas),
            brake_share: share(|d| d.brake),
            hand_brake_share: share(|d| d.hand_brake),
            mean_value: (!decisions.is_empty()).then(|| {
                decisions.iter().map(|d| f64::from(d.value)).sum::<f64>() / decisions.len() as f64
            }),
            reward_per_frame: frames.iter().map(|f| f64::from(f.reward)).sum::<f64>() / n,
        }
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
            last_seconds: self.last_seconds(),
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
    /// What the car did in its last seconds (why a stuck run ended stuck).
    pub last_seconds: LastSeconds,
}

impl FinishedRun {
    /// The evaluation's record of this run, numbered `run`.
    pub fn to_eval_run(&self, run: usize) -> EvalRun {
        let last = &self.last_seconds;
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
            stuck_situation: (self.end == RunEnd::Stuck)
                .then(|| self.last_seconds.stuck_situation().to_string()),
            last_max_speed_kmh: Some(last.max_speed_kmh),
            last_gas_share: last.gas_share,
            last_brake_share: last.brake_share,
            last_value: last.mean_value,
            last_reward_per_frame: Some(last.reward_per_frame),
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

    #[test]
    fn the_last_seconds_are_the_stuck_rules_window_and_its_decisions() {
        let mut run = RunFigures::new(&at(0.0, 0.0, 0));
        // 10 s of driving on the road with one hit at 2 s, then 5 s stopped off the road with
        // the gas pressed.
        for frame in 0..300 {
            let mut t = at(f64::from(frame), 20.0, u32::from(frame >= 60));
            t.on_road = true;
            run.add_frame(&t, 1.0);
            if frame % 4 == 3 {
                run.add_decision(Action::Class(31), 3.0, 4);
            }
        }
        for _ in 0..150 {
            let mut t = at(300.0, 0.0, 1);
            t.heading_error_rad = std::f32::consts::FRAC_PI_2;
            run.add_frame(&t, -0.5);
        }
        // 38 decisions of 4 frames cover the last 150 frames (and 2 before).
        for _ in 0..38 {
            // Class 26: steering 1, full gas.
            run.add_decision(Action::Class(26), -2.0, 4);
        }
        let last = run.last_seconds();
        assert_eq!(last.hits, 0, "the hit was 10 s before the end");
        assert_eq!(last.on_road_share, 0.0);
        assert!((last.heading_error_deg - 90.0).abs() < 1e-3);
        assert_eq!(last.max_speed_kmh, 0.0);
        assert_eq!(last.gas_share, Some(1.0));
        assert_eq!(last.brake_share, Some(0.0));
        assert_eq!(last.mean_value, Some(-2.0));
        assert!((last.reward_per_frame + 0.5).abs() < 1e-9);
        let done = run.finish(&at(300.0, 0.0, 1), RunEnd::Stuck, 30.0);
        let record = done.to_eval_run(0);
        assert_eq!(record.stuck_situation.as_deref(), Some("off_the_road"));
        assert_eq!(record.last_gas_share, Some(1.0));
        // A knock in the last 6 s is what stopped it.
        run.add_frame(&at(300.0, 0.0, 2), 0.0);
        assert_eq!(run.last_seconds().hits, 1);
        assert_eq!(
            run.finish(&at(300.0, 0.0, 2), RunEnd::Stuck, 30.0)
                .to_eval_run(0)
                .stuck_situation
                .as_deref(),
            Some("after_a_hit")
        );
    }
}

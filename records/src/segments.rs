//! A stage cut into the paper's 5 m segments: where crashes happened, and which parts were ever
//! driven (exploration), for evaluations and for the training runs of `runs.csv`.

use crate::training::TrainingRun;
use serde::{Deserialize, Serialize};

/// The paper counts crashes per 5 m of stage.
pub const SEGMENT_M: f64 = 5.0;

/// Per-segment counts and coverage over one stage (the last segment may be shorter).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageSegments {
    pub stage_length_m: f64,
    pub segment_m: f64,
    /// Crashes (runs ended by the car, not by the finish or the clock) per segment.
    pub crashes: Vec<u32>,
    /// Whether any run drove over the segment.
    pub driven: Vec<bool>,
}

impl StageSegments {
    /// At least one segment, whatever the length.
    pub fn new(stage_length_m: f64) -> StageSegments {
        let n = (stage_length_m.max(0.0) / SEGMENT_M).ceil().max(1.0) as usize;
        StageSegments {
            stage_length_m,
            segment_m: SEGMENT_M,
            crashes: vec![0; n],
            driven: vec![false; n],
        }
    }

    /// The segment holding distance `s` along the stage (clamped to the stage; NaN: the first).
    pub fn index(&self, s: f64) -> usize {
        let i = (s.max(0.0) / self.segment_m).floor() as usize;
        i.min(self.crashes.len() - 1)
    }

    /// Distance along the stage of the middle of segment `i`, clamped to the stage.
    pub fn centre_m(&self, i: usize) -> f64 {
        ((i as f64 + 0.5) * self.segment_m).min(self.stage_length_m.max(0.0))
    }

    pub fn add_crash(&mut self, s: f64) {
        let i = self.index(s);
        self.crashes[i] += 1;
    }

    /// Marks the stage between `a` and `b` (either order) as driven and returns how many
    /// segments that newly covered. A run moves continuously along the stage, so its start and
    /// end bound what it covered.
    pub fn add_span(&mut self, a: f64, b: f64) -> usize {
        if !(a.is_finite() && b.is_finite()) {
            return 0;
        }
        let (lo, hi) = (self.index(a.min(b)), self.index(a.max(b)));
        let mut newly = 0;
        for driven in &mut self.driven[lo..=hi] {
            newly += usize::from(!*driven);
            *driven = true;
        }
        newly
    }

    pub fn total_crashes(&self) -> u64 {
        self.crashes.iter().map(|&c| u64::from(c)).sum()
    }

    /// The share of the stage ever driven, 0 to 1.
    pub fn exploration(&self) -> f64 {
        self.driven.iter().filter(|&&d| d).count() as f64 / self.driven.len() as f64
    }

    /// The crashes of the training runs of `stage`, each where its run ended.
    pub fn of_training(runs: &[TrainingRun], stage: &str, stage_length_m: f64) -> StageSegments {
        let mut segments = StageSegments::new(stage_length_m);
        for run in runs.iter().filter(|r| r.stage == stage) {
            segments.add_span(run.start_m, run.end_m);
            if run.crashed() {
                segments.add_crash(run.end_m);
            }
        }
        segments
    }
}

/// The exploration of `stage` over training: after each of its runs (in file order), the env
/// steps and the share of the stage covered by the union of the runs' [start_m, end_m] so far.
pub fn exploration_curve(
    runs: &[TrainingRun],
    stage: &str,
    stage_length_m: f64,
) -> Vec<(f64, f64)> {
    let mut segments = StageSegments::new(stage_length_m);
    let mut covered = 0usize;
    let n = segments.driven.len() as f64;
    runs.iter()
        .filter(|r| r.stage == stage)
        .map(|r| {
            covered += segments.add_span(r.start_m, r.end_m);
            (r.env_steps as f64, covered as f64 / n)
        })
        .collect()
}

/// The stages of `runs` in order of first appearance, each with the stage length of its first
/// row.
pub fn stages(runs: &[TrainingRun]) -> Vec<(String, f64)> {
    let mut out: Vec<(String, f64)> = Vec::new();
    for r in runs {
        if !out.iter().any(|(s, _)| s == &r.stage) {
            out.push((r.stage.clone(), r.stage_length_m));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crashes_land_in_their_segment_and_add_up() {
        let mut segments = StageSegments::new(100.0);
        assert_eq!(segments.crashes.len(), 20);
        for s in [0.0, 4.99, 5.0, 1e9, -3.0, f64::NAN] {
            segments.add_crash(s);
        }
        assert_eq!(segments.crashes[0], 4);
        assert_eq!(segments.crashes[1], 1);
        assert_eq!(segments.crashes[19], 1);
        assert_eq!(segments.total_crashes(), 6);
        assert_eq!(segments.centre_m(0), 2.5);
        assert_eq!(StageSegments::new(98.0).centre_m(19), 97.5);
        assert_eq!(StageSegments::new(96.0).centre_m(19), 96.0);
    }

    #[test]
    fn exploration_is_the_union_of_driven_spans() {
        let mut segments = StageSegments::new(100.0);
        assert_eq!(segments.exploration(), 0.0);
        assert_eq!(segments.add_span(10.0, 29.0), 4); // segments 2..=5
        assert_eq!(segments.add_span(27.0, 12.0), 0); // inside the first span, reversed
        assert!((segments.exploration() - 4.0 / 20.0).abs() < 1e-12);
        segments.add_span(0.0, 100.0);
        assert_eq!(segments.exploration(), 1.0);
        assert_eq!(segments.add_span(f64::NAN, 3.0), 0);
    }

    fn run(env_steps: u64, stage: &str, start_m: f64, end_m: f64, reason: &str) -> TrainingRun {
        TrainingRun {
            env_steps,
            stage: stage.into(),
            stage_length_m: 100.0,
            start_m,
            end_m,
            distance_m: (end_m - start_m).max(0.0),
            end_reason: reason.into(),
            ..Default::default()
        }
    }

    #[test]
    fn training_crashes_and_exploration_follow_the_runs_of_a_stage() {
        let runs = [
            run(10, "coast", 10.0, 29.0, "stuck"),     // segments 2..=5
            run(20, "coast", 27.0, 12.0, "wrong_way"), // inside, reversed
            run(25, "coast", 0.0, 4.9, "off_road"),
            run(30, "snow", 0.0, 100.0, "finished"),
            run(40, "coast", 50.0, 1e9, "time_limit"),
            run(50, "coast", 0.0, 100.0, "finished"),
        ];
        let segments = StageSegments::of_training(&runs, "coast", 100.0);
        assert_eq!(segments.total_crashes(), 3);
        assert_eq!(
            (
                segments.crashes[0],
                segments.crashes[2],
                segments.crashes[5]
            ),
            (1, 1, 1)
        );
        let curve = exploration_curve(&runs, "coast", 100.0);
        assert_eq!(curve.len(), 5);
        assert!((curve[0].1 - 0.2).abs() < 1e-12);
        assert_eq!(curve[1], (20.0, curve[0].1));
        assert!((curve[2].1 - 0.25).abs() < 1e-12);
        assert_eq!(curve[4], (50.0, 1.0));
        assert_eq!(
            stages(&runs),
            vec![("coast".to_string(), 100.0), ("snow".to_string(), 100.0)]
        );
    }
}

//! A stage cut into 5 m segments, as `rally eval` counts them (`rally_eval::StageSegments`):
//! crashes per segment and the share of the stage covered by runs, from `runs.csv` rows.

use crate::run::RunRow;

/// The paper counts crashes per 5 m of stage.
pub const SEGMENT_M: f64 = 5.0;

/// Segments of a stage of this length (the last may be shorter; at least one).
pub fn segment_count(stage_length_m: f64) -> usize {
    (stage_length_m.max(0.0) / SEGMENT_M).ceil().max(1.0) as usize
}

/// The segment holding distance `s` (clamped to the stage).
pub fn segment_index(s: f64, count: usize) -> usize {
    let i = (s.max(0.0) / SEGMENT_M).floor();
    if i.is_finite() {
        (i as usize).min(count - 1)
    } else {
        count - 1
    }
}

/// Distance along the stage of the middle of segment `i`, clamped to the stage.
pub fn segment_centre_m(i: usize, stage_length_m: f64) -> f64 {
    ((i as f64 + 0.5) * SEGMENT_M).min(stage_length_m.max(0.0))
}

/// Crashes per segment of the runs of `stage`, each where its run ended (`end_m`).
pub fn crash_counts(runs: &[RunRow], stage: &str, stage_length_m: f64) -> Vec<u32> {
    let n = segment_count(stage_length_m);
    let mut counts = vec![0; n];
    for r in runs.iter().filter(|r| r.stage == stage && r.crashed()) {
        counts[segment_index(r.end_m, n)] += 1;
    }
    counts
}

/// Which segments runs have driven over.
#[derive(Clone, Debug, PartialEq)]
pub struct Coverage {
    driven: Vec<bool>,
    covered: usize,
}

impl Coverage {
    pub fn new(stage_length_m: f64) -> Coverage {
        Coverage {
            driven: vec![false; segment_count(stage_length_m)],
            covered: 0,
        }
    }

    /// Marks the stage between `a` and `b` (either order) as driven: a run moves continuously
    /// along the stage, so its start and end bound what it covered.
    pub fn add_span(&mut self, a: f64, b: f64) {
        if !(a.is_finite() && b.is_finite()) {
            return;
        }
        let n = self.driven.len();
        let (lo, hi) = (segment_index(a.min(b), n), segment_index(a.max(b), n));
        for d in &mut self.driven[lo..=hi] {
            if !*d {
                *d = true;
                self.covered += 1;
            }
        }
    }

    /// The share of the stage driven, 0 to 1.
    pub fn share(&self) -> f64 {
        self.covered as f64 / self.driven.len() as f64
    }
}

/// The exploration of `stage` over training: after each of its runs (in file order), the env
/// steps and the share of the stage covered by the union of the runs' [start_m, end_m] so far.
pub fn exploration_curve(runs: &[RunRow], stage: &str, stage_length_m: f64) -> Vec<(f64, f64)> {
    let mut coverage = Coverage::new(stage_length_m);
    runs.iter()
        .filter(|r| r.stage == stage)
        .map(|r| {
            coverage.add_span(r.start_m, r.end_m);
            (r.env_steps as f64, coverage.share())
        })
        .collect()
}

/// The stages of `runs` in order of first appearance, each with the stage length of its first
/// row.
pub fn stages(runs: &[RunRow]) -> Vec<(String, f64)> {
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

    fn run(env_steps: u64, stage: &str, start_m: f64, end_m: f64, reason: &str) -> RunRow {
        RunRow {
            line: 0,
            env_steps,
            stage: stage.into(),
            stage_length_m: 100.0,
            start_m,
            end_m,
            distance_m: (end_m - start_m).max(0.0),
            avg_speed_kmh: 10.0,
            hits: 0,
            end_reason: reason.into(),
            end_x_m: 0.0,
            end_y_m: 0.0,
        }
    }

    #[test]
    fn crash_counts_add_up_to_the_crashed_runs_of_the_stage() {
        let runs = [
            run(10, "coast", 0.0, 3.0, "stuck"),
            run(20, "coast", 0.0, 4.9, "off_road"),
            run(30, "coast", 0.0, 5.0, "wrong_way"),
            run(40, "coast", 0.0, 100.0, "finished"),
            run(50, "coast", 50.0, 1e9, "time_limit"),
            run(60, "coast", 50.0, 250.0, "stuck"),
            run(70, "snow", 0.0, 3.0, "stuck"),
        ];
        let counts = crash_counts(&runs, "coast", 100.0);
        assert_eq!(counts.len(), 20);
        assert_eq!((counts[0], counts[1], counts[19]), (2, 1, 1));
        let crashed = runs
            .iter()
            .filter(|r| r.stage == "coast" && r.crashed())
            .count();
        assert_eq!(counts.iter().sum::<u32>() as usize, crashed);
        assert_eq!(segment_centre_m(0, 100.0), 2.5);
        assert_eq!(segment_centre_m(19, 98.0), 97.5);
        assert_eq!(segment_centre_m(19, 96.0), 96.0);
    }

    #[test]
    fn exploration_grows_with_the_union_of_spans() {
        let runs = [
            run(10, "coast", 10.0, 29.0, "stuck"),     // segments 2..=5
            run(20, "coast", 27.0, 12.0, "wrong_way"), // inside, reversed
            run(30, "snow", 0.0, 100.0, "finished"),
            run(40, "coast", 0.0, 100.0, "finished"),
        ];
        let curve = exploration_curve(&runs, "coast", 100.0);
        assert_eq!(curve.len(), 3);
        assert!((curve[0].1 - 0.2).abs() < 1e-12);
        assert_eq!(curve[1], (20.0, curve[0].1));
        assert_eq!(curve[2], (40.0, 1.0));
        assert_eq!(
            stages(&runs),
            vec![("coast".to_string(), 100.0), ("snow".to_string(), 100.0)]
        );
    }
}

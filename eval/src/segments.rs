//! A stage cut into 5 m segments: where crashes happened, and which parts were ever driven.

use serde::{Deserialize, Serialize};

/// The paper counts crashes per 5 m of stage.
pub const SEGMENT_M: f64 = 5.0;

/// Per-segment counts and coverage over one stage.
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
    pub fn new(stage_length_m: f64) -> StageSegments {
        let n = (stage_length_m.max(0.0) / SEGMENT_M).ceil().max(1.0) as usize;
        StageSegments {
            stage_length_m,
            segment_m: SEGMENT_M,
            crashes: vec![0; n],
            driven: vec![false; n],
        }
    }

    /// The segment holding distance `s` along the stage (clamped to the stage).
    pub fn index(&self, s: f64) -> usize {
        let i = (s.max(0.0) / self.segment_m).floor() as usize;
        i.min(self.crashes.len() - 1)
    }

    pub fn add_crash(&mut self, s: f64) {
        let i = self.index(s);
        self.crashes[i] += 1;
    }

    /// Marks the stage between `a` and `b` (either order) as driven. A run moves continuously
    /// along the stage, so its start and end bound what it covered.
    pub fn add_span(&mut self, a: f64, b: f64) {
        if !(a.is_finite() && b.is_finite()) {
            return;
        }
        let (lo, hi) = (self.index(a.min(b)), self.index(a.max(b)));
        for driven in &mut self.driven[lo..=hi] {
            *driven = true;
        }
    }

    pub fn total_crashes(&self) -> u64 {
        self.crashes.iter().map(|&c| u64::from(c)).sum()
    }

    /// The share of the stage ever driven, 0 to 1.
    pub fn exploration(&self) -> f64 {
        self.driven.iter().filter(|&&d| d).count() as f64 / self.driven.len() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crashes_land_in_their_segment_and_add_up() {
        let mut segments = StageSegments::new(100.0);
        assert_eq!(segments.crashes.len(), 20);
        segments.add_crash(0.0);
        segments.add_crash(4.99);
        segments.add_crash(5.0);
        segments.add_crash(1e9);
        segments.add_crash(-3.0);
        assert_eq!(segments.crashes[0], 3);
        assert_eq!(segments.crashes[1], 1);
        assert_eq!(segments.crashes[19], 1);
        assert_eq!(segments.total_crashes(), 5);
    }

    #[test]
    fn exploration_is_the_union_of_driven_spans() {
        let mut segments = StageSegments::new(100.0);
        assert_eq!(segments.exploration(), 0.0);
        segments.add_span(10.0, 29.0); // segments 2..=5
        segments.add_span(27.0, 12.0); // inside the first span, reversed
        assert!((segments.exploration() - 4.0 / 20.0).abs() < 1e-12);
        segments.add_span(0.0, 100.0);
        assert_eq!(segments.exploration(), 1.0);
        segments.add_span(f64::NAN, 3.0);
        assert_eq!(segments.exploration(), 1.0);
    }
}

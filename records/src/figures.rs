//! The driving figures of a set of runs, one definition for the learner's status, the
//! training curves and evaluations:
//!
//! - **mean distance**: the mean over runs of the distance driven along the stage (a car that
//!   went backwards drove 0 m);
//! - **mean speed**: the time average over all runs, each run's average speed weighted by its
//!   steps (= total path over total time; weighting by distance would count fast runs twice);
//! - **hits per km**: all hits over all kilometres driven.

use rally_proto::bus::RunStats;
use serde::{Deserialize, Serialize};

/// What the figures need of a run record.
pub trait DrivenRun {
    /// Distance along the stage, m (negative: went backwards).
    fn distance_m(&self) -> f64;
    /// Time average of the speed over the run, km/h.
    fn avg_speed_kmh(&self) -> f64;
    /// Duration of the run in game steps (its weight in the mean speed).
    fn steps(&self) -> u64;
    fn hits(&self) -> u64;
    /// The run's return, where the record has one.
    fn total_reward(&self) -> f64 {
        0.0
    }
}

/// Averages over a window of finished runs (the learner's status, `metrics.csv`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DrivingFigures {
    /// Runs in the window (and in the whole learner process).
    pub runs: u64,
    pub runs_total: u64,
    pub mean_distance_m: f64,
    /// Time average (step-weighted), km/h.
    pub mean_speed_kmh: f64,
    /// 0 when nothing was driven.
    pub hits_per_km: f64,
    pub mean_reward: f64,
}

impl DrivingFigures {
    /// The figures of `runs` (see the module doc); `runs_total` is carried as given.
    pub fn from_runs<'a, R: DrivenRun + 'a>(
        runs: impl IntoIterator<Item = &'a R>,
        runs_total: u64,
    ) -> Self {
        let mut count = 0u64;
        let (mut distance_m, mut steps, mut speed_x_steps) = (0.0, 0u64, 0.0);
        let (mut hits, mut reward) = (0u64, 0.0);
        for run in runs {
            count += 1;
            distance_m += run.distance_m().max(0.0);
            steps += run.steps();
            speed_x_steps += run.avg_speed_kmh() * run.steps() as f64;
            hits += run.hits();
            reward += run.total_reward();
        }
        if count == 0 {
            return DrivingFigures {
                runs_total,
                ..Default::default()
            };
        }
        DrivingFigures {
            runs: count,
            runs_total,
            mean_distance_m: distance_m / count as f64,
            mean_speed_kmh: if steps > 0 {
                speed_x_steps / steps as f64
            } else {
                0.0
            },
            hits_per_km: hits_per_km(hits, distance_m).unwrap_or(0.0),
            mean_reward: reward / count as f64,
        }
    }

    /// Kilometres driven by the runs of the window.
    pub fn total_km(&self) -> f64 {
        self.mean_distance_m * self.runs as f64 / 1000.0
    }
}

/// Hits per km driven; `None` when nothing was driven.
pub fn hits_per_km(hits: u64, distance_m: f64) -> Option<f64> {
    (distance_m > 0.0).then(|| hits as f64 / (distance_m / 1000.0))
}

impl DrivenRun for RunStats {
    fn distance_m(&self) -> f64 {
        self.distance_m
    }
    fn avg_speed_kmh(&self) -> f64 {
        self.avg_speed_kmh
    }
    fn steps(&self) -> u64 {
        u64::from(self.steps)
    }
    fn hits(&self) -> u64 {
        u64::from(self.hits)
    }
    fn total_reward(&self) -> f64 {
        self.total_reward
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(distance_m: f64, avg_speed_kmh: f64, steps: u32, hits: u32) -> RunStats {
        RunStats {
            distance_m,
            avg_speed_kmh,
            steps,
            hits,
            total_reward: 1.0,
            ..Default::default()
        }
    }

    #[test]
    fn speed_is_weighted_by_time_and_hits_by_distance() {
        // 1 km at 60 km/h for 100 steps, 3 km at 20 km/h for 300 steps: 30 km/h over the time.
        let runs = [run(1000.0, 60.0, 100, 2), run(3000.0, 20.0, 300, 1)];
        let figures = DrivingFigures::from_runs(&runs, 7);
        assert_eq!((figures.runs, figures.runs_total), (2, 7));
        assert_eq!(figures.mean_distance_m, 2000.0);
        assert!((figures.mean_speed_kmh - 30.0).abs() < 1e-9);
        assert_eq!(figures.hits_per_km, 0.75);
        assert_eq!(figures.mean_reward, 1.0);
        assert!((figures.total_km() - 4.0).abs() < 1e-12);
    }

    #[test]
    fn backwards_and_empty_windows_count_nothing_driven() {
        let figures = DrivingFigures::from_runs(&[run(-50.0, 5.0, 10, 3)], 1);
        assert_eq!((figures.mean_distance_m, figures.hits_per_km), (0.0, 0.0));
        let none: [RunStats; 0] = [];
        let empty = DrivingFigures::from_runs(&none, 4);
        assert_eq!(
            (empty.runs, empty.runs_total, empty.mean_speed_kmh),
            (0, 4, 0.0)
        );
        assert_eq!(hits_per_km(3, 0.0), None);
    }
}

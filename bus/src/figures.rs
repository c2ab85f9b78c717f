//! Driving figures averaged over a window of finished runs (the status's `recent`).

use crate::RunStats;
use serde::{Deserialize, Serialize};

/// Averages over a window of finished runs.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DrivingFigures {
    /// Runs in the window (and in the whole learner process).
    pub runs: u64,
    pub runs_total: u64,
    pub mean_distance_m: f64,
    pub mean_speed_kmh: f64,
    pub hits_per_km: f64,
    pub mean_reward: f64,
}

impl DrivingFigures {
    /// Figures over `runs` (distance-weighted speed, hits per driven km).
    pub fn from_runs<'a>(runs: impl IntoIterator<Item = &'a RunStats>, runs_total: u64) -> Self {
        let mut count = 0u64;
        let (mut distance_m, mut speed_x_distance, mut hits, mut reward) = (0.0, 0.0, 0u64, 0.0);
        for run in runs {
            count += 1;
            let driven = run.distance_m.max(0.0);
            distance_m += driven;
            speed_x_distance += run.avg_speed_kmh * driven;
            hits += u64::from(run.hits);
            reward += run.total_reward;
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
            mean_speed_kmh: if distance_m > 0.0 {
                speed_x_distance / distance_m
            } else {
                0.0
            },
            hits_per_km: if distance_m > 0.0 {
                hits as f64 / (distance_m / 1000.0)
            } else {
                0.0
            },
            mean_reward: reward / count as f64,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn driving_figures_weight_speed_by_distance() {
        let runs = [
            RunStats {
                distance_m: 1000.0,
                avg_speed_kmh: 60.0,
                hits: 2,
                ..Default::default()
            },
            RunStats {
                distance_m: 0.0,
                avg_speed_kmh: 0.0,
                hits: 0,
                ..Default::default()
            },
        ];
        let figures = DrivingFigures::from_runs(&runs, 5);
        assert_eq!(figures.runs, 2);
        assert_eq!(figures.runs_total, 5);
        assert_eq!(figures.mean_distance_m, 500.0);
        assert_eq!(figures.mean_speed_kmh, 60.0);
        assert_eq!(figures.hits_per_km, 2.0);
    }
}

//! `stages.csv`: the driving figures of each stage a run trains on, one row per stage per learner
//! status, so that a run over several stages has one curve per stage. Generated stages count
//! as one family, `generated` ([`stage_group`]).

use crate::figures::DrivingFigures;
use crate::fixed;
use crate::metrics::Rolling;
use crate::table::{read_rows, Appender};
use crate::RecordsError;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The family a stage's figures are counted under: `generated` for every generated stage (a
/// pool has many, each driven a few times), else the stage's own name.
pub fn stage_group(stage: &str) -> &str {
    if stage.starts_with("generated:") {
        "generated"
    } else {
        stage
    }
}

/// One stage (or family) at one learner status.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StageRow {
    #[serde(serialize_with = "fixed::d1")]
    pub uptime_s: f64,
    pub version: u64,
    /// The whole run's env steps at this status (all stages together).
    pub env_steps: u64,
    pub stage: String,
    /// Runs of this stage finished so far in this learner process.
    pub runs_total: u64,
    /// [`DrivingFigures`] of this stage's last finished runs.
    #[serde(serialize_with = "fixed::d1")]
    pub mean_distance_m: f64,
    #[serde(serialize_with = "fixed::d2")]
    pub mean_speed_kmh: f64,
    #[serde(serialize_with = "fixed::d3")]
    pub hits_per_km: f64,
    #[serde(serialize_with = "fixed::d3")]
    pub mean_reward: f64,
    /// [`Rolling`] figures of this stage's runs of the last env steps.
    pub rolling_runs: u64,
    #[serde(serialize_with = "fixed::d1")]
    pub rolling_distance_mean_m: f64,
    #[serde(serialize_with = "fixed::d2")]
    pub rolling_speed_mean_kmh: f64,
    /// Share 0..1 of the stage driven so far (a family: the mean over its stages).
    #[serde(default, serialize_with = "fixed::opt_d4")]
    pub exploration: Option<f64>,
}

impl StageRow {
    /// The row of `stage` from its recent figures, rolling figures and exploration.
    pub fn new(
        stage: &str,
        recent: &DrivingFigures,
        rolling: Rolling,
        exploration: Option<f64>,
    ) -> StageRow {
        StageRow {
            stage: stage.to_string(),
            runs_total: recent.runs_total,
            mean_distance_m: recent.mean_distance_m,
            mean_speed_kmh: recent.mean_speed_kmh,
            hits_per_km: recent.hits_per_km,
            mean_reward: recent.mean_reward,
            rolling_runs: rolling.runs,
            rolling_distance_mean_m: rolling.distance_mean_m,
            rolling_speed_mean_kmh: rolling.speed_mean_kmh,
            exploration,
            ..StageRow::default()
        }
    }
}

/// Appends rows to a run folder's `stages.csv`, flushed at each status.
pub struct StagesCsv(Appender);

impl StagesCsv {
    pub fn open(run_dir: &Path) -> Result<StagesCsv, RecordsError> {
        Appender::open(&run_dir.join(crate::files::STAGES)).map(StagesCsv)
    }

    /// The rows of one status, flushed together.
    pub fn append(&mut self, rows: &[StageRow]) -> Result<(), RecordsError> {
        for row in rows {
            self.0.append(row)?;
        }
        self.0.flush()
    }
}

/// Reads a `stages.csv`.
pub fn read_stages(path: &Path) -> Result<Vec<StageRow>, RecordsError> {
    read_rows(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generated_stages_are_one_family() {
        assert_eq!(stage_group("generated:12"), "generated");
        assert_eq!(stage_group("generated:12:snow"), "generated");
        assert_eq!(stage_group("coast"), "coast");
    }

    #[test]
    fn rows_round_trip_and_a_reopen_appends() {
        let dir = tempfile::tempdir().unwrap();
        let figures = DrivingFigures {
            runs: 2,
            runs_total: 5,
            mean_distance_m: 120.25,
            mean_speed_kmh: 30.5,
            hits_per_km: 4.0,
            mean_reward: 1.5,
        };
        let rolling = Rolling {
            runs: 3,
            distance_mean_m: 99.0,
            ..Rolling::default()
        };
        let row = StageRow {
            env_steps: 40,
            ..StageRow::new("snow", &figures, rolling, Some(0.25))
        };
        for _ in 0..2 {
            let mut csv = StagesCsv::open(dir.path()).unwrap();
            csv.append(&[row.clone(), StageRow::new("coast", &figures, rolling, None)])
                .unwrap();
        }
        let rows = read_stages(&dir.path().join("stages.csv")).unwrap();
        assert_eq!(rows.len(), 4);
        assert_eq!(rows[2].stage, "snow");
        assert_eq!(rows[2].env_steps, 40);
        assert_eq!(rows[2].runs_total, 5);
        assert!((rows[2].mean_distance_m - 120.2).abs() < 0.11);
        assert_eq!(rows[2].exploration, Some(0.25));
        assert_eq!(rows[3].exploration, None);
    }
}

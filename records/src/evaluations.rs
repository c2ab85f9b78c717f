//! `eval.csv`: the evaluator's record, one row per stage per evaluation during training (the
//! policy of one weights version on one stage, under the evaluator's fixed protocol).

use crate::table::{read_rows, Appender};
use crate::RecordsError;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One stage of one evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalRow {
    /// When the evaluation ended, seconds since the Unix epoch.
    pub unix_s: f64,
    /// The weights version evaluated and the env steps the learner had trained it for.
    pub version: u64,
    pub env_steps: u64,
    pub stage: String,
    /// `held-out` (a stage the run never trains on) or `training`.
    pub group: String,
    pub runs: usize,
    /// Mean progress along the stage per run, m.
    pub distance_m: f64,
    /// Time average of the speed over every run, km/h.
    pub speed_kmh: f64,
    /// Empty when nothing was driven.
    pub hits_per_km: Option<f64>,
    /// Shares of the runs by how they ended (crashes: stuck, off the road, wrong way).
    pub stuck: f64,
    pub off_road: f64,
    pub wrong_way: f64,
    pub finished: f64,
    /// Stopped by the frame cap or the game's clock (not a crash).
    pub cut_by_clock: f64,
    /// Share of the stage that some run drove, 0 to 1.
    pub exploration: f64,
}

/// Appends rows to a run folder's `eval.csv` (a resumed run continues it).
pub struct EvalCsv(Appender);

impl EvalCsv {
    pub fn open(run_dir: &Path) -> Result<EvalCsv, RecordsError> {
        Appender::open(&run_dir.join(crate::files::EVAL)).map(EvalCsv)
    }

    /// Appends the rows and flushes them, so a reader sees whole evaluations.
    pub fn append(&mut self, rows: &[EvalRow]) -> Result<(), RecordsError> {
        for row in rows {
            self.0.append(row)?;
        }
        self.0.flush()
    }
}

/// Reads an `eval.csv`.
pub fn read_eval_rows(path: &Path) -> Result<Vec<EvalRow>, RecordsError> {
    read_rows(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_round_trip_and_a_resumed_file_keeps_one_header() {
        let dir = tempfile::tempdir().unwrap();
        let row = EvalRow {
            unix_s: 1.5e9,
            version: 12,
            env_steps: 3400,
            stage: "generated:7".into(),
            group: "held-out".into(),
            runs: 10,
            distance_m: 212.5,
            speed_kmh: 61.0,
            hits_per_km: None,
            stuck: 0.3,
            off_road: 0.2,
            wrong_way: 0.0,
            finished: 0.0,
            cut_by_clock: 0.5,
            exploration: 0.4,
        };
        EvalCsv::open(dir.path())
            .unwrap()
            .append(std::slice::from_ref(&row))
            .unwrap();
        EvalCsv::open(dir.path())
            .unwrap()
            .append(std::slice::from_ref(&row))
            .unwrap();
        let path = dir.path().join(crate::files::EVAL);
        assert_eq!(read_eval_rows(&path).unwrap(), vec![row.clone(), row]);
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.matches("unix_s").count(), 1, "{text}");
    }
}

//! `runs.csv`: one row per finished training run, as an actor reported it, with the learner's
//! uptime, version and env steps when it arrived. Crash maps and exploration are drawn from it.

use crate::figures::DrivenRun;
use crate::fixed;
use crate::table::{read_rows, Appender};
use crate::RecordsError;
use rally_proto::bus::RunStats;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One row of `runs.csv`. Reading, the columns the pictures do not need may be absent.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainingRun {
    /// Seconds since the learner process started.
    #[serde(default, serialize_with = "fixed::d1")]
    pub uptime_s: f64,
    /// The learner's weights version when the run arrived.
    #[serde(default)]
    pub version: u64,
    /// The learner's env steps when the run arrived.
    pub env_steps: u64,
    #[serde(default)]
    pub actor: String,
    #[serde(default)]
    pub worker: u32,
    pub stage: String,
    #[serde(serialize_with = "fixed::d1")]
    pub stage_length_m: f64,
    /// Distances along the stage's centre line where the run started and ended.
    #[serde(serialize_with = "fixed::d2")]
    pub start_m: f64,
    #[serde(serialize_with = "fixed::d2")]
    pub end_m: f64,
    #[serde(serialize_with = "fixed::d2")]
    pub distance_m: f64,
    #[serde(serialize_with = "fixed::d2")]
    pub avg_speed_kmh: f64,
    pub hits: u32,
    /// A [`crate::RunEnd`] name.
    pub end_reason: String,
    #[serde(serialize_with = "fixed::d2")]
    pub end_x_m: f64,
    #[serde(serialize_with = "fixed::d2")]
    pub end_y_m: f64,
    #[serde(default)]
    pub steps: u32,
    /// The weights version the run was driven with.
    #[serde(default)]
    pub weights_version: u64,
    #[serde(default, serialize_with = "fixed::d4")]
    pub total_reward: f64,
}

impl TrainingRun {
    /// The row of an actor's report, arrived when the learner was at `version` and `env_steps`.
    /// Names come from the network: commas and line breaks become `_`, so every row stays one
    /// line of plain fields.
    pub fn from_stats(run: &RunStats, uptime_s: f64, version: u64, env_steps: u64) -> TrainingRun {
        let clean = |s: &str| s.replace([',', '\n', '\r', '"'], "_");
        TrainingRun {
            uptime_s,
            version,
            env_steps,
            actor: clean(&run.actor),
            worker: run.worker,
            stage: clean(&run.stage),
            stage_length_m: run.stage_length_m,
            start_m: run.start_m,
            end_m: run.end_m,
            distance_m: run.distance_m,
            avg_speed_kmh: run.avg_speed_kmh,
            hits: run.hits,
            end_reason: clean(&run.end_reason),
            end_x_m: run.end_x_m,
            end_y_m: run.end_y_m,
            steps: run.steps,
            weights_version: run.weights_version,
            total_reward: run.total_reward,
        }
    }

    /// The crash rule ([`crate::is_crash`]) on this run.
    pub fn crashed(&self) -> bool {
        crate::is_crash(&self.end_reason)
    }
}

impl DrivenRun for TrainingRun {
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

/// Appends rows to a run folder's `runs.csv` (a resumed run continues it).
pub struct RunsCsv(Appender);

impl RunsCsv {
    pub fn open(run_dir: &Path) -> Result<RunsCsv, RecordsError> {
        Appender::open(&run_dir.join(crate::files::RUNS)).map(RunsCsv)
    }

    pub fn append(&mut self, run: &TrainingRun) -> Result<(), RecordsError> {
        self.0.append(run)
    }

    pub fn flush(&mut self) -> Result<(), RecordsError> {
        self.0.flush()
    }
}

/// Reads a `runs.csv`.
pub fn read_runs(path: &Path) -> Result<Vec<TrainingRun>, RecordsError> {
    read_rows(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The header `runs.csv` has always had.
    const HEADER: &str = "uptime_s,version,env_steps,actor,worker,stage,stage_length_m,start_m,\
end_m,distance_m,avg_speed_kmh,hits,end_reason,end_x_m,end_y_m,steps,weights_version,total_reward";

    #[test]
    fn rows_keep_their_columns_and_precision_and_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let stats = RunStats {
            actor: "a,b".into(),
            worker: 1,
            stage: "coast".into(),
            stage_length_m: 100.0,
            start_m: 10.0,
            end_m: 30.5,
            distance_m: 20.5,
            avg_speed_kmh: 33.333,
            hits: 2,
            end_reason: "stuck".into(),
            steps: 90,
            total_reward: 1.23456,
            ..Default::default()
        };
        for _ in 0..2 {
            // A reopen appends without a second header.
            let mut csv = RunsCsv::open(dir.path()).unwrap();
            csv.append(&TrainingRun::from_stats(&stats, 1.26, 3, 900))
                .unwrap();
            csv.flush().unwrap();
        }
        let path = dir.path().join("runs.csv");
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 3, "{text}");
        assert_eq!(lines[0], HEADER);
        assert_eq!(
            lines[1],
            "1.3,3,900,a_b,1,coast,100.0,10.00,30.50,20.50,33.33,2,stuck,0.00,0.00,90,0,1.2346"
        );
        let rows = read_runs(&path).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(
            (rows[0].env_steps, rows[0].steps, rows[0].hits),
            (900, 90, 2)
        );
        assert!(rows[0].crashed());
    }

    #[test]
    fn errors_name_the_file_line_and_column() {
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str, text: &str| {
            let p = dir.path().join(name);
            std::fs::write(&p, text).unwrap();
            p
        };
        // The columns pictures need are enough (older files).
        let p = write(
            "runs.csv",
            "env_steps,stage,stage_length_m,start_m,end_m,distance_m,avg_speed_kmh,hits,end_reason,end_x_m,end_y_m\n\
             10,coast,100.0,0,5,5,10,0,stuck,1,2\n\
             \n\
             20,coast,100.0,0,oops,5,10,0,stuck,1,2\n",
        );
        let msg = read_runs(&p).unwrap_err().to_string();
        assert!(msg.contains("runs.csv") && msg.contains("line 4"), "{msg}");
        assert!(msg.contains("end_m") && msg.contains("oops"), "{msg}");

        let p = write("short.csv", "env_steps,stage\n1,coast\n");
        let msg = read_runs(&p).unwrap_err().to_string();
        assert!(
            msg.contains("short.csv") && msg.contains("stage_length_m"),
            "{msg}"
        );

        let p = write("ragged.csv", "env_steps,stage\n1\n");
        let msg = read_runs(&p).unwrap_err().to_string();
        assert!(msg.contains("line 2") && msg.contains("1 fields"), "{msg}");

        let p = write("empty.csv", "");
        assert!(read_runs(&p).unwrap_err().to_string().contains("no header"));
        let msg = read_runs(&dir.path().join("absent.csv"))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("absent.csv"), "{msg}");
    }
}

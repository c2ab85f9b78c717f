//! `metrics.csv`: one row per learner status (about one a second): throughput, the driving
//! figures of the last finished runs, the rolling figures, the stage exploration and the
//! learning diagnostics. Which columns, in which order and precision, is
//! `rally_bus::metrics::METRICS`; this module appends the cells, upgrades an older file's
//! header and reads rows back by column name.

use crate::learning::LearningFigures;
use crate::table::{read_rows, Appender};
use crate::RecordsError;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Mean and standard deviation over the runs of the last env steps (each run counts once).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Rolling {
    pub runs: u64,
    pub speed_mean_kmh: f64,
    pub speed_std_kmh: f64,
    pub distance_mean_m: f64,
    pub distance_std_m: f64,
}

/// One row of `metrics.csv` as its readers (`rally plot`, experiments) see it: the columns
/// they use, by name. Reading, only the driving columns are required: columns added after a
/// run was written are absent there (0, or `None` for the rolling figures). Every field is a
/// column of `rally_bus::metrics::METRICS` (a test there checks it), which writes the file.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MetricsRow {
    pub uptime_s: f64,
    #[serde(default)]
    pub version: u64,
    pub env_steps: u64,
    #[serde(default)]
    pub updates_per_s: f64,
    #[serde(default)]
    pub env_steps_per_s: f64,
    #[serde(default)]
    pub bytes_per_update: f64,
    #[serde(default)]
    pub mean_staleness: f64,
    #[serde(default)]
    pub actors_alive: u64,
    #[serde(default)]
    pub dropped_total: u64,
    /// Training runs finished so far; the `mean_*` figures mean nothing while it is 0.
    pub runs_total: u64,
    /// [`crate::DrivingFigures`] of the last finished training runs (the learner's window).
    pub mean_distance_m: f64,
    pub mean_speed_kmh: f64,
    pub hits_per_km: f64,
    pub mean_reward: f64,
    #[serde(default)]
    pub gradients_received: u64,
    #[serde(default)]
    pub updates_applied: u64,
    #[serde(default)]
    pub rolling_runs: Option<u64>,
    #[serde(default)]
    pub rolling_speed_mean_kmh: Option<f64>,
    #[serde(default)]
    pub rolling_speed_std_kmh: Option<f64>,
    #[serde(default)]
    pub rolling_distance_mean_m: Option<f64>,
    #[serde(default)]
    pub rolling_distance_std_m: Option<f64>,
    /// Share 0..1 of the stage driven so far (the mean over stages when there are several).
    #[serde(default)]
    pub exploration: Option<f64>,
    // The learning diagnostics of the interval ([`crate::LearningFigures`], whose module
    // comment has the formulas); empty when no gradient with learning stats was applied.
    #[serde(default)]
    pub policy_loss: Option<f64>,
    #[serde(default)]
    pub value_loss: Option<f64>,
    #[serde(default)]
    pub entropy: Option<f64>,
    #[serde(default)]
    pub entropy_rel: Option<f64>,
    #[serde(default)]
    pub grad_norm_mean: Option<f64>,
    #[serde(default)]
    pub grad_norm_max: Option<f64>,
    #[serde(default)]
    pub clipped_share: Option<f64>,
    #[serde(default)]
    pub return_mean: Option<f64>,
    #[serde(default)]
    pub value_mean: Option<f64>,
    #[serde(default)]
    pub advantage_mean: Option<f64>,
    #[serde(default)]
    pub advantage_std: Option<f64>,
    #[serde(default)]
    pub explained_variance: Option<f64>,
    /// The learning rate in force at the end of the interval.
    #[serde(default)]
    pub learning_rate: Option<f64>,
    /// The largest staleness of the interval's applied gradients (`mean_staleness` is the mean).
    #[serde(default)]
    pub max_staleness: Option<u64>,
    // The shared features' health (after `max_staleness`: older files end there).
    #[serde(default)]
    pub features_zero_share: Option<f64>,
    #[serde(default)]
    pub lstm_saturated_share: Option<f64>,
    // How far the interval's updates moved the network (the learner's RMSProp step, L2 over
    // every parameter, before any cap): mean, max, and the share the cap shortened.
    #[serde(default)]
    pub update_norm_mean: Option<f64>,
    #[serde(default)]
    pub update_norm_max: Option<f64>,
    #[serde(default)]
    pub update_capped_share: Option<f64>,
    // The shared features' scale (mean |x| of the encoder's and the LSTM's outputs).
    #[serde(default)]
    pub features_abs_mean: Option<f64>,
    #[serde(default)]
    pub hidden_abs_mean: Option<f64>,
    // The same figures on the workers' fixed probes, and the policy's KL between a worker's
    // consecutive measurements of its probe (empty in an interval without one).
    #[serde(default)]
    pub probe_entropy_rel: Option<f64>,
    #[serde(default)]
    pub probe_value_mean: Option<f64>,
    #[serde(default)]
    pub probe_hidden_abs_mean: Option<f64>,
    #[serde(default)]
    pub probe_kl_mean: Option<f64>,
}

impl MetricsRow {
    /// The rolling figures, when the row has them all.
    pub fn rolling(&self) -> Option<Rolling> {
        Some(Rolling {
            runs: self.rolling_runs?,
            speed_mean_kmh: self.rolling_speed_mean_kmh?,
            speed_std_kmh: self.rolling_speed_std_kmh?,
            distance_mean_m: self.rolling_distance_mean_m?,
            distance_std_m: self.rolling_distance_std_m?,
        })
    }

    /// The learning diagnostics, when the row has them.
    pub fn learning(&self) -> Option<LearningFigures> {
        Some(LearningFigures {
            updates: 0,
            steps: 0,
            policy_loss: self.policy_loss?,
            value_loss: self.value_loss?,
            entropy: self.entropy?,
            entropy_rel: self.entropy_rel,
            grad_norm_mean: self.grad_norm_mean?,
            grad_norm_max: self.grad_norm_max?,
            clipped_share: self.clipped_share?,
            return_mean: self.return_mean?,
            value_mean: self.value_mean?,
            advantage_mean: self.advantage_mean?,
            advantage_std: self.advantage_std?,
            explained_variance: self.explained_variance,
            features_zero_share: self.features_zero_share.unwrap_or(0.0),
            lstm_saturated_share: self.lstm_saturated_share.unwrap_or(0.0),
            features_abs_mean: self.features_abs_mean.unwrap_or(0.0),
            hidden_abs_mean: self.hidden_abs_mean.unwrap_or(0.0),
            probe_entropy_rel: self.probe_entropy_rel,
            probe_value_mean: self.probe_value_mean,
            probe_hidden_abs_mean: self.probe_hidden_abs_mean,
            probe_kl_mean: self.probe_kl_mean,
        })
    }

    pub fn set_learning(&mut self, f: &LearningFigures) {
        self.policy_loss = Some(f.policy_loss);
        self.value_loss = Some(f.value_loss);
        self.entropy = Some(f.entropy);
        self.entropy_rel = f.entropy_rel;
        self.grad_norm_mean = Some(f.grad_norm_mean);
        self.grad_norm_max = Some(f.grad_norm_max);
        self.clipped_share = Some(f.clipped_share);
        self.return_mean = Some(f.return_mean);
        self.value_mean = Some(f.value_mean);
        self.advantage_mean = Some(f.advantage_mean);
        self.advantage_std = Some(f.advantage_std);
        self.explained_variance = f.explained_variance;
        self.features_zero_share = Some(f.features_zero_share);
        self.lstm_saturated_share = Some(f.lstm_saturated_share);
        self.features_abs_mean = Some(f.features_abs_mean);
        self.hidden_abs_mean = Some(f.hidden_abs_mean);
        self.probe_entropy_rel = f.probe_entropy_rel;
        self.probe_value_mean = f.probe_value_mean;
        self.probe_hidden_abs_mean = f.probe_hidden_abs_mean;
        self.probe_kl_mean = f.probe_kl_mean;
    }

    pub fn set_rolling(&mut self, rolling: Rolling) {
        self.rolling_runs = Some(rolling.runs);
        self.rolling_speed_mean_kmh = Some(rolling.speed_mean_kmh);
        self.rolling_speed_std_kmh = Some(rolling.speed_std_kmh);
        self.rolling_distance_mean_m = Some(rolling.distance_mean_m);
        self.rolling_distance_std_m = Some(rolling.distance_std_m);
    }
}

/// Appends rows to a run folder's `metrics.csv` (a resumed run continues its curves), each
/// flushed at once so a crash loses nothing written. Its columns are given, not known here:
/// the learner writes `rally_bus::metrics::METRICS`, the one list of the figures.
pub struct MetricsCsv {
    path: PathBuf,
    appender: Appender,
    columns: usize,
}

impl MetricsCsv {
    /// Opens for appending; a file written with other columns (a run resumed by a newer binary)
    /// is first rewritten with `columns`, its old rows kept by column name and the new columns
    /// empty, so the file stays one table.
    pub fn open(run_dir: &Path, columns: &[&str]) -> Result<MetricsCsv, RecordsError> {
        let path = run_dir.join(crate::files::METRICS);
        upgrade_header(&path, columns)?;
        let mut appender = Appender::open(&path)?;
        if appender.is_new {
            appender.cells(columns)?;
        }
        Ok(MetricsCsv {
            path,
            appender,
            columns: columns.len(),
        })
    }

    /// One row, a cell per column (empty: no figure this interval).
    pub fn append(&mut self, cells: &[String]) -> Result<(), RecordsError> {
        if cells.len() != self.columns {
            return Err(RecordsError::Data {
                path: self.path.clone(),
                message: format!("{} cells for {} columns", cells.len(), self.columns),
            });
        }
        self.appender.cells(cells)?;
        self.appender.flush()
    }
}

/// Rewrites `path` with the header `columns` when its own differs (through a temporary file
/// and a rename: a crash leaves the old file or the new one, never half of one); one that
/// differs and does not read is renamed `metrics.csv.unreadable`.
fn upgrade_header(path: &Path, columns: &[&str]) -> Result<(), RecordsError> {
    let Ok(text) = std::fs::read(path) else {
        return Ok(()); // absent (or unreadable: the appender reports it)
    };
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(text.as_slice());
    let header = match reader.headers() {
        Ok(header) if header.is_empty() || header.iter().eq(columns.iter().copied()) => {
            return Ok(())
        }
        Ok(header) => header.clone(),
        Err(_) => csv::StringRecord::new(),
    };
    // A file that does not read (a torn last line, say) must not stop a resume: it is kept
    // aside, whole, and the curves start again in a new file.
    let Ok(rows) = reader.records().collect::<Result<Vec<_>, _>>() else {
        let aside = path.with_extension("csv.unreadable");
        return std::fs::rename(path, &aside).map_err(RecordsError::io(path));
    };
    let old_index = |column: &str| header.iter().position(|c| c == column);
    let from_old: Vec<Option<usize>> = columns.iter().map(|c| old_index(c)).collect();
    let tmp = path.with_extension("csv.upgrade");
    let _ = std::fs::remove_file(&tmp);
    {
        let mut appender = Appender::open(&tmp)?;
        appender.cells(columns)?;
        for row in &rows {
            let cells: Vec<&str> = from_old
                .iter()
                .map(|at| at.and_then(|i| row.get(i)).unwrap_or(""))
                .collect();
            appender.cells(&cells)?;
        }
        appender.flush()?;
    }
    std::fs::rename(&tmp, path).map_err(RecordsError::io(path))
}

/// Reads a `metrics.csv`.
pub fn read_metrics(path: &Path) -> Result<Vec<MetricsRow>, RecordsError> {
    read_rows(path)
}

/// Writes `rows` as a whole `metrics.csv` at `path`, numbers as they are: for tests and tools
/// that make one of their own (the learner's has the columns and precisions of
/// `rally_bus::metrics::METRICS`).
pub fn write_metrics(path: &Path, rows: &[MetricsRow]) -> Result<(), RecordsError> {
    let _ = std::fs::remove_file(path);
    let mut appender = Appender::open(path)?;
    for row in rows {
        appender.append(row)?;
    }
    appender.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    const COLUMNS: [&str; 3] = ["uptime_s", "env_steps", "entropy_rel"];

    fn cells(values: [&str; 3]) -> Vec<String> {
        values.map(String::from).into()
    }

    #[test]
    fn the_header_is_written_once_and_a_reopen_appends() {
        let dir = tempfile::tempdir().unwrap();
        for _ in 0..2 {
            let mut csv = MetricsCsv::open(dir.path(), &COLUMNS).unwrap();
            csv.append(&cells(["2.0", "15", ""])).unwrap();
        }
        let path = dir.path().join("metrics.csv");
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text, "uptime_s,env_steps,entropy_rel\n2.0,15,\n2.0,15,\n");
        let mut csv = MetricsCsv::open(dir.path(), &COLUMNS).unwrap();
        let msg = csv.append(&cells(["1", "2", "3"])[..2]).unwrap_err();
        assert!(msg.to_string().contains("2 cells for 3 columns"), "{msg}");
    }

    #[test]
    fn rows_written_by_tools_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("metrics.csv");
        let mut row = MetricsRow {
            env_steps: 360,
            mean_distance_m: 35.5,
            ..Default::default()
        };
        row.set_rolling(Rolling {
            runs: 2,
            ..Default::default()
        });
        write_metrics(&path, &[MetricsRow::default(), row.clone()]).unwrap();
        let back = read_metrics(&path).unwrap();
        assert_eq!(back, [MetricsRow::default(), row]);
        assert_eq!(back[1].rolling().map(|r| r.runs), Some(2));
    }

    #[test]
    fn old_metrics_without_today_s_columns_still_read_and_are_upgraded_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("metrics.csv");
        std::fs::write(
            &p,
            "uptime_s,version,env_steps,updates_per_s,env_steps_per_s,bytes_per_update,mean_staleness,actors_alive,dropped_total,runs_total,mean_distance_m,mean_speed_kmh,hits_per_km,mean_reward\n\
             1.0,3,120,2.0,100.0,1000,0.5,1,0,0,0.0,0.0,0.000,0.000\n\
             2.0,6,240,2.0,100.0,1000,0.5,1,0,2,35.5,20.25,1.500,0.100\n",
        )
        .unwrap();
        let rows = read_metrics(&p).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[1].env_steps, 240);
        assert_eq!(rows[1].mean_distance_m, 35.5);
        assert!(rows[1].rolling().is_none() && rows[1].exploration.is_none());

        // Appending to it first rewrites it with today's header, its cells kept by name.
        let mut csv = MetricsCsv::open(dir.path(), &COLUMNS).unwrap();
        csv.append(&cells(["3.0", "360", "0.75"])).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert_eq!(
            text,
            "uptime_s,env_steps,entropy_rel\n1.0,120,\n2.0,240,\n3.0,360,0.75\n"
        );

        // An old header over a torn row: kept aside whole, and a new file begun.
        std::fs::write(&p, "uptime_s,env_steps\n1.0\n").unwrap();
        MetricsCsv::open(dir.path(), &COLUMNS).unwrap();
        let aside = dir.path().join("metrics.csv.unreadable");
        assert_eq!(
            std::fs::read_to_string(aside).unwrap(),
            "uptime_s,env_steps\n1.0\n"
        );
        assert_eq!(
            std::fs::read_to_string(&p).unwrap(),
            "uptime_s,env_steps,entropy_rel\n"
        );

        std::fs::write(&p, "uptime_s,env_steps\n1.0\n").unwrap();
        let msg = read_metrics(&p).unwrap_err().to_string();
        assert!(msg.contains("line 2") && msg.contains("1 fields"), "{msg}");
    }
}

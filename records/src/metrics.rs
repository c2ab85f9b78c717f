//! `metrics.csv`: one row per learner status (about one a second): throughput, the driving
//! figures of the last finished runs, the rolling figures and the stage exploration.

use crate::fixed;
use crate::learning::LearningFigures;
use crate::table::{read_rows, Appender};
use crate::RecordsError;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Mean and standard deviation over the runs of the last env steps (each run counts once).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Rolling {
    pub runs: u64,
    pub speed_mean_kmh: f64,
    pub speed_std_kmh: f64,
    pub distance_mean_m: f64,
    pub distance_std_m: f64,
}

/// One row of `metrics.csv`. Reading, only the driving columns are required: columns added
/// after a run was written are absent there (0, or `None` for the rolling figures).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MetricsRow {
    #[serde(serialize_with = "fixed::d1")]
    pub uptime_s: f64,
    #[serde(default)]
    pub version: u64,
    pub env_steps: u64,
    #[serde(default, serialize_with = "fixed::d2")]
    pub updates_per_s: f64,
    #[serde(default, serialize_with = "fixed::d1")]
    pub env_steps_per_s: f64,
    #[serde(default, serialize_with = "fixed::d0")]
    pub bytes_per_update: f64,
    #[serde(default, serialize_with = "fixed::d2")]
    pub mean_staleness: f64,
    #[serde(default)]
    pub actors_alive: u64,
    #[serde(default)]
    pub dropped_total: u64,
    /// Training runs finished so far; the `mean_*` figures mean nothing while it is 0.
    pub runs_total: u64,
    /// [`crate::DrivingFigures`] of the last finished training runs (the learner's window).
    #[serde(serialize_with = "fixed::d1")]
    pub mean_distance_m: f64,
    #[serde(serialize_with = "fixed::d2")]
    pub mean_speed_kmh: f64,
    #[serde(serialize_with = "fixed::d3")]
    pub hits_per_km: f64,
    #[serde(serialize_with = "fixed::d3")]
    pub mean_reward: f64,
    #[serde(default)]
    pub gradients_received: u64,
    #[serde(default)]
    pub updates_applied: u64,
    #[serde(default)]
    pub rolling_runs: Option<u64>,
    #[serde(default, serialize_with = "fixed::opt_d2")]
    pub rolling_speed_mean_kmh: Option<f64>,
    #[serde(default, serialize_with = "fixed::opt_d2")]
    pub rolling_speed_std_kmh: Option<f64>,
    #[serde(default, serialize_with = "fixed::opt_d1")]
    pub rolling_distance_mean_m: Option<f64>,
    #[serde(default, serialize_with = "fixed::opt_d1")]
    pub rolling_distance_std_m: Option<f64>,
    /// Share 0..1 of the stage driven so far (the mean over stages when there are several).
    #[serde(default, serialize_with = "fixed::opt_d4")]
    pub exploration: Option<f64>,
    // The learning diagnostics of the interval ([`crate::LearningFigures`], whose module
    // comment has the formulas); empty when no gradient with learning stats was applied.
    #[serde(default, serialize_with = "fixed::opt_sig4")]
    pub policy_loss: Option<f64>,
    #[serde(default, serialize_with = "fixed::opt_sig4")]
    pub value_loss: Option<f64>,
    #[serde(default, serialize_with = "fixed::opt_sig4")]
    pub entropy: Option<f64>,
    #[serde(default, serialize_with = "fixed::opt_d4")]
    pub entropy_rel: Option<f64>,
    #[serde(default, serialize_with = "fixed::opt_sig4")]
    pub grad_norm_mean: Option<f64>,
    #[serde(default, serialize_with = "fixed::opt_sig4")]
    pub grad_norm_max: Option<f64>,
    #[serde(default, serialize_with = "fixed::opt_d4")]
    pub clipped_share: Option<f64>,
    #[serde(default, serialize_with = "fixed::opt_sig4")]
    pub return_mean: Option<f64>,
    #[serde(default, serialize_with = "fixed::opt_sig4")]
    pub value_mean: Option<f64>,
    #[serde(default, serialize_with = "fixed::opt_sig4")]
    pub advantage_mean: Option<f64>,
    #[serde(default, serialize_with = "fixed::opt_sig4")]
    pub advantage_std: Option<f64>,
    #[serde(default, serialize_with = "fixed::opt_d4")]
    pub explained_variance: Option<f64>,
    /// The learning rate in force at the end of the interval.
    #[serde(default, serialize_with = "fixed::opt_sig4")]
    pub learning_rate: Option<f64>,
    /// The largest staleness of the interval's applied gradients (`mean_staleness` is the mean).
    #[serde(default)]
    pub max_staleness: Option<u64>,
    // The shared features' health (after `max_staleness`: older files end there).
    #[serde(default, serialize_with = "fixed::opt_d4")]
    pub features_zero_share: Option<f64>,
    #[serde(default, serialize_with = "fixed::opt_d4")]
    pub lstm_saturated_share: Option<f64>,
    // How far the interval's updates moved the network (the learner's RMSProp step, L2 over
    // every parameter, before any cap): mean, max, and the share the cap shortened.
    #[serde(default, serialize_with = "fixed::opt_sig4")]
    pub update_norm_mean: Option<f64>,
    #[serde(default, serialize_with = "fixed::opt_sig4")]
    pub update_norm_max: Option<f64>,
    #[serde(default, serialize_with = "fixed::opt_d4")]
    pub update_capped_share: Option<f64>,
    // The shared features' scale (mean |x| of the encoder's and the LSTM's outputs).
    #[serde(default, serialize_with = "fixed::opt_sig4")]
    pub features_abs_mean: Option<f64>,
    #[serde(default, serialize_with = "fixed::opt_d4")]
    pub hidden_abs_mean: Option<f64>,
    // The same figures on the workers' fixed probes, and the policy's KL between a worker's
    // consecutive measurements of its probe (empty in an interval without one).
    #[serde(default, serialize_with = "fixed::opt_d4")]
    pub probe_entropy_rel: Option<f64>,
    #[serde(default, serialize_with = "fixed::opt_sig4")]
    pub probe_value_mean: Option<f64>,
    #[serde(default, serialize_with = "fixed::opt_d4")]
    pub probe_hidden_abs_mean: Option<f64>,
    #[serde(default, serialize_with = "fixed::opt_sig4")]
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
/// flushed at once so a crash loses nothing written.
pub struct MetricsCsv(Appender);

impl MetricsCsv {
    /// Opens for appending; a file written before columns were added (a run resumed by a newer
    /// binary) is first rewritten with today's header, its old rows kept and the new columns
    /// empty, so the file stays one table.
    pub fn open(run_dir: &Path) -> Result<MetricsCsv, RecordsError> {
        let path = run_dir.join(crate::files::METRICS);
        upgrade_header(&path)?;
        Appender::open(&path).map(MetricsCsv)
    }

    pub fn append(&mut self, row: &MetricsRow) -> Result<(), RecordsError> {
        self.0.append(row)?;
        self.0.flush()
    }
}

/// The header line `metrics.csv` is written with.
fn header() -> String {
    let mut writer = csv::Writer::from_writer(Vec::new());
    // Serialising a row writes the header first; a default row always serialises.
    let _ = writer.serialize(MetricsRow::default());
    let bytes = writer.into_inner().unwrap_or_default();
    String::from_utf8_lossy(&bytes)
        .lines()
        .next()
        .unwrap_or_default()
        .to_string()
}

/// Rewrites `path` with today's header when its own differs (through a temporary file and a
/// rename: a crash leaves the old file or the new one, never half of one); one that differs
/// and does not read is renamed `metrics.csv.unreadable`.
fn upgrade_header(path: &Path) -> Result<(), RecordsError> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(()); // absent (or unreadable: the appender reports it)
    };
    let first = text.lines().next().unwrap_or_default().trim();
    if first.is_empty() || first == header() {
        return Ok(());
    }
    // A file that does not read (a torn last line, say) must not stop a resume: it is kept
    // aside, whole, and the curves start again in a new file.
    let Ok(rows) = read_metrics(path) else {
        let aside = path.with_extension("csv.unreadable");
        return std::fs::rename(path, &aside).map_err(RecordsError::io(path));
    };
    let tmp = path.with_extension("csv.upgrade");
    let _ = std::fs::remove_file(&tmp);
    {
        let mut appender = Appender::open(&tmp)?;
        for row in &rows {
            appender.append(row)?;
        }
        appender.flush()?;
    }
    std::fs::rename(&tmp, path).map_err(RecordsError::io(path))
}

/// Reads a `metrics.csv`.
pub fn read_metrics(path: &Path) -> Result<Vec<MetricsRow>, RecordsError> {
    read_rows(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The header `metrics.csv` has always had.
    const HEADER: &str = "uptime_s,version,env_steps,updates_per_s,env_steps_per_s,\
bytes_per_update,mean_staleness,actors_alive,dropped_total,runs_total,mean_distance_m,\
mean_speed_kmh,hits_per_km,mean_reward,gradients_received,updates_applied,rolling_runs,\
rolling_speed_mean_kmh,rolling_speed_std_kmh,rolling_distance_mean_m,rolling_distance_std_m,\
exploration,policy_loss,value_loss,entropy,entropy_rel,grad_norm_mean,grad_norm_max,\
clipped_share,return_mean,value_mean,advantage_mean,advantage_std,explained_variance,\
learning_rate,max_staleness,features_zero_share,lstm_saturated_share,update_norm_mean,\
update_norm_max,update_capped_share,features_abs_mean,hidden_abs_mean,probe_entropy_rel,\
probe_value_mean,probe_hidden_abs_mean,probe_kl_mean";

    #[test]
    fn rows_follow_the_header_and_a_reopen_appends() {
        let dir = tempfile::tempdir().unwrap();
        let mut row = MetricsRow {
            uptime_s: 2.0,
            version: 3,
            env_steps: 15,
            runs_total: 1,
            mean_speed_kmh: 12.346,
            exploration: Some(0.5),
            ..Default::default()
        };
        row.set_rolling(Rolling {
            runs: 2,
            ..Default::default()
        });
        (row.policy_loss, row.value_loss, row.entropy) =
            (Some(-0.0123456), Some(1234.4), Some(0.0));
        row.entropy_rel = Some(0.5);
        row.learning_rate = Some(7e-4);
        for _ in 0..2 {
            MetricsCsv::open(dir.path()).unwrap().append(&row).unwrap();
        }
        let path = dir.path().join("metrics.csv");
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 3, "{text}");
        assert_eq!(lines[0], HEADER);
        assert_eq!(
            lines[1],
            "2.0,3,15,0.00,0.0,0,0.00,0,0,1,0.0,12.35,0.000,0.000,0,0,2,0.00,0.00,0.0,0.0,0.5000,\
-0.01235,1234,0,0.5000,,,,,,,,,7.000e-4,,,,,,,,,,,,"
        );
        assert_eq!(header(), HEADER);
        let back = read_metrics(&path).unwrap();
        assert_eq!(back[1].rolling().map(|r| r.runs), Some(2));
        assert_eq!(back[0].exploration, Some(0.5));
    }

    #[test]
    fn old_metrics_without_rolling_columns_still_read() {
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

        // Appending to it first rewrites it with today's header, its rows kept.
        let mut csv = MetricsCsv::open(dir.path()).unwrap();
        csv.append(&MetricsRow {
            env_steps: 360,
            entropy_rel: Some(0.75),
            ..Default::default()
        })
        .unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(text.starts_with(&format!("{HEADER}\n")), "{text}");
        let rows = read_metrics(&p).unwrap();
        assert_eq!(
            rows.iter().map(|r| r.env_steps).collect::<Vec<_>>(),
            [120, 240, 360]
        );
        assert_eq!(
            (rows[1].mean_distance_m, rows[2].entropy_rel),
            (35.5, Some(0.75))
        );

        // An old header over a torn row: kept aside whole, and a new file begun.
        std::fs::write(&p, "uptime_s,env_steps\n1.0\n").unwrap();
        MetricsCsv::open(dir.path()).unwrap();
        let aside = dir.path().join("metrics.csv.unreadable");
        assert_eq!(
            std::fs::read_to_string(aside).unwrap(),
            "uptime_s,env_steps\n1.0\n"
        );
        assert!(!p.exists() || std::fs::read_to_string(&p).unwrap().is_empty());

        std::fs::write(&p, "uptime_s,env_steps\n1.0\n").unwrap();
        let msg = read_metrics(&p).unwrap_err().to_string();
        assert!(msg.contains("line 2") && msg.contains("1 fields"), "{msg}");
    }
}

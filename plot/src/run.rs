//! Reading a run folder's `metrics.csv` and `runs.csv` (written by the learner) by header name,
//! with errors naming the file, line and column. Columns added after a run was written are
//! optional here, so older runs still plot.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::PlotError;

/// A CSV file split into named columns; values hold no commas (the learner writes none).
struct Table {
    path: PathBuf,
    columns: HashMap<String, usize>,
    /// (line number from 1, fields).
    rows: Vec<(usize, Vec<String>)>,
}

impl Table {
    fn read(path: &Path) -> Result<Table, PlotError> {
        let text = std::fs::read_to_string(path).map_err(|source| PlotError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut lines = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty());
        let Some((_, header)) = lines.next() else {
            return Err(PlotError::Csv {
                path: path.to_path_buf(),
                line: 1,
                message: "empty file, no header".into(),
            });
        };
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        let columns = names
            .iter()
            .enumerate()
            .map(|(i, n)| (n.to_string(), i))
            .collect();
        let mut rows = Vec::new();
        for (i, line) in lines {
            let fields: Vec<String> = line.split(',').map(|f| f.trim().to_string()).collect();
            if fields.len() != names.len() {
                return Err(PlotError::Csv {
                    path: path.to_path_buf(),
                    line: i + 1,
                    message: format!(
                        "{} fields, the header has {} columns",
                        fields.len(),
                        names.len()
                    ),
                });
            }
            rows.push((i + 1, fields));
        }
        Ok(Table {
            path: path.to_path_buf(),
            columns,
            rows,
        })
    }

    fn required(&self, column: &str) -> Result<usize, PlotError> {
        self.columns
            .get(column)
            .copied()
            .ok_or_else(|| PlotError::MissingColumn {
                path: self.path.clone(),
                column: column.to_string(),
            })
    }

    fn optional(&self, column: &str) -> Option<usize> {
        self.columns.get(column).copied()
    }

    fn parse<T: std::str::FromStr>(
        &self,
        line: usize,
        fields: &[String],
        index: usize,
        column: &str,
    ) -> Result<T, PlotError> {
        let value = &fields[index];
        value.parse().map_err(|_| PlotError::Csv {
            path: self.path.clone(),
            line,
            message: format!(
                "column {column}: {value:?} is not a valid {}",
                type_name::<T>()
            ),
        })
    }
}

fn type_name<T>() -> &'static str {
    let full = std::any::type_name::<T>();
    if full.starts_with('f') {
        "number"
    } else if full.starts_with('u') {
        "non-negative integer"
    } else {
        full
    }
}

/// The rolling figures of `metrics.csv`: the runs of the last 1000 env steps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rolling {
    pub runs: f64,
    pub speed_mean_kmh: f64,
    pub speed_std_kmh: f64,
    pub distance_mean_m: f64,
    pub distance_std_m: f64,
}

/// One row of `metrics.csv` (one per second of training).
#[derive(Clone, Debug, PartialEq)]
pub struct MetricsRow {
    pub uptime_s: f64,
    pub env_steps: f64,
    /// Training runs finished so far; the `mean_*` figures mean nothing while it is 0.
    pub runs_total: f64,
    /// Means over the last 50 finished training runs.
    pub mean_distance_m: f64,
    pub mean_speed_kmh: f64,
    pub hits_per_km: f64,
    pub mean_reward: f64,
    /// Absent in runs written before these columns existed.
    pub rolling: Option<Rolling>,
    /// Share 0..1 of the stage driven so far; absent in older runs.
    pub exploration: Option<f64>,
}

/// Reads `metrics.csv`.
pub fn read_metrics(path: &Path) -> Result<Vec<MetricsRow>, PlotError> {
    let t = Table::read(path)?;
    let col = |name: &'static str| t.required(name).map(|i| (i, name));
    let uptime = col("uptime_s")?;
    let steps = col("env_steps")?;
    let runs = col("runs_total")?;
    let distance = col("mean_distance_m")?;
    let speed = col("mean_speed_kmh")?;
    let hits = col("hits_per_km")?;
    let reward = col("mean_reward")?;
    let rolling_names = [
        "rolling_runs",
        "rolling_speed_mean_kmh",
        "rolling_speed_std_kmh",
        "rolling_distance_mean_m",
        "rolling_distance_std_m",
    ];
    let rolling_cols: Option<Vec<usize>> = rolling_names.iter().map(|n| t.optional(n)).collect();
    let exploration = t.optional("exploration");
    let mut out = Vec::with_capacity(t.rows.len());
    for (line, f) in &t.rows {
        let num = |(i, name): (usize, &str)| t.parse::<f64>(*line, f, i, name);
        let rolling = match &rolling_cols {
            None => None,
            Some(cols) => {
                let v = cols
                    .iter()
                    .zip(rolling_names)
                    .map(|(&i, n)| num((i, n)))
                    .collect::<Result<Vec<f64>, _>>()?;
                Some(Rolling {
                    runs: v[0],
                    speed_mean_kmh: v[1],
                    speed_std_kmh: v[2],
                    distance_mean_m: v[3],
                    distance_std_m: v[4],
                })
            }
        };
        out.push(MetricsRow {
            uptime_s: num(uptime)?,
            env_steps: num(steps)?,
            runs_total: num(runs)?,
            mean_distance_m: num(distance)?,
            mean_speed_kmh: num(speed)?,
            hits_per_km: num(hits)?,
            mean_reward: num(reward)?,
            rolling,
            exploration: exploration.map(|i| num((i, "exploration"))).transpose()?,
        });
    }
    Ok(out)
}

/// One finished training run, a row of `runs.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct RunRow {
    /// Line in the file (from 1, the header), for messages.
    pub line: usize,
    pub env_steps: u64,
    pub stage: String,
    pub stage_length_m: f64,
    /// Distances along the stage's centre line where the run started and ended.
    pub start_m: f64,
    pub end_m: f64,
    pub distance_m: f64,
    pub avg_speed_kmh: f64,
    pub hits: u32,
    /// finished, stuck, wrong_way, off_road or time_limit.
    pub end_reason: String,
    pub end_x_m: f64,
    pub end_y_m: f64,
}

/// The end reasons that count as a crash (the car ended the run, not the finish or a clock).
pub const CRASH_REASONS: [&str; 3] = ["stuck", "wrong_way", "off_road"];

impl RunRow {
    pub fn crashed(&self) -> bool {
        CRASH_REASONS.contains(&self.end_reason.as_str())
    }
}

/// Reads `runs.csv`.
pub fn read_runs(path: &Path) -> Result<Vec<RunRow>, PlotError> {
    let t = Table::read(path)?;
    let col = |name: &'static str| t.required(name).map(|i| (i, name));
    let steps = col("env_steps")?;
    let stage = col("stage")?;
    let length = col("stage_length_m")?;
    let start = col("start_m")?;
    let end = col("end_m")?;
    let distance = col("distance_m")?;
    let speed = col("avg_speed_kmh")?;
    let hits = col("hits")?;
    let reason = col("end_reason")?;
    let x = col("end_x_m")?;
    let y = col("end_y_m")?;
    let mut out = Vec::with_capacity(t.rows.len());
    for (line, f) in &t.rows {
        let num = |(i, name): (usize, &str)| t.parse::<f64>(*line, f, i, name);
        out.push(RunRow {
            line: *line,
            env_steps: t.parse(*line, f, steps.0, steps.1)?,
            stage: f[stage.0].clone(),
            stage_length_m: num(length)?,
            start_m: num(start)?,
            end_m: num(end)?,
            distance_m: num(distance)?,
            avg_speed_kmh: num(speed)?,
            hits: t.parse(*line, f, hits.0, hits.1)?,
            end_reason: f[reason.0].clone(),
            end_x_m: num(x)?,
            end_y_m: num(y)?,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn old_metrics_without_rolling_columns_still_read() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(
            dir.path(),
            "metrics.csv",
            "uptime_s,version,env_steps,updates_per_s,env_steps_per_s,bytes_per_update,mean_staleness,actors_alive,dropped_total,runs_total,mean_distance_m,mean_speed_kmh,hits_per_km,mean_reward\n\
             1.0,3,120,2.0,100.0,1000,0.5,1,0,0,0.0,0.0,0.000,0.000\n\
             2.0,6,240,2.0,100.0,1000,0.5,1,0,2,35.5,20.25,1.500,0.100\n",
        );
        let rows = read_metrics(&p).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[1].env_steps, 240.0);
        assert_eq!(rows[1].mean_distance_m, 35.5);
        assert!(rows[1].rolling.is_none() && rows[1].exploration.is_none());
    }

    #[test]
    fn errors_name_the_file_line_and_column() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(
            dir.path(),
            "runs.csv",
            "env_steps,stage,stage_length_m,start_m,end_m,distance_m,avg_speed_kmh,hits,end_reason,end_x_m,end_y_m\n\
             10,coast,100.0,0,5,5,10,0,stuck,1,2\n\
             20,coast,100.0,0,oops,5,10,0,stuck,1,2\n",
        );
        let msg = read_runs(&p).unwrap_err().to_string();
        assert!(msg.contains("runs.csv") && msg.contains("line 3"), "{msg}");
        assert!(msg.contains("end_m") && msg.contains("oops"), "{msg}");

        let p = write(dir.path(), "short.csv", "env_steps,stage\n1,coast\n");
        let msg = read_runs(&p).unwrap_err().to_string();
        assert!(
            msg.contains("short.csv") && msg.contains("stage_length_m"),
            "{msg}"
        );

        let p = write(dir.path(), "ragged.csv", "uptime_s,env_steps\n1.0\n");
        let msg = read_metrics(&p).unwrap_err().to_string();
        assert!(msg.contains("line 2") && msg.contains("1 fields"), "{msg}");

        let msg = read_metrics(&dir.path().join("absent.csv"))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("absent.csv"), "{msg}");
    }
}

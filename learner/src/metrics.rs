//! The run folder's learning curves: `metrics.csv` and the TensorBoard scalars, one row and
//! one event per status, both made from the table of figures [`rally_bus::metrics::METRICS`];
//! `stages.csv` (one [`rally_records::StageRow`] per stage per status); and the series whose
//! names are data (by stage, by worker), which the table does not list.

use crate::runs::{to_io, TrainingRuns};
use crate::tensorboard::EventWriter;
use rally_bus::metrics::{csv_cells, csv_header, tensorboard_scalars, Snapshot, METRICS};
use rally_bus::Status;
use rally_records::{MetricsCsv, StageRow, StagesCsv};
use std::collections::BTreeMap;
use std::path::Path;

/// Appends each status to `metrics.csv`, `stages.csv` and a TensorBoard event file under
/// `tensorboard/`.
pub struct MetricsWriter {
    csv: MetricsCsv,
    stages: StagesCsv,
    events: EventWriter,
}

impl MetricsWriter {
    /// Opens (appending: a resumed run continues its curves) the files in `run_dir`.
    pub fn open(run_dir: &Path) -> std::io::Result<MetricsWriter> {
        std::fs::create_dir_all(run_dir)?;
        let csv = MetricsCsv::open(run_dir, &csv_header(METRICS)).map_err(to_io)?;
        let stages = StagesCsv::open(run_dir).map_err(to_io)?;
        let events = EventWriter::create(&run_dir.join("tensorboard"))?;
        Ok(MetricsWriter {
            csv,
            stages,
            events,
        })
    }

    /// One row and one event per status; `runs` adds the rolling figures and exploration,
    /// `stalenesses` (of each gradient applied in the interval) TensorBoard's histogram.
    pub fn write(
        &mut self,
        status: &Status,
        runs: &TrainingRuns,
        stalenesses: &[u64],
    ) -> std::io::Result<()> {
        let exploration = runs.exploration();
        let snapshot = Snapshot {
            status,
            rolling: Some(runs.rolling()),
            // Several stages: their mean (each is in TensorBoard on its own). None without a
            // stage of known length (a foreign game's stages have no geometry).
            exploration: (!exploration.is_empty())
                .then(|| exploration.values().sum::<f64>() / exploration.len() as f64),
        };
        self.csv
            .append(&csv_cells(METRICS, &snapshot))
            .map_err(to_io)?;
        let exploration_by_group = runs.exploration_by_group();
        let stage_rows = stage_rows(status, runs, &exploration_by_group);
        self.stages.append(&stage_rows).map_err(to_io)?;
        let named = named_series(status, &exploration_by_group, &stage_rows);
        let mut scalars = tensorboard_scalars(METRICS, &snapshot);
        scalars.extend(named.iter().map(|(name, v)| (name.as_str(), *v)));
        self.events.scalars(status.env_steps, &scalars)?;
        self.events
            .histogram(status.env_steps, "learner/staleness", stalenesses)
    }
}

/// The TensorBoard series whose names are data: exploration by stage family, the workers'
/// figures and the stages' figures where there are several to tell apart.
fn named_series(
    status: &Status,
    exploration_by_group: &BTreeMap<String, f64>,
    stage_rows: &[StageRow],
) -> Vec<(String, f64)> {
    // By family: a generated pool is one series, not hundreds.
    let mut named: Vec<(String, f64)> = exploration_by_group
        .iter()
        .map(|(stage, share)| (format!("exploration/{stage}"), *share))
        .collect();
    if status.learning_by_worker.len() > 1 {
        for (worker, w) in &status.learning_by_worker {
            named.push((format!("workers/{worker}/staleness"), w.mean_staleness));
            if let Some(rel) = w.entropy_rel {
                named.push((format!("workers/{worker}/entropy_rel"), rel));
            }
        }
    }
    if stage_rows.len() > 1 {
        for row in stage_rows {
            let stage = &row.stage;
            named.extend([
                (
                    format!("stages/{stage}/mean_distance_m"),
                    row.mean_distance_m,
                ),
                (format!("stages/{stage}/mean_speed_kmh"), row.mean_speed_kmh),
                (format!("stages/{stage}/hits_per_km"), row.hits_per_km),
            ]);
            if row.rolling_runs > 0 {
                named.push((
                    format!("stages/{stage}/rolling_distance_m"),
                    row.rolling_distance_mean_m,
                ));
            }
        }
    }
    named
}

/// One row per stage (family) that has finished runs.
fn stage_rows(
    status: &Status,
    runs: &TrainingRuns,
    exploration: &BTreeMap<String, f64>,
) -> Vec<StageRow> {
    let rolling = runs.rolling_by_group();
    status
        .by_stage
        .iter()
        .map(|(stage, recent)| StageRow {
            uptime_s: status.uptime_s,
            version: status.version,
            env_steps: status.env_steps,
            ..StageRow::new(
                stage,
                recent,
                rolling.get(stage).copied().unwrap_or_default(),
                exploration.get(stage).copied(),
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_follow_the_status_and_a_reopen_appends() {
        let dir = tempfile::tempdir().unwrap();
        let status = Status {
            version: 3,
            env_steps: 15,
            ..Default::default()
        };
        let runs = TrainingRuns::open(dir.path()).unwrap();
        for _ in 0..2 {
            MetricsWriter::open(dir.path())
                .unwrap()
                .write(&status, &runs, &[1, 2])
                .unwrap();
        }
        let rows = rally_records::metrics::read_metrics(&dir.path().join("metrics.csv")).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!((rows[1].version, rows[1].env_steps), (3, 15));
        assert_eq!(rows[1].rolling().map(|r| r.runs), Some(0));
        assert!(dir.path().join("tensorboard").is_dir());
    }
}

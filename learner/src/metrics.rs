//! The run folder's learning curves: `metrics.csv` (one [`rally_records::MetricsRow`] per status),
//! `stages.csv` (one [`rally_records::StageRow`] per stage per status) and TensorBoard events.

use crate::runs::{to_io, TrainingRuns};
use crate::tensorboard::EventWriter;
use rally_bus::Status;
use rally_records::{MetricsCsv, MetricsRow, StageRow, StagesCsv};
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
        let csv = MetricsCsv::open(run_dir).map_err(to_io)?;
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
        let r = &status.recent;
        let rolling = runs.rolling();
        let exploration = runs.exploration();
        // Several stages: their mean (each is in TensorBoard on its own). None without a stage
        // of known length (a foreign game's stages have no geometry): the column stays empty.
        let mean_exploration = (!exploration.is_empty())
            .then(|| exploration.values().sum::<f64>() / exploration.len() as f64);
        let mut row = MetricsRow {
            uptime_s: status.uptime_s,
            version: status.version,
            env_steps: status.env_steps,
            updates_per_s: status.updates_per_s,
            env_steps_per_s: status.env_steps_per_s,
            bytes_per_update: status.bytes_per_update,
            mean_staleness: status.mean_staleness,
            actors_alive: status.actors_alive.len() as u64,
            dropped_total: status.dropped_total(),
            runs_total: r.runs_total,
            mean_distance_m: r.mean_distance_m,
            mean_speed_kmh: r.mean_speed_kmh,
            hits_per_km: r.hits_per_km,
            mean_reward: r.mean_reward,
            gradients_received: status.gradients_received,
            updates_applied: status.updates_applied,
            exploration: mean_exploration,
            learning_rate: Some(status.learning_rate),
            max_staleness: Some(status.max_staleness),
            ..Default::default()
        };
        if status.updates_per_s > 0.0 {
            row.update_norm_mean = Some(status.update_norm_mean);
            row.update_norm_max = Some(status.update_norm_max);
            row.update_capped_share = Some(status.update_capped_share);
        }
        row.set_rolling(rolling);
        if let Some(learning) = &status.learning {
            row.set_learning(learning);
        }
        self.csv.append(&row).map_err(to_io)?;
        let exploration_by_group = runs.exploration_by_group();
        let stage_rows = stage_rows(status, runs, &exploration_by_group);
        self.stages.append(&stage_rows).map_err(to_io)?;
        let mut scalars: Vec<(&str, f64)> = vec![
            ("learner/updates_per_s", status.updates_per_s),
            ("learner/env_steps_per_s", status.env_steps_per_s),
            ("learner/mean_staleness", status.mean_staleness),
            ("learner/bytes_per_update", status.bytes_per_update),
            ("learner/dropped_total", status.dropped_total() as f64),
        ];
        if r.runs > 0 {
            scalars.extend([
                ("driving/mean_distance_m", r.mean_distance_m),
                ("driving/mean_speed_kmh", r.mean_speed_kmh),
                ("driving/hits_per_km", r.hits_per_km),
                ("driving/mean_reward", r.mean_reward),
            ]);
        }
        if rolling.runs > 0 {
            scalars.extend([
                ("rolling/speed_mean_kmh", rolling.speed_mean_kmh),
                ("rolling/speed_std_kmh", rolling.speed_std_kmh),
                ("rolling/distance_mean_m", rolling.distance_mean_m),
                ("rolling/distance_std_m", rolling.distance_std_m),
            ]);
        }
        scalars.extend([
            ("learner/max_staleness", status.max_staleness as f64),
            ("charts/learning_rate", status.learning_rate),
        ]);
        if status.updates_per_s > 0.0 {
            scalars.extend([
                ("optimizer/update_norm_mean", status.update_norm_mean),
                ("optimizer/update_norm_max", status.update_norm_max),
                ("optimizer/update_capped_share", status.update_capped_share),
            ]);
        }
        if let Some(l) = &status.learning {
            scalars.extend([
                ("losses/policy_loss", l.policy_loss),
                ("losses/value_loss", l.value_loss),
                ("losses/entropy", l.entropy),
                ("losses/grad_norm_mean", l.grad_norm_mean),
                ("losses/grad_norm_max", l.grad_norm_max),
                ("losses/clipped_share", l.clipped_share),
                ("values/return_mean", l.return_mean),
                ("values/value_mean", l.value_mean),
                ("values/advantage_mean", l.advantage_mean),
                ("values/advantage_std", l.advantage_std),
                ("features/zero_share", l.features_zero_share),
                ("features/lstm_saturated_share", l.lstm_saturated_share),
                ("features/encoder_abs_mean", l.features_abs_mean),
                ("features/lstm_abs_mean", l.hidden_abs_mean),
            ]);
            if let Some(rel) = l.entropy_rel {
                scalars.push(("losses/entropy_rel", rel));
            }
            if let Some(ev) = l.explained_variance {
                scalars.push(("values/explained_variance", ev));
            }
            for (tag, value) in [
                ("probe/entropy_rel", l.probe_entropy_rel),
                ("probe/value_mean", l.probe_value_mean),
                ("probe/lstm_abs_mean", l.probe_hidden_abs_mean),
                ("probe/kl_mean", l.probe_kl_mean),
            ] {
                if let Some(value) = value {
                    scalars.push((tag, value));
                }
            }
        }
        // By family: a generated pool is one series, not hundreds.
        let mut named: Vec<(String, f64)> = exploration_by_group
            .iter()
            .map(|(stage, share)| (format!("exploration/{stage}"), *share))
            .collect();
        // One series per worker only where there are several to tell apart.
        if status.learning_by_worker.len() > 1 {
            for (worker, w) in &status.learning_by_worker {
                named.push((format!("workers/{worker}/staleness"), w.mean_staleness));
                if let Some(rel) = w.entropy_rel {
                    named.push((format!("workers/{worker}/entropy_rel"), rel));
                }
            }
        }
        // One series per stage only where a run trains on several.
        if stage_rows.len() > 1 {
            for row in &stage_rows {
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
        scalars.extend(named.iter().map(|(name, v)| (name.as_str(), *v)));
        self.events.scalars(status.env_steps, &scalars)?;
        self.events
            .histogram(status.env_steps, "learner/staleness", stalenesses)
    }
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

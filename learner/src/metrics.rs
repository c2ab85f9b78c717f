//! The run folder's learning curves: `metrics.csv` (one row per status) and TensorBoard events.

use crate::runs::TrainingRuns;
use crate::tensorboard::EventWriter;
use rally_bus::Status;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::Path;

const HEADER: &str = "uptime_s,version,env_steps,updates_per_s,env_steps_per_s,bytes_per_update,\
mean_staleness,actors_alive,dropped_total,runs_total,mean_distance_m,mean_speed_kmh,hits_per_km,\
mean_reward,gradients_received,updates_applied,rolling_runs,rolling_speed_mean_kmh,\
rolling_speed_std_kmh,rolling_distance_mean_m,rolling_distance_std_m,exploration";

/// Appends each status to `metrics.csv` and to a TensorBoard event file under `tensorboard/`.
pub struct MetricsWriter {
    csv: BufWriter<File>,
    events: EventWriter,
}

impl MetricsWriter {
    /// Opens (appending: a resumed run continues its curves) the files in `run_dir`.
    pub fn open(run_dir: &Path) -> std::io::Result<MetricsWriter> {
        std::fs::create_dir_all(run_dir)?;
        let path = run_dir.join("metrics.csv");
        let is_new = std::fs::metadata(&path)
            .map(|m| m.len() == 0)
            .unwrap_or(true);
        let mut csv = BufWriter::new(OpenOptions::new().create(true).append(true).open(&path)?);
        if is_new {
            writeln!(csv, "{HEADER}")?;
            csv.flush()?;
        }
        let events = EventWriter::create(&run_dir.join("tensorboard"))?;
        Ok(MetricsWriter { csv, events })
    }

    /// One row and one event per status; `runs` adds the rolling figures and exploration.
    pub fn write(&mut self, status: &Status, runs: &TrainingRuns) -> std::io::Result<()> {
        let r = &status.recent;
        let rolling = runs.rolling();
        let exploration = runs.exploration();
        // Several stages: their mean (each is in TensorBoard on its own).
        let mean_exploration = if exploration.is_empty() {
            0.0
        } else {
            exploration.values().sum::<f64>() / exploration.len() as f64
        };
        writeln!(
            self.csv,
            "{:.1},{},{},{:.2},{:.1},{:.0},{:.2},{},{},{},{:.1},{:.2},{:.3},{:.3},{},{},{},{:.2},{:.2},{:.1},{:.1},{:.4}",
            status.uptime_s,
            status.version,
            status.env_steps,
            status.updates_per_s,
            status.env_steps_per_s,
            status.bytes_per_update,
            status.mean_staleness,
            status.actors_alive.len(),
            status.dropped_total(),
            r.runs_total,
            r.mean_distance_m,
            r.mean_speed_kmh,
            r.hits_per_km,
            r.mean_reward,
            status.gradients_received,
            status.updates_applied,
            rolling.runs,
            rolling.speed_mean_kmh,
            rolling.speed_std_kmh,
            rolling.distance_mean_m,
            rolling.distance_std_m,
            mean_exploration
        )?;
        self.csv.flush()?;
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
        let names: Vec<(String, f64)> = exploration
            .iter()
            .map(|(stage, share)| (format!("exploration/{stage}"), *share))
            .collect();
        scalars.extend(names.iter().map(|(name, v)| (name.as_str(), *v)));
        self.events.scalars(status.env_steps, &scalars)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_follow_the_header_and_a_reopen_appends() {
        let dir = tempfile::tempdir().unwrap();
        let status = Status {
            version: 3,
            env_steps: 15,
            ..Default::default()
        };
        let runs = TrainingRuns::open(dir.path()).unwrap();
        MetricsWriter::open(dir.path())
            .unwrap()
            .write(&status, &runs)
            .unwrap();
        MetricsWriter::open(dir.path())
            .unwrap()
            .write(&status, &runs)
            .unwrap();
        let csv = std::fs::read_to_string(dir.path().join("metrics.csv")).unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 3, "{csv}");
        assert_eq!(lines[0], HEADER);
        let columns = HEADER.split(',').count();
        assert_eq!(lines[1].split(',').count(), columns);
        assert!(lines[1].contains(",3,15,"), "{}", lines[1]);
    }
}

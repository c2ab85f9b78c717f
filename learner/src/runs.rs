//! Finished training runs as the actors report them: one row each in `runs.csv` (what `rally
//! plot` draws crash maps and exploration from), stage exploration, and rolling figures.

use rally_bus::RunStats;
use rally_eval::StageSegments;
use std::collections::{BTreeMap, VecDeque};
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::Path;

pub const RUNS_HEADER: &str = "uptime_s,version,env_steps,actor,worker,stage,stage_length_m,\
start_m,end_m,distance_m,avg_speed_kmh,hits,end_reason,end_x_m,end_y_m,steps,weights_version,\
total_reward";

/// The rolling figures cover the runs recorded over the last this many env steps of training.
pub const ROLLING_STEPS: u64 = 1000;

/// Mean and standard deviation of the runs recorded in the last [`ROLLING_STEPS`] env steps.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Rolling {
    pub runs: usize,
    pub speed_mean_kmh: f64,
    pub speed_std_kmh: f64,
    pub distance_mean_m: f64,
    pub distance_std_m: f64,
}

/// Writes runs.csv and keeps what the metrics need from the runs.
pub struct TrainingRuns {
    csv: BufWriter<File>,
    stages: BTreeMap<String, StageSegments>,
    /// Runs with the learner's env steps when they were recorded, oldest first.
    recent: VecDeque<(u64, RunStats)>,
}

impl TrainingRuns {
    /// Opens `runs.csv` in `run_dir`, appending (a resumed run continues it).
    pub fn open(run_dir: &Path) -> std::io::Result<TrainingRuns> {
        let path = run_dir.join("runs.csv");
        let is_new = std::fs::metadata(&path)
            .map(|m| m.len() == 0)
            .unwrap_or(true);
        let mut csv = BufWriter::new(OpenOptions::new().create(true).append(true).open(&path)?);
        if is_new {
            writeln!(csv, "{RUNS_HEADER}")?;
        }
        Ok(TrainingRuns {
            csv,
            stages: BTreeMap::new(),
            recent: VecDeque::new(),
        })
    }

    /// Records one run, finished when the learner was at `version` and `env_steps`.
    pub fn record(
        &mut self,
        run: &RunStats,
        uptime_s: f64,
        version: u64,
        env_steps: u64,
    ) -> std::io::Result<()> {
        // Names come from the network: keep commas and newlines out of the CSV.
        let clean = |s: &str| s.replace([',', '\n', '\r'], "_");
        writeln!(
            self.csv,
            "{uptime_s:.1},{version},{env_steps},{},{},{},{:.1},{:.2},{:.2},{:.2},{:.2},{},{},{:.2},{:.2},{},{},{:.4}",
            clean(&run.actor),
            run.worker,
            clean(&run.stage),
            run.stage_length_m,
            run.start_m,
            run.end_m,
            run.distance_m,
            run.avg_speed_kmh,
            run.hits,
            clean(&run.end_reason),
            run.end_x_m,
            run.end_y_m,
            run.steps,
            run.weights_version,
            run.total_reward
        )?;
        if run.stage_length_m.is_finite() && run.stage_length_m > 0.0 {
            self.stages
                .entry(run.stage.clone())
                .or_insert_with(|| StageSegments::new(run.stage_length_m))
                .add_span(run.start_m, run.end_m);
        }
        self.recent.push_back((env_steps, run.clone()));
        while self
            .recent
            .front()
            .is_some_and(|(at, _)| at + ROLLING_STEPS < env_steps)
        {
            self.recent.pop_front();
        }
        Ok(())
    }

    pub fn flush(&mut self) -> std::io::Result<()> {
        self.csv.flush()
    }

    /// The share of each stage driven so far in this learner process, 0 to 1.
    pub fn exploration(&self) -> BTreeMap<String, f64> {
        self.stages
            .iter()
            .map(|(stage, segments)| (stage.clone(), segments.exploration()))
            .collect()
    }

    pub fn rolling(&self) -> Rolling {
        let n = self.recent.len();
        if n == 0 {
            return Rolling::default();
        }
        let mean_std = |value: fn(&RunStats) -> f64| {
            let mean = self.recent.iter().map(|(_, r)| value(r)).sum::<f64>() / n as f64;
            let var = self
                .recent
                .iter()
                .map(|(_, r)| (value(r) - mean).powi(2))
                .sum::<f64>()
                / n as f64;
            (mean, var.sqrt())
        };
        let (speed_mean_kmh, speed_std_kmh) = mean_std(|r| r.avg_speed_kmh);
        let (distance_mean_m, distance_std_m) = mean_std(|r| r.distance_m);
        Rolling {
            runs: n,
            speed_mean_kmh,
            speed_std_kmh,
            distance_mean_m,
            distance_std_m,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(steps: u32, distance_m: f64, speed: f64) -> RunStats {
        RunStats {
            actor: "a,b".into(),
            stage: "coast".into(),
            stage_length_m: 100.0,
            start_m: 10.0,
            end_m: 10.0 + distance_m,
            distance_m,
            avg_speed_kmh: speed,
            steps,
            end_reason: "stuck".into(),
            ..Default::default()
        }
    }

    #[test]
    fn rows_exploration_and_rolling_window() {
        let dir = tempfile::tempdir().unwrap();
        let mut runs = TrainingRuns::open(dir.path()).unwrap();
        runs.record(&run(900, 20.0, 10.0), 1.0, 1, 900).unwrap();
        runs.record(&run(200, 40.0, 30.0), 2.0, 2, 1100).unwrap();
        // Recorded 200 env steps apart: both in the window.
        let rolling = runs.rolling();
        assert_eq!(rolling.runs, 2);
        assert!((rolling.speed_mean_kmh - 20.0).abs() < 1e-9);
        assert!((rolling.speed_std_kmh - 10.0).abs() < 1e-9);
        runs.record(&run(900, 60.0, 50.0), 3.0, 3, 2000).unwrap();
        // At 2000 the first (900) is more than 1000 steps old; the second (1100) is not.
        assert_eq!(runs.rolling().runs, 2);
        assert!((runs.rolling().distance_mean_m - 50.0).abs() < 1e-9);
        // Spans 10..70 of a 100 m stage: segments 2..=14 of 20.
        assert!((runs.exploration()["coast"] - 13.0 / 20.0).abs() < 1e-9);
        runs.flush().unwrap();
        let csv = std::fs::read_to_string(dir.path().join("runs.csv")).unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 4);
        assert_eq!(lines[0], RUNS_HEADER);
        let columns = RUNS_HEADER.split(',').count();
        assert!(lines[1..].iter().all(|l| l.split(',').count() == columns));
        assert!(lines[1].contains(",a_b,"), "{}", lines[1]);
    }
}

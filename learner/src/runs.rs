//! Finished training runs as the actors report them: one row each in `runs.csv`
//! ([`rally_records::TrainingRun`]), stage exploration, and the rolling figures of `metrics.csv`.

use rally_bus::RunStats;
use rally_records::{stage_group, Rolling, RunsCsv, StageSegments, TrainingRun};
use std::collections::{BTreeMap, VecDeque};
use std::path::Path;

/// The rolling figures cover the runs recorded over the last this many env steps of training.
pub const ROLLING_STEPS: u64 = 1000;

/// Writes runs.csv and keeps what the metrics need from the runs.
pub struct TrainingRuns {
    csv: RunsCsv,
    stages: BTreeMap<String, StageSegments>,
    /// Runs with the learner's env steps when they were recorded, oldest first.
    recent: VecDeque<(u64, RunStats)>,
}

/// A record error as the I/O error the learner reports (with the run folder's path).
pub(crate) fn to_io(err: rally_records::RecordsError) -> std::io::Error {
    match err {
        rally_records::RecordsError::Io { error, .. } => error,
        other => std::io::Error::other(other.to_string()),
    }
}

impl TrainingRuns {
    /// Opens `runs.csv` in `run_dir`, appending (a resumed run continues it).
    pub fn open(run_dir: &Path) -> std::io::Result<TrainingRuns> {
        Ok(TrainingRuns {
            csv: RunsCsv::open(run_dir).map_err(to_io)?,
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
        let row = TrainingRun::from_stats(run, uptime_s, version, env_steps);
        self.csv.append(&row).map_err(to_io)?;
        if run.stage_length_m.is_finite() && run.stage_length_m > 0.0 {
            self.stages
                .entry(row.stage)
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
        self.csv.flush().map_err(to_io)
    }

    /// The share of each stage driven so far in this learner process, 0 to 1.
    pub fn exploration(&self) -> BTreeMap<String, f64> {
        self.stages
            .iter()
            .map(|(stage, segments)| (stage.clone(), segments.exploration()))
            .collect()
    }

    /// The exploration of each stage family ([`stage_group`]): a family's is the mean over its
    /// stages.
    pub fn exploration_by_group(&self) -> BTreeMap<String, f64> {
        let mut sums: BTreeMap<String, (f64, usize)> = BTreeMap::new();
        for (stage, segments) in &self.stages {
            let sum = sums.entry(stage_group(stage).to_string()).or_default();
            *sum = (sum.0 + segments.exploration(), sum.1 + 1);
        }
        sums.into_iter()
            .map(|(group, (sum, n))| (group, sum / n as f64))
            .collect()
    }

    /// Mean and standard deviation over the runs of the last [`ROLLING_STEPS`] env steps.
    pub fn rolling(&self) -> Rolling {
        let runs: Vec<&RunStats> = self.recent.iter().map(|(_, r)| r).collect();
        rolling_of(&runs)
    }

    /// [`Self::rolling`] of each stage family's runs.
    pub fn rolling_by_group(&self) -> BTreeMap<String, Rolling> {
        let mut groups: BTreeMap<&str, Vec<&RunStats>> = BTreeMap::new();
        for (_, run) in &self.recent {
            groups.entry(stage_group(&run.stage)).or_default().push(run);
        }
        groups
            .into_iter()
            .map(|(group, runs)| (group.to_string(), rolling_of(&runs)))
            .collect()
    }
}

/// Mean and standard deviation of speed and distance over `runs`.
fn rolling_of(runs: &[&RunStats]) -> Rolling {
    let n = runs.len();
    if n == 0 {
        return Rolling::default();
    }
    let mean_std = |value: fn(&RunStats) -> f64| {
        let mean = runs.iter().map(|r| value(r)).sum::<f64>() / n as f64;
        let var = runs.iter().map(|r| (value(r) - mean).powi(2)).sum::<f64>() / n as f64;
        (mean, var.sqrt())
    };
    let (speed_mean_kmh, speed_std_kmh) = mean_std(|r| r.avg_speed_kmh);
    let (distance_mean_m, distance_std_m) = mean_std(|r| r.distance_m);
    Rolling {
        runs: n as u64,
        speed_mean_kmh,
        speed_std_kmh,
        distance_mean_m,
        distance_std_m,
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
        let rows = rally_records::training::read_runs(&dir.path().join("runs.csv")).unwrap();
        assert_eq!(rows.len(), 3);
        assert_eq!((rows[2].env_steps, rows[2].actor.as_str()), (2000, "a_b"));
    }

    #[test]
    fn generated_stages_are_one_family_and_the_families_add_up() {
        let dir = tempfile::tempdir().unwrap();
        let mut runs = TrainingRuns::open(dir.path()).unwrap();
        let on = |stage: &str, distance_m: f64| RunStats {
            stage: stage.into(),
            ..run(100, distance_m, 20.0)
        };
        runs.record(&on("coast", 20.0), 1.0, 1, 100).unwrap();
        runs.record(&on("generated:3", 40.0), 2.0, 2, 200).unwrap();
        runs.record(&on("generated:8", 60.0), 3.0, 3, 300).unwrap();
        let by_group = runs.rolling_by_group();
        assert_eq!(by_group.keys().collect::<Vec<_>>(), ["coast", "generated"]);
        assert!((by_group["generated"].distance_mean_m - 50.0).abs() < 1e-9);
        let counted: u64 = by_group.values().map(|r| r.runs).sum();
        assert_eq!(counted, runs.rolling().runs);
        // A family's exploration is the mean over its stages; each stage keeps its own.
        let spans = runs.exploration();
        let family = runs.exploration_by_group()["generated"];
        assert!((family - (spans["generated:3"] + spans["generated:8"]) / 2.0).abs() < 1e-12);
    }
}

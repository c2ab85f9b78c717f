//! An evaluation's records (`rally eval`, experiments): `summary.json` (the whole report) and
//! its `runs.csv` (one row per run), both written and read here.

use crate::figures::{hits_per_km, DrivenRun, DrivingFigures};
use crate::segments::StageSegments;
use crate::table::read_rows;
use crate::RecordsError;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// One evaluation run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalRun {
    pub run: usize,
    pub start_m: f64,
    pub end_m: f64,
    /// Progress along the stage, m (0 for a car that went backwards).
    pub distance_m: f64,
    /// Game frames (30 per second).
    pub steps: u32,
    pub time_s: f64,
    /// Time average of the speed, km/h.
    pub avg_speed_kmh: f64,
    pub max_speed_kmh: f64,
    pub hits: u32,
    /// A [`crate::RunEnd`] name.
    pub end_reason: String,
    /// The crash rule ([`crate::is_crash`]) on `end_reason`.
    pub crashed: bool,
    pub end_x_m: f64,
    pub end_y_m: f64,
    /// The run's return: the sum of its rewards (the game's own with `--reward game`); empty
    /// where the evaluation computes no reward (the default).
    #[serde(default)]
    pub total_reward: Option<f64>,
    /// With a stuck end, what the car was doing ([`crate::StuckSituation`]); empty otherwise.
    #[serde(default)]
    pub stuck_situation: Option<String>,
    /// The last 5 s before the end ([`crate::LastSeconds`]): the top speed, km/h; the shares of
    /// the decisions that pressed the gas and the brake; the critic's mean value; the mean
    /// reward per frame. Empty in records written before these columns, and the shares and the
    /// value for a driver without decisions or critic.
    #[serde(default)]
    pub last_max_speed_kmh: Option<f64>,
    #[serde(default)]
    pub last_gas_share: Option<f64>,
    #[serde(default)]
    pub last_brake_share: Option<f64>,
    #[serde(default)]
    pub last_value: Option<f64>,
    #[serde(default)]
    pub last_reward_per_frame: Option<f64>,
}

impl EvalRun {
    /// The run with its metres, seconds and speeds to 2 decimals, as `runs.csv` holds them.
    fn rounded(&self) -> EvalRun {
        let r = |x: f64| (x * 100.0).round() / 100.0;
        EvalRun {
            start_m: r(self.start_m),
            end_m: r(self.end_m),
            distance_m: r(self.distance_m),
            time_s: r(self.time_s),
            avg_speed_kmh: r(self.avg_speed_kmh),
            max_speed_kmh: r(self.max_speed_kmh),
            end_x_m: r(self.end_x_m),
            end_y_m: r(self.end_y_m),
            total_reward: self.total_reward.map(|x| (x * 10_000.0).round() / 10_000.0),
            last_max_speed_kmh: self.last_max_speed_kmh.map(r),
            last_gas_share: self.last_gas_share.map(r),
            last_brake_share: self.last_brake_share.map(r),
            last_value: self.last_value.map(r),
            last_reward_per_frame: self
                .last_reward_per_frame
                .map(|x| (x * 10_000.0).round() / 10_000.0),
            ..self.clone()
        }
    }
}

impl DrivenRun for EvalRun {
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
}

/// The paper's figures over an evaluation's runs ([`crate::figures`] defines the means).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EvalFigures {
    pub runs: usize,
    pub total_km: f64,
    pub mean_distance_m: f64,
    pub std_distance_m: f64,
    /// Time average of the speed over all steps of all runs, km/h.
    pub mean_speed_kmh: f64,
    pub hits: u64,
    /// Hits per km driven; `None` when nothing was driven.
    pub hits_per_km: Option<f64>,
    pub crashes: u64,
    pub finished: usize,
    /// Share of the stage driven by at least one run, 0 to 1 (0 for a stage of no known
    /// length: a foreign game's).
    pub exploration: f64,
    /// The mean return per run (sum of the rewards of a run, the game's own with
    /// `--reward game`); `None` where the runs computed no reward.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_return: Option<f64>,
}

impl EvalFigures {
    pub fn from_runs(runs: &[EvalRun], segments: &StageSegments) -> EvalFigures {
        let driving = DrivingFigures::from_runs(runs, runs.len() as u64);
        let mean = driving.mean_distance_m;
        let var = if runs.is_empty() {
            0.0
        } else {
            runs.iter()
                .map(|r| (r.distance_m.max(0.0) - mean).powi(2))
                .sum::<f64>()
                / runs.len() as f64
        };
        let hits: u64 = runs.iter().map(DrivenRun::hits).sum();
        EvalFigures {
            runs: runs.len(),
            total_km: driving.total_km(),
            mean_distance_m: mean,
            std_distance_m: var.sqrt(),
            mean_speed_kmh: driving.mean_speed_kmh,
            hits,
            hits_per_km: hits_per_km(hits, driving.total_km() * 1000.0),
            crashes: runs.iter().filter(|r| r.crashed).count() as u64,
            finished: runs
                .iter()
                .filter(|r| r.end_reason == crate::RunEnd::Finished.to_string())
                .count(),
            exploration: if segments.stage_length_m > 0.0 {
                segments.exploration()
            } else {
                0.0
            },
            mean_return: mean_return(runs),
        }
    }

    /// Exploration as the tables print it (`n/a` for a stage of no known length).
    pub fn exploration_text(&self, segments: &StageSegments) -> String {
        if segments.stage_length_m > 0.0 {
            format!("{:.1}%", self.exploration * 100.0)
        } else {
            "n/a".to_string()
        }
    }

    /// Hits per km as the tables print it (`n/a` when nothing was driven).
    pub fn hits_per_km_text(&self, decimals: usize) -> String {
        self.hits_per_km
            .map_or_else(|| "n/a".to_string(), |h| format!("{h:.decimals$}"))
    }
}

/// The mean of the runs' returns, when every run has one.
fn mean_return(runs: &[EvalRun]) -> Option<f64> {
    let returns: Option<Vec<f64>> = runs.iter().map(|r| r.total_reward).collect();
    returns
        .filter(|r| !r.is_empty())
        .map(|r| r.iter().sum::<f64>() / r.len() as f64)
}

/// Everything an evaluation found: `summary.json`. `C` is the evaluation's configuration
/// (`rally_eval::EvalConfig` when written; any JSON when only read).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalSummary<C = serde_json::Value> {
    pub stage: String,
    pub model: String,
    pub config: C,
    pub figures: EvalFigures,
    pub runs: Vec<EvalRun>,
    pub segments: StageSegments,
}

/// The header of [`EvalSummary::table`]'s markdown table.
pub const TABLE_HEADER: &str = "| stage | runs | mean distance/run (m) | std (m) | mean speed (km/h) | hits/km | crashes | finished | exploration |\n\
     | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n";

impl<C> EvalSummary<C> {
    /// The figures as a small aligned table for a terminal or a markdown file.
    pub fn table(&self) -> String {
        format!("{}{}", TABLE_HEADER, self.table_row())
    }

    /// The figures as one row of [`TABLE_HEADER`]'s table (several stages, one row each).
    pub fn table_row(&self) -> String {
        let f = &self.figures;
        format!(
            "| {} | {} | {:.1} | {:.1} | {:.1} | {} | {} | {} | {} |\n",
            self.stage,
            f.runs,
            f.mean_distance_m,
            f.std_distance_m,
            f.mean_speed_kmh,
            f.hits_per_km_text(2),
            f.crashes,
            f.finished,
            f.exploration_text(&self.segments)
        )
    }

    /// One line per run, with a header (values to 2 decimals).
    pub fn runs_csv(&self) -> Result<String, RecordsError> {
        let mut writer = csv::Writer::from_writer(Vec::new());
        let error = |err: csv::Error| RecordsError::Data {
            path: crate::files::RUNS.into(),
            message: err.to_string(),
        };
        for run in &self.runs {
            writer.serialize(run.rounded()).map_err(error)?;
        }
        if self.runs.is_empty() {
            writer.write_record(EVAL_RUNS_HEADER).map_err(error)?;
        }
        let bytes = writer.into_inner().map_err(|err| RecordsError::Data {
            path: crate::files::RUNS.into(),
            message: err.to_string(),
        })?;
        Ok(String::from_utf8_lossy(&bytes).into_owned())
    }
}

/// The columns of an evaluation's `runs.csv` (the fields of [`EvalRun`]).
const EVAL_RUNS_HEADER: [&str; 20] = [
    "run",
    "start_m",
    "end_m",
    "distance_m",
    "steps",
    "time_s",
    "avg_speed_kmh",
    "max_speed_kmh",
    "hits",
    "end_reason",
    "crashed",
    "end_x_m",
    "end_y_m",
    "total_reward",
    "stuck_situation",
    "last_max_speed_kmh",
    "last_gas_share",
    "last_brake_share",
    "last_value",
    "last_reward_per_frame",
];

/// How the runs ended, in one line: each end reason's count, the stuck ends by
/// [`crate::StuckSituation`], and what the stuck cars did in their last 5 s (gas pressed, the
/// critic's value) where the runs say.
pub fn ends_line(runs: &[EvalRun]) -> String {
    let mut ends: BTreeMap<&str, usize> = BTreeMap::new();
    let mut situations: BTreeMap<&str, usize> = BTreeMap::new();
    for run in runs {
        *ends.entry(run.end_reason.as_str()).or_default() += 1;
        if let Some(situation) = &run.stuck_situation {
            *situations.entry(situation.as_str()).or_default() += 1;
        }
    }
    let count = |(name, n): (&&str, &usize)| format!("{n} {}", name.replace('_', " "));
    let mut line = format!(
        "ends: {}",
        ends.iter().map(count).collect::<Vec<_>>().join(", ")
    );
    if !situations.is_empty() {
        let parts: Vec<String> = situations.iter().map(count).collect();
        line.push_str(&format!("; stuck: {}", parts.join(", ")));
        let stuck: Vec<&EvalRun> = runs
            .iter()
            .filter(|r| r.stuck_situation.is_some())
            .collect();
        let mean = |f: fn(&EvalRun) -> Option<f64>| {
            let values: Option<Vec<f64>> = stuck.iter().map(|r| f(r)).collect();
            values.map(|v| v.iter().sum::<f64>() / v.len().max(1) as f64)
        };
        if let (Some(gas), Some(value)) = (mean(|r| r.last_gas_share), mean(|r| r.last_value)) {
            line.push_str(&format!(
                "; their last 5 s: gas in {:.0}% of the decisions, value {value:.1}",
                gas * 100.0
            ));
        }
    }
    line
}

impl<C: Serialize> EvalSummary<C> {
    /// Writes `summary.json` (everything) and `runs.csv` into `dir`, creating it.
    pub fn write(&self, dir: &Path) -> Result<(), RecordsError> {
        std::fs::create_dir_all(dir).map_err(RecordsError::io(dir))?;
        let summary = dir.join(crate::files::EVAL_SUMMARY);
        let json = serde_json::to_string_pretty(self).map_err(|err| RecordsError::Json {
            path: summary.clone(),
            message: err.to_string(),
        })?;
        std::fs::write(&summary, json).map_err(RecordsError::io(&summary))?;
        let runs = dir.join(crate::files::RUNS);
        std::fs::write(&runs, self.runs_csv()?).map_err(RecordsError::io(&runs))
    }
}

impl<C: DeserializeOwned> EvalSummary<C> {
    /// Reads and checks a `summary.json`: the segment crashes must add up to the crashes
    /// counted.
    pub fn read(path: &Path) -> Result<EvalSummary<C>, RecordsError> {
        let text = std::fs::read_to_string(path).map_err(RecordsError::io(path))?;
        let summary: EvalSummary<C> =
            serde_json::from_str(&text).map_err(|e| RecordsError::Json {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?;
        let in_segments = summary.segments.total_crashes();
        let segment_m = summary.segments.segment_m;
        if in_segments != summary.figures.crashes || !(segment_m.is_finite() && segment_m > 0.0) {
            return Err(RecordsError::Data {
                path: path.to_path_buf(),
                message: format!(
                    "segments hold {in_segments} crashes (segment_m {segment_m}), figures.crashes says {}",
                    summary.figures.crashes
                ),
            });
        }
        Ok(summary)
    }
}

/// Reads an evaluation's `runs.csv`.
pub fn read_eval_runs(path: &Path) -> Result<Vec<EvalRun>, RecordsError> {
    read_rows(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(distance_m: f64, steps: u32, speed: f64, hits: u32, crashed: bool) -> EvalRun {
        EvalRun {
            run: 0,
            start_m: 0.0,
            end_m: distance_m,
            distance_m,
            steps,
            time_s: 1.0 / 3.0,
            avg_speed_kmh: speed,
            max_speed_kmh: speed,
            hits,
            end_reason: if crashed { "stuck" } else { "finished" }.into(),
            crashed,
            end_x_m: 0.0,
            end_y_m: 0.0,
            total_reward: None,
            stuck_situation: None,
            last_max_speed_kmh: None,
            last_gas_share: None,
            last_brake_share: None,
            last_value: None,
            last_reward_per_frame: None,
        }
    }

    #[test]
    fn the_ends_line_counts_reasons_and_what_the_stuck_cars_did() {
        let stuck = |situation: &str, gas: f64, value: f64| EvalRun {
            stuck_situation: Some(situation.into()),
            last_gas_share: Some(gas),
            last_value: Some(value),
            ..record(10.0, 100, 5.0, 1, true)
        };
        let runs = [
            stuck("after_a_hit", 0.5, 2.0),
            stuck("after_a_hit", 0.3, 4.0),
            stuck("stopped_on_the_road", 0.1, 6.0),
            record(1000.0, 100, 60.0, 0, false),
        ];
        assert_eq!(
            ends_line(&runs),
            "ends: 1 finished, 3 stuck; stuck: 2 after a hit, 1 stopped on the road; \
             their last 5 s: gas in 30% of the decisions, value 4.0"
        );
        assert_eq!(ends_line(&runs[3..]), "ends: 1 finished");
    }

    #[test]
    fn figures_weight_speed_by_time_and_hits_by_distance() {
        let runs = [
            record(1000.0, 100, 60.0, 2, true),
            record(3000.0, 300, 20.0, 1, false),
        ];
        let f = EvalFigures::from_runs(&runs, &StageSegments::new(4000.0));
        assert_eq!(f.runs, 2);
        assert!((f.mean_distance_m - 2000.0).abs() < 1e-9);
        assert!((f.std_distance_m - 1000.0).abs() < 1e-9);
        assert!((f.mean_speed_kmh - 30.0).abs() < 1e-9);
        assert_eq!(f.hits_per_km, Some(0.75));
        assert_eq!((f.crashes, f.finished), (1, 1));
        let nothing =
            EvalFigures::from_runs(&[record(0.0, 10, 0.0, 1, true)], &StageSegments::new(10.0));
        assert_eq!(nothing.hits_per_km, None);
        assert_eq!(nothing.hits_per_km_text(2), "n/a");
        assert_eq!(f.mean_return, None, "no reward computed");
    }

    #[test]
    fn returns_are_averaged_and_a_stage_of_no_length_has_no_exploration() {
        let mut runs = [
            record(10.0, 100, 60.0, 0, false),
            record(0.0, 300, 20.0, 0, false),
        ];
        runs[0].total_reward = Some(3.0);
        runs[1].total_reward = Some(-1.0);
        let mut segments = StageSegments::new(0.0);
        segments.add_span(0.0, 10.0);
        let summary = EvalSummary {
            stage: "CarRacing-v3".into(),
            model: "mnih/discrete".into(),
            config: (),
            figures: EvalFigures::from_runs(&runs, &segments),
            runs: runs.to_vec(),
            segments,
        };
        assert_eq!(summary.figures.mean_return, Some(1.0));
        assert_eq!(summary.figures.exploration, 0.0);
        assert!(
            summary.table_row().ends_with("| n/a |\n"),
            "{}",
            summary.table()
        );
        let csv = summary.runs_csv().unwrap();
        let total_reward = EVAL_RUNS_HEADER
            .iter()
            .position(|&c| c == "total_reward")
            .unwrap();
        let first: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
        assert_eq!(first[total_reward], "3.0", "{csv}");
        let dir = tempfile::tempdir().unwrap();
        summary.write(dir.path()).unwrap();
        let back = read_eval_runs(&dir.path().join("runs.csv")).unwrap();
        assert_eq!(back[1].total_reward, Some(-1.0));
    }

    #[test]
    fn a_summary_writes_reads_back_and_checks_its_crashes() {
        let dir = tempfile::tempdir().unwrap();
        let runs = vec![
            record(12.346, 10, 30.0, 0, true),
            record(4.0, 5, 10.0, 0, false),
        ];
        let mut segments = StageSegments::new(20.0);
        segments.add_crash(12.346);
        let summary = EvalSummary {
            stage: "coast".into(),
            model: "mnih/discrete".into(),
            config: serde_json::json!({"runs": 2}),
            figures: EvalFigures::from_runs(&runs, &segments),
            runs,
            segments,
        };
        summary.write(dir.path()).unwrap();
        let back: EvalSummary = EvalSummary::read(&dir.path().join("summary.json")).unwrap();
        assert_eq!(back, summary);
        let csv = std::fs::read_to_string(dir.path().join("runs.csv")).unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines[0], EVAL_RUNS_HEADER.join(","));
        assert_eq!(
            lines[1],
            "0,0.0,12.35,12.35,10,0.33,30.0,30.0,0,stuck,true,0.0,0.0,,,,,,,"
        );
        assert_eq!(
            read_eval_runs(&dir.path().join("runs.csv")).unwrap().len(),
            2
        );

        let p = dir.path().join("summary.json");
        let text = std::fs::read_to_string(&p).unwrap();
        std::fs::write(&p, text.replace("\"crashes\": 1", "\"crashes\": 5")).unwrap();
        let msg = EvalSummary::<serde_json::Value>::read(&p)
            .unwrap_err()
            .to_string();
        assert!(msg.contains("summary.json") && msg.contains('5'), "{msg}");
        std::fs::write(&p, "{").unwrap();
        assert!(EvalSummary::<serde_json::Value>::read(&p)
            .unwrap_err()
            .to_string()
            .contains("summary.json"));
    }
}

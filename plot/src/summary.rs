//! The parts of an evaluation's `summary.json` (`rally_eval::EvalReport`, written by `rally
//! eval`) that pictures use; other fields are ignored.

use std::path::Path;

use serde::Deserialize;

use crate::PlotError;

#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct EvalSummary {
    pub stage: String,
    pub model: String,
    pub figures: EvalFigures,
    pub runs: Vec<EvalRun>,
    pub segments: EvalSegments,
}

#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct EvalFigures {
    pub runs: usize,
    pub total_km: f64,
    pub mean_distance_m: f64,
    pub mean_speed_kmh: f64,
    pub hits_per_km: Option<f64>,
    pub crashes: u64,
    pub finished: usize,
    pub exploration: f64,
}

#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct EvalRun {
    pub run: usize,
    pub start_m: f64,
    pub end_m: f64,
    pub distance_m: f64,
    pub end_reason: String,
    pub crashed: bool,
}

#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct EvalSegments {
    pub stage_length_m: f64,
    pub segment_m: f64,
    /// Crashes per segment, from the start.
    pub crashes: Vec<u32>,
    pub driven: Vec<bool>,
}

/// Reads and checks a `summary.json`: the segment crashes must add up to the crashes counted.
pub fn read_eval_summary(path: &Path) -> Result<EvalSummary, PlotError> {
    let text = std::fs::read_to_string(path).map_err(|source| PlotError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let summary: EvalSummary = serde_json::from_str(&text).map_err(|e| PlotError::Json {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let in_segments: u64 = summary.segments.crashes.iter().map(|&c| u64::from(c)).sum();
    if in_segments != summary.figures.crashes
        || !(summary.segments.segment_m.is_finite() && summary.segments.segment_m > 0.0)
    {
        return Err(PlotError::Data {
            path: path.to_path_buf(),
            message: format!(
                "segments hold {in_segments} crashes (segment_m {}), figures.crashes says {}",
                summary.segments.segment_m, summary.figures.crashes
            ),
        });
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    const SUMMARY: &str = r#"{
      "stage": "coast", "model": "mnih/discrete",
      "config": {"runs": 2},
      "figures": {"runs": 2, "total_km": 0.01, "mean_distance_m": 5.0, "std_distance_m": 1.0,
                  "mean_speed_kmh": 10.0, "hits": 0, "hits_per_km": null, "crashes": CRASHES,
                  "finished": 0, "exploration": 0.1},
      "runs": [{"run": 0, "start_m": 0.0, "end_m": 4.0, "distance_m": 4.0, "steps": 3,
                "time_s": 0.1, "avg_speed_kmh": 10.0, "max_speed_kmh": 11.0, "hits": 0,
                "end_reason": "stuck", "crashed": true, "end_x_m": 1.0, "end_y_m": 2.0}],
      "segments": {"stage_length_m": 12.0, "segment_m": 5.0, "crashes": [1, 0, 1],
                   "driven": [true, false, false]}
    }"#;

    #[test]
    fn reads_a_summary_and_checks_its_crashes() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("summary.json");
        std::fs::write(&p, SUMMARY.replace("CRASHES", "2")).unwrap();
        let s = read_eval_summary(&p).unwrap();
        assert_eq!((s.stage.as_str(), s.segments.crashes.len()), ("coast", 3));
        assert_eq!(s.figures.hits_per_km, None);
        std::fs::write(&p, SUMMARY.replace("CRASHES", "5")).unwrap();
        let msg = read_eval_summary(&p).unwrap_err().to_string();
        assert!(msg.contains("summary.json") && msg.contains("5"), "{msg}");
        std::fs::write(&p, "{").unwrap();
        assert!(read_eval_summary(&p)
            .unwrap_err()
            .to_string()
            .contains("summary.json"));
    }
}

//! `stages.png`: the training curves of a run over several stages, one line per stage (from
//! `stages.csv`): distance per run, mean speed and hits per km of each stage's recent runs.

use crate::charts::panel_chart;
use crate::{Chart, PlotError, Series};
use rally_records::StageRow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Draws `stages.png` into `out` when `rows` hold at least two stages; `None` otherwise (one
/// stage's curves are distance.png's already).
pub fn stage_curves(rows: &[StageRow], out: &Path) -> Result<Option<PathBuf>, PlotError> {
    let mut by_stage: BTreeMap<&str, Vec<&StageRow>> = BTreeMap::new();
    for row in rows.iter().filter(|r| r.runs_total > 0) {
        by_stage.entry(row.stage.as_str()).or_default().push(row);
    }
    if by_stage.len() < 2 {
        return Ok(None);
    }
    let panel = |title: &str, y_label: &str, value: fn(&StageRow) -> f64| Chart {
        title: title.into(),
        x_label: "env steps (all stages)".into(),
        y_label: y_label.into(),
        series: by_stage
            .iter()
            .map(|(stage, rows)| Series {
                label: stage.to_string(),
                points: rows
                    .iter()
                    .map(|r| (r.env_steps as f64, value(r)))
                    .collect(),
                band: None,
            })
            .collect(),
    };
    let charts = [
        panel(
            "Distance per run (last 1000 env steps)",
            "distance per run (m)",
            |r| r.rolling_distance_mean_m,
        ),
        panel(
            "Distance per run (last 50 runs)",
            "distance per run (m)",
            |r| r.mean_distance_m,
        ),
        panel("Mean speed (last 50 runs)", "speed (km/h)", |r| {
            r.mean_speed_kmh
        }),
        panel("Hits per km (last 50 runs)", "hits per km", |r| {
            r.hits_per_km
        }),
    ];
    let path = out.join("stages.png");
    panel_chart(&path, "Training curves by stage", &charts, 2)?;
    Ok(Some(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(stage: &str, env_steps: u64, distance: f64) -> StageRow {
        StageRow {
            stage: stage.into(),
            env_steps,
            runs_total: 1,
            mean_distance_m: distance,
            rolling_distance_mean_m: distance,
            rolling_runs: 1,
            ..StageRow::default()
        }
    }

    #[test]
    fn several_stages_give_one_picture_and_one_stage_none() {
        let dir = tempfile::tempdir().unwrap();
        let one = [row("coast", 10, 50.0), row("coast", 20, 60.0)];
        assert_eq!(stage_curves(&one, dir.path()).unwrap(), None);
        let two = [
            row("coast", 10, 50.0),
            row("snow", 10, 20.0),
            row("coast", 20, 60.0),
            row("snow", 20, 30.0),
        ];
        let path = stage_curves(&two, dir.path()).unwrap().unwrap();
        assert!(std::fs::metadata(&path).unwrap().len() > 1000);
    }
}

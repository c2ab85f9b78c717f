//! The speed-limit study (the paper's Fig. 7a): hits per km of one trained policy against speed
//! caps, and with each section capped at its design speed, per stage.

use super::{evaluate_shown, Console};
use crate::policy::{load_policy, run_folder_of, trained_action_repeat};
use crate::StudyError;
use rally_cluster::ClusterError;
use rally_eval::{EvalConfig, EvalStart, SpeedLimit};
use rally_plot::{bar_chart, line_chart, Chart, Series};
use rally_sim::Stage;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;

/// How to run the study.
#[derive(Debug, Clone)]
pub struct SpeedLimitOptions {
    /// A checkpoint file or a run folder.
    pub checkpoint: PathBuf,
    pub tracks: Vec<String>,
    /// Speed caps, km/h.
    pub limits: Vec<f32>,
    /// Evaluation runs per stage and cap, each capped at `max_frames`.
    pub runs: usize,
    pub max_frames: u32,
    pub seed: u64,
    /// Where the CSV and plots go (default: `<run folder>/speed-limit`).
    pub out: Option<PathBuf>,
}

/// The CSV columns of `speed-limit.csv`.
const HEADER: &str = "stage,limit,runs,km,hits,hits_per_km,mean_speed_kmh,crashes\n";

/// Runs the study; returns the files written (the CSV first).
pub fn speed_limit(
    options: &SpeedLimitOptions,
    console: &mut dyn Console,
) -> Result<Vec<PathBuf>, StudyError> {
    if options.limits.is_empty() {
        return Err(StudyError::Config("--limits is empty".into()));
    }
    if let Some(bad) = options
        .limits
        .iter()
        .find(|l| !(l.is_finite() && **l > 0.0))
    {
        return Err(StudyError::Config(format!(
            "--limits: {bad} is not a positive speed in km/h"
        )));
    }
    let policy = load_policy(&options.checkpoint, false, options.seed)?;
    let action_repeat = trained_action_repeat(&policy.file)?;
    let out = options
        .out
        .clone()
        .unwrap_or_else(|| run_folder_of(&policy.file).join("speed-limit"));
    std::fs::create_dir_all(&out).map_err(ClusterError::io("cannot create", &out))?;
    let mut csv = String::from(HEADER);
    let mut series = Vec::new();
    let mut design_bars = Vec::new();
    for track in &options.tracks {
        let stage = Arc::new(Stage::load(track).map_err(|err| ClusterError::stage(track, err))?);
        let mut points = Vec::new();
        let limits = options
            .limits
            .iter()
            .map(|&kmh| SpeedLimit::Kmh(kmh))
            .chain([SpeedLimit::Design]);
        for limit in limits {
            let config = EvalConfig {
                runs: options.runs,
                start: EvalStart::Start,
                seed: options.seed,
                speed_limit: limit,
                max_frames_per_run: options.max_frames,
                action_repeat,
                ..EvalConfig::default()
            };
            console.line(&format!("== {track}, speed limit {limit}"));
            let report = evaluate_shown(console, &policy.model, stage.clone(), &config)?;
            let f = &report.figures;
            let hits_per_km = f
                .hits_per_km
                .map_or_else(String::new, |h| format!("{h:.3}"));
            let _ = writeln!(
                csv,
                "{track},{limit},{},{:.3},{},{hits_per_km},{:.2},{}",
                f.runs, f.total_km, f.hits, f.mean_speed_kmh, f.crashes
            );
            match (limit, f.hits_per_km) {
                (SpeedLimit::Kmh(kmh), Some(h)) => points.push((f64::from(kmh), h)),
                (SpeedLimit::Design, Some(h)) => design_bars.push((track.clone(), h)),
                _ => {}
            }
        }
        series.push(Series {
            label: track.clone(),
            points,
            band: None,
        });
    }
    let csv_path = out.join("speed-limit.csv");
    std::fs::write(&csv_path, &csv).map_err(ClusterError::io("cannot write", &csv_path))?;
    console.line(csv.trim_end());
    let mut written = vec![csv_path];
    let chart = Chart {
        title: format!(
            "Hits per km against the speed cap (checkpoint v{})",
            policy.version
        ),
        x_label: "speed cap (km/h)".into(),
        y_label: "hits per km".into(),
        series,
    };
    // Hits per km needs distance: a policy that never moved has no point to draw.
    if chart.series.iter().any(|series| !series.points.is_empty()) {
        let plot = out.join("speed-limit.png");
        line_chart(&plot, &chart)?;
        written.push(plot);
    }
    if !design_bars.is_empty() {
        let design = out.join("design-speed.png");
        bar_chart(
            &design,
            "Hits per km with each section capped at its design speed",
            "stage",
            "hits per km",
            &design_bars,
        )?;
        written.push(design);
    }
    Ok(written)
}

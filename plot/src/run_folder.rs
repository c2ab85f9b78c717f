//! The pictures of a run folder (`rally plot`): training curves from `metrics.csv`, crash maps
//! and exploration of the training runs from `runs.csv`, and the crash map of each evaluation
//! under `eval/`. The records are read with `rally_records`; stages are loaded with `rally_sim`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use rally_records::metrics::read_metrics;
use rally_records::segments::{exploration_curve, stages};
use rally_records::training::read_runs;
use rally_records::{files, EvalSummary, MetricsRow, Rolling, StageSegments, TrainingRun};
use rally_sim::Stage;

use crate::{line_chart, Chart, PlotError, Series};

/// What [`draw_run_folder`] wrote, and what it could not draw (one line each).
#[derive(Debug, Default)]
pub struct Drawn {
    pub written: Vec<PathBuf>,
    pub notes: Vec<String>,
}

/// Draws every picture the run folder `run` has data for into `out` (created). `config_stage`
/// is the stage the run's config names (a file name there, for stages not built in).
pub fn draw_run_folder(
    run: &Path,
    out: &Path,
    config_stage: Option<&str>,
) -> Result<Drawn, PlotError> {
    std::fs::create_dir_all(out).map_err(|source| PlotError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    let mut drawn = Drawn::default();
    let runs_path = run.join(files::RUNS);
    let runs = if runs_path.exists() {
        read_runs(&runs_path)?
    } else {
        let note = format!(
            "{}: absent, no crash maps or exploration",
            runs_path.display()
        );
        drawn.notes.push(note);
        Vec::new()
    };
    let metrics_path = run.join(files::METRICS);
    if metrics_path.exists() {
        let stage = config_stage
            .map(str::to_string)
            .or_else(|| runs.first().map(|r| r.stage.clone()))
            .unwrap_or_else(|| "unknown stage".into());
        let rows = read_metrics(&metrics_path)?;
        if rows.iter().all(|r| r.runs_total == 0) {
            let note = "metrics.csv: no finished training run yet, no training curves";
            drawn.notes.push(note.into());
        }
        drawn.written.extend(training_curves(&rows, &stage, out)?);
    } else {
        let note = format!("{}: absent, no training curves", metrics_path.display());
        drawn.notes.push(note);
    }
    if !runs.is_empty() {
        drawn
            .written
            .extend(training_runs(&runs, config_stage, out, &mut drawn.notes)?);
    }
    drawn.written.extend(evaluations(run, out)?);
    Ok(drawn)
}

fn training_curves(
    rows: &[MetricsRow],
    stage: &str,
    out: &Path,
) -> Result<Vec<PathBuf>, PlotError> {
    let with_runs: Vec<&MetricsRow> = rows.iter().filter(|r| r.runs_total > 0).collect();
    if with_runs.is_empty() {
        return Ok(Vec::new());
    }
    let rolling: Vec<(f64, Rolling)> = rows
        .iter()
        .filter_map(|r| {
            let rolling = r.rolling().filter(|x| x.runs > 0)?;
            Some((r.env_steps as f64, rolling))
        })
        .collect();
    let last50 = |value: fn(&MetricsRow) -> f64| Series {
        label: "mean of the last 50 training runs".into(),
        points: with_runs
            .iter()
            .map(|r| (r.env_steps as f64, value(r)))
            .collect(),
        band: None,
    };
    let banded = |mean: fn(&Rolling) -> f64, std: fn(&Rolling) -> f64| Series {
        label: "runs of the last 1000 env steps: mean (line) ± std (band)".into(),
        points: rolling.iter().map(|(x, r)| (*x, mean(r))).collect(),
        band: Some(
            rolling
                .iter()
                // Distances and speeds are never negative: the band stops at 0.
                .map(|(x, r)| (*x, (mean(r) - std(r)).max(0.0), mean(r) + std(r)))
                .collect(),
        ),
    };
    let chart = |title: String, y_label: &str, series: Series| Chart {
        title,
        x_label: "env steps".into(),
        y_label: y_label.into(),
        series: vec![series],
    };
    let mut charts = vec![
        (
            "distance.png",
            chart(
                format!("Distance per training run, {stage}"),
                "distance per run (m)",
                last50(|r| r.mean_distance_m),
            ),
        ),
        (
            "speed.png",
            chart(
                format!("Mean speed of the training runs, {stage}"),
                "speed (km/h)",
                last50(|r| r.mean_speed_kmh),
            ),
        ),
        (
            "hits.png",
            chart(
                format!("Hits per km of the training runs, {stage}"),
                "hits per km",
                last50(|r| r.hits_per_km),
            ),
        ),
    ];
    if !rolling.is_empty() {
        charts[0]
            .1
            .series
            .push(banded(|r| r.distance_mean_m, |r| r.distance_std_m));
        charts[1]
            .1
            .series
            .push(banded(|r| r.speed_mean_kmh, |r| r.speed_std_kmh));
    }
    let mut written = Vec::new();
    for (name, chart) in charts {
        let path = out.join(name);
        line_chart(&path, &chart)?;
        written.push(path);
    }
    Ok(written)
}

/// The stage a runs.csv name stands for: a built-in name, or the config's stage file.
fn load_stage(name: &str, config_stage: Option<&str>) -> Result<Stage, PlotError> {
    match Stage::load(name) {
        Ok(stage) => Ok(stage),
        Err(err) => match config_stage.map(Stage::load) {
            Some(Ok(stage)) if stage.name() == name => Ok(stage),
            _ => Err(PlotError::Stage {
                name: name.to_string(),
                message: err.to_string(),
            }),
        },
    }
}

/// The centre line, one point per metre or so.
fn centre_line(stage: &Stage) -> Vec<(f64, f64)> {
    let n = (stage.length_m().ceil() as usize).max(1);
    (0..=n)
        .map(|i| {
            let p = stage
                .sample_at(stage.length_m() * i as f64 / n as f64)
                .centre;
            (p.x, p.y)
        })
        .collect()
}

/// Writes a crash map and its CSV (segment, start_m, x_m, y_m, crashes) for the crashes of
/// `segments` on `stage`; returns both files.
fn crash_map_files(
    stage: &Stage,
    segments: &StageSegments,
    title: &str,
    png: PathBuf,
) -> Result<Vec<PathBuf>, PlotError> {
    let mut crashes = Vec::new();
    let mut csv = String::from("segment,start_m,x_m,y_m,crashes\n");
    for (i, &n) in segments.crashes.iter().enumerate().filter(|(_, &n)| n > 0) {
        let centre_m = ((i as f64 + 0.5) * segments.segment_m).min(stage.length_m());
        let p = stage.sample_at(centre_m).centre;
        crashes.push((p.x, p.y, n));
        let start_m = i as f64 * segments.segment_m;
        let _ = writeln!(csv, "{i},{start_m:.1},{:.2},{:.2},{n}", p.x, p.y);
    }
    crate::crash_map(&png, title, &centre_line(stage), &crashes)?;
    let csv_path = png.with_extension("csv");
    std::fs::write(&csv_path, csv).map_err(|source| PlotError::Io {
        path: csv_path.clone(),
        source,
    })?;
    Ok(vec![png, csv_path])
}

fn training_runs(
    runs: &[TrainingRun],
    config_stage: Option<&str>,
    out: &Path,
    notes: &mut Vec<String>,
) -> Result<Vec<PathBuf>, PlotError> {
    let mut written = Vec::new();
    let mut exploration = Vec::new();
    for (name, length_in_csv) in stages(runs) {
        let stage = load_stage(&name, config_stage)?;
        let length = stage.length_m();
        if (length - length_in_csv).abs() > 1.0 {
            notes.push(format!(
                "runs.csv: stage {name} is {length_in_csv:.1} m long there, {length:.1} m here; \
                 using {length:.1} m"
            ));
        }
        let segments = StageSegments::of_training(runs, &name, length);
        let of_stage = runs.iter().filter(|r| r.stage == name).count();
        let total = segments.total_crashes();
        let title =
            format!("Crashes of the training runs, {name} ({of_stage} runs, {total} crashes)");
        let png = out.join(format!("crashes-{}.png", file_part(&name)));
        written.extend(crash_map_files(&stage, &segments, &title, png)?);
        let curve = exploration_curve(runs, &name, length);
        exploration.push(Series {
            label: name.clone(),
            points: curve.into_iter().map(|(x, s)| (x, 100.0 * s)).collect(),
            band: None,
        });
    }
    let path = out.join("exploration.png");
    line_chart(
        &path,
        &Chart {
            title: "Stage exploration during training (union of the runs' spans)".into(),
            x_label: "env steps".into(),
            y_label: "share of the stage driven (%)".into(),
            series: exploration,
        },
    )?;
    written.push(path);
    Ok(written)
}

fn evaluations(run: &Path, out: &Path) -> Result<Vec<PathBuf>, PlotError> {
    let Ok(entries) = std::fs::read_dir(run.join("eval")) else {
        return Ok(Vec::new());
    };
    let mut dirs: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join(files::EVAL_SUMMARY).is_file())
        .collect();
    dirs.sort();
    let mut written = Vec::new();
    for dir in dirs {
        let summary: EvalSummary = EvalSummary::read(&dir.join(files::EVAL_SUMMARY))?;
        let stage = Stage::load(&summary.stage).map_err(|err| PlotError::Stage {
            name: summary.stage.clone(),
            message: format!("{} names it: {err}", dir.display()),
        })?;
        let label = dir
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_default();
        let f = &summary.figures;
        let title = format!(
            "Crashes in evaluation {label}, {} ({} runs, {} crashes, {:.1} km driven)",
            summary.stage, f.runs, f.crashes, f.total_km
        );
        let png = out.join(format!("eval-{}-crashes.png", file_part(&label)));
        written.extend(crash_map_files(&stage, &summary.segments, &title, png)?);
    }
    Ok(written)
}

/// A name safe in a file name.
fn file_part(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

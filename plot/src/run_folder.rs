//! The pictures of a run folder (`rally plot`): training curves and the learning diagnostics
//! (`losses.png`) from `metrics.csv`, crash maps
//! and exploration of the training runs from `runs.csv`, and the crash map of each evaluation
//! under `eval/`. The records are read with `rally_records`; stages are loaded with `rally_sim`.
//! A stage rally does not know (a foreign game's, e.g. `CarRacing-v3`, trained with
//! `rally train --game`) has no geometry: its crash maps and exploration curve are left out
//! with a note, the curves of `metrics.csv` are drawn as for any run.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use rally_records::metrics::read_metrics;
use rally_records::segments::{exploration_curve, stages};
use rally_records::stage_group;
use rally_records::training::read_runs;
use rally_records::{files, EvalSummary, MetricsRow, Rolling, StageSegments, TrainingRun};
use rally_sim::Stage;

use crate::{line_chart, panel_chart, Chart, PlotError, Series};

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
        if rows.iter().any(|r| r.learning().is_some()) {
            drawn.written.push(losses(&rows, &stage, out)?);
        } else {
            let note = "metrics.csv: no learning diagnostics (written before they existed), \
                        no losses.png";
            drawn.notes.push(note.into());
        }
    } else {
        let note = format!("{}: absent, no training curves", metrics_path.display());
        drawn.notes.push(note);
    }
    let stages_path = run.join(files::STAGES);
    if stages_path.exists() {
        let rows = rally_records::stages::read_stages(&stages_path)?;
        drawn.written.extend(crate::stage_curves(&rows, out)?);
    }
    if !runs.is_empty() {
        drawn
            .written
            .extend(training_runs(&runs, config_stage, out, &mut drawn.notes)?);
    }
    drawn
        .written
        .extend(evaluations(run, out, &mut drawn.notes)?);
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

/// `losses.png`: the learning diagnostics of `metrics.csv` (their formulas are in
/// `rally_records::learning`), one panel each against env steps; each line leaves out the rows
/// without its figure (intervals without gradients, or a figure the run cannot have).
fn losses(rows: &[MetricsRow], stage: &str, out: &Path) -> Result<PathBuf, PlotError> {
    let series = |label: &str, value: fn(&MetricsRow) -> Option<f64>| Series {
        label: label.into(),
        points: rows
            .iter()
            .filter_map(|r| Some((r.env_steps as f64, value(r)?)))
            .collect(),
        band: None,
    };
    let panel = |title: &str, y_label: &str, series: Vec<Series>| Chart {
        title: title.into(),
        x_label: "env steps".into(),
        y_label: y_label.into(),
        series,
    };
    // A continuous head's entropy has no maximum, so it has no entropy_rel: show it in nats.
    let entropy = if rows.iter().any(|r| r.entropy_rel.is_some()) {
        panel(
            "Entropy relative to its maximum",
            "entropy / ln(classes)",
            vec![
                series("entropy_rel", |r| r.entropy_rel),
                series("on the probe", |r| r.probe_entropy_rel),
            ],
        )
    } else {
        panel(
            "Entropy per step",
            "entropy (nats)",
            vec![series("entropy", |r| r.entropy)],
        )
    };
    let charts = [
        panel(
            "Policy loss per step",
            "policy loss",
            vec![series("policy loss", |r| r.policy_loss)],
        ),
        panel(
            "Value loss per step",
            "value loss",
            vec![series("value loss", |r| r.value_loss)],
        ),
        entropy,
        panel(
            "Gradient norm before clipping",
            "L2 norm",
            vec![
                series("mean", |r| r.grad_norm_mean),
                series("max", |r| r.grad_norm_max),
            ],
        ),
        panel(
            "Gradients clipped, steps capped",
            "share (0..1)",
            vec![
                series("gradients clipped", |r| r.clipped_share),
                series("steps capped", |r| r.update_capped_share),
            ],
        ),
        panel(
            "Parameter step per update",
            "L2 norm",
            vec![
                series("mean", |r| r.update_norm_mean),
                series("max", |r| r.update_norm_max),
            ],
        ),
        panel(
            "Explained variance of the value head",
            "1 - Var(R - V) / Var(R)",
            vec![series("explained variance", |r| r.explained_variance)],
        ),
        panel(
            "Returns and values",
            "per step",
            vec![
                series("return R", |r| r.return_mean),
                series("value V", |r| r.value_mean),
                series("std of R - V", |r| r.advantage_std),
                series("V on the probe", |r| r.probe_value_mean),
            ],
        ),
        panel(
            "Staleness of the applied gradients",
            "versions behind",
            vec![
                // Both are 0 in an interval that applied no gradient, which would read as
                // fresh gradients: only the rows with learning figures count.
                series("mean", |r| r.learning().map(|_| r.mean_staleness)),
                series("max", |r| {
                    r.learning()?;
                    r.max_staleness.map(|m| m as f64)
                }),
            ],
        ),
        panel(
            "Shared features (encoder, LSTM)",
            "share of units (0..1)",
            vec![
                series("encoder outputs at 0", |r| r.features_zero_share),
                series("LSTM outputs |h| > 0.95", |r| r.lstm_saturated_share),
                series("LSTM mean |h|", |r| r.hidden_abs_mean),
                series("LSTM mean |h| on the probe", |r| r.probe_hidden_abs_mean),
            ],
        ),
        panel(
            "Policy change on the probe",
            "KL between measurements (nats)",
            vec![series("KL", |r| r.probe_kl_mean)],
        ),
    ];
    let path = out.join("losses.png");
    let title = format!("Learning diagnostics of the training, {stage}");
    panel_chart(&path, &title, &charts, 4)?;
    Ok(path)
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
    let (generated, named): (Vec<_>, Vec<_>) = stages(runs)
        .into_iter()
        .partition(|(name, _)| stage_group(name) != name.as_str());
    if !generated.is_empty() {
        notes.push(format!(
            "runs.csv: {} generated stages, each driven a few times: no crash map or \
             exploration curve of their own",
            generated.len()
        ));
    }
    for (name, length_in_csv) in named {
        let stage = match load_stage(&name, config_stage) {
            Ok(stage) => stage,
            Err(err) => {
                notes.push(unknown_stage_note("runs.csv", &name, &err));
                continue;
            }
        };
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
    if exploration.is_empty() {
        return Ok(written);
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

/// Why a stage's geometry pictures are left out: rally cannot load it (a foreign game's).
fn unknown_stage_note(records: &str, name: &str, err: &PlotError) -> String {
    format!(
        "{records}: no crash map or exploration of stage {name:?}, not a stage rally can \
         load (a game of its own?): {err}"
    )
}

fn evaluations(run: &Path, out: &Path, notes: &mut Vec<String>) -> Result<Vec<PathBuf>, PlotError> {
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
        let stage = match Stage::load(&summary.stage) {
            Ok(stage) => stage,
            Err(err) => {
                let err = PlotError::Stage {
                    name: summary.stage.clone(),
                    message: err.to_string(),
                };
                let records = dir.join(files::EVAL_SUMMARY).display().to_string();
                notes.push(unknown_stage_note(&records, &summary.stage, &err));
                continue;
            }
        };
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

#[cfg(test)]
mod tests {
    use super::*;
    use rally_records::metrics::write_metrics;
    use rally_records::LearningFigures;

    /// A row of a run that has finished runs, at `env_steps`.
    fn row(env_steps: u64) -> MetricsRow {
        MetricsRow {
            uptime_s: env_steps as f64 / 100.0,
            env_steps,
            runs_total: 1,
            mean_distance_m: 50.0,
            mean_speed_kmh: 20.0,
            ..Default::default()
        }
    }

    fn losses_path(drawn: &Drawn) -> Option<&PathBuf> {
        drawn.written.iter().find(|p| p.ends_with("losses.png"))
    }

    #[test]
    fn learning_figures_give_a_losses_panel() {
        let dir = tempfile::tempdir().unwrap();
        let mut rows = Vec::new();
        for i in 0..30u64 {
            let mut r = row(100 * i);
            r.max_staleness = Some(i % 4);
            r.mean_staleness = (i % 4) as f64 / 2.0;
            // The first intervals applied no gradient: no figures there.
            if i >= 3 {
                r.set_learning(&LearningFigures {
                    policy_loss: -0.01 * i as f64,
                    // A non-finite value is left out of its line, not drawn.
                    value_loss: if i == 10 { f64::NAN } else { 1e4 / i as f64 },
                    entropy: 3.0,
                    entropy_rel: Some(1.0 - i as f64 / 60.0),
                    grad_norm_mean: 40.0,
                    grad_norm_max: 80.0 + i as f64,
                    clipped_share: 0.5,
                    return_mean: 2.0,
                    value_mean: 1.5,
                    advantage_std: 0.7,
                    // Never known in this run: its panel says so instead of drawing.
                    explained_variance: None,
                    features_zero_share: 0.4,
                    lstm_saturated_share: 0.01 * i as f64,
                    // The probe measured in every other interval only.
                    probe_kl_mean: (i % 2 == 0).then_some(1e-3),
                    ..Default::default()
                });
            }
            if i >= 3 {
                (r.update_norm_mean, r.update_norm_max) = (Some(0.5), Some(0.9));
                r.update_capped_share = Some(0.0);
            }
            rows.push(r);
        }
        write_metrics(&dir.path().join(files::METRICS), &rows).unwrap();
        let out = dir.path().join("plots");
        let drawn = draw_run_folder(dir.path(), &out, Some("coast")).unwrap();
        let path = losses_path(&drawn).expect("losses.png written");
        assert_eq!(path, &out.join("losses.png"));
        // 3 x 4 panels (11 drawn) of 640 x 440 under a 50 px title band.
        let img = image::open(path).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (2560, 1370));
        assert!(
            !drawn.notes.iter().any(|n| n.contains("learning")),
            "{:?}",
            drawn.notes
        );
    }

    #[test]
    fn old_metrics_get_a_note_instead_of_losses() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join(files::METRICS),
            "uptime_s,version,env_steps,updates_per_s,env_steps_per_s,bytes_per_update,\
             mean_staleness,actors_alive,dropped_total,runs_total,mean_distance_m,\
             mean_speed_kmh,hits_per_km,mean_reward\n\
             1.0,3,120,2.0,100.0,1000,0.5,1,0,1,30.0,18.0,0.000,0.100\n\
             2.0,6,240,2.0,100.0,1000,0.5,1,0,2,35.5,20.25,1.500,0.100\n",
        )
        .unwrap();
        let out = dir.path().join("plots");
        let drawn = draw_run_folder(dir.path(), &out, Some("coast")).unwrap();
        assert!(losses_path(&drawn).is_none() && !out.join("losses.png").exists());
        assert!(out.join("distance.png").is_file());
        let note = "metrics.csv: no learning diagnostics (written before they existed), \
                    no losses.png";
        assert!(drawn.notes.iter().any(|n| n == note), "{:?}", drawn.notes);
    }

    #[test]
    fn a_stage_rally_does_not_know_gets_curves_and_notes_but_no_crash_map() {
        let dir = tempfile::tempdir().unwrap();
        let rows: Vec<MetricsRow> = (0..5u64).map(|i| row(100 * i)).collect();
        write_metrics(&dir.path().join(files::METRICS), &rows).unwrap();
        let mut runs = rally_records::training::RunsCsv::open(dir.path()).unwrap();
        for i in 0..4u64 {
            runs.append(&TrainingRun {
                env_steps: 100 * i,
                stage: "tiny".into(),
                end_reason: "game_over".into(),
                total_reward: 1.5,
                ..Default::default()
            })
            .unwrap();
        }
        runs.flush().unwrap();
        let eval = dir.path().join("eval").join("CarRacing-v3-v7");
        let summary = EvalSummary {
            stage: "CarRacing-v3".into(),
            model: "mnih/discrete".into(),
            config: (),
            figures: Default::default(),
            runs: Vec::new(),
            segments: StageSegments::new(0.0),
        };
        summary.write(&eval).unwrap();
        let out = dir.path().join("plots");
        let drawn = draw_run_folder(dir.path(), &out, Some("")).unwrap();
        assert!(out.join("distance.png").is_file(), "{:?}", drawn.written);
        assert!(
            !drawn.written.iter().any(|p| {
                let name = p.to_string_lossy();
                name.contains("crashes") || name.contains("exploration")
            }),
            "{:?}",
            drawn.written
        );
        for stage in ["\"tiny\"", "\"CarRacing-v3\""] {
            assert!(
                drawn.notes.iter().any(|n| n.contains(stage)),
                "{stage}: {:?}",
                drawn.notes
            );
        }
    }
}

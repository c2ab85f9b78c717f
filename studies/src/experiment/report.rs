//! A comparison's report: `report.md` (a table per variant and stage) and its plots.

use super::{CompareOptions, Factor, Outcome};
use crate::StudyError;
use rally_cluster::ClusterError;
use rally_plot::{bar_chart, line_chart, Chart, Series};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

pub(super) fn write_report(
    factor_kind: Factor,
    options: &CompareOptions,
    dir: &Path,
    outcomes: &[Outcome],
) -> Result<PathBuf, StudyError> {
    let factor = factor_kind.name();
    let mut md = String::new();
    let _ = writeln!(md, "# Experiment: {factor}\n");
    let _ = writeln!(
        md,
        "Each variant trained for {} min{} on `{}` with seed {} and the same settings otherwise \
         (extra train flags: `{}`); evaluated over {} runs {}, sampling from the policy, runs capped \
         at {} game frames.\n",
        options.minutes,
        options
            .steps
            .map_or(String::new(), |s| format!(" or {s} env steps")),
        options.track,
        options.seed,
        options.train_args.join(" "),
        options.eval_runs,
        super::start_text(options.eval_start),
        options.eval_max_frames
    );
    let _ = writeln!(
        md,
        "| {factor} | stage | env steps trained | mean distance/run (m) | mean speed (km/h) | hits/km | crashes | exploration |"
    );
    let _ = writeln!(
        md,
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |"
    );
    for o in outcomes {
        let trained = o.curve.last().map_or(0.0, |c| c.0);
        for e in &o.evals {
            let f = &e.figures;
            let _ = writeln!(
                md,
                "| {} | {} | {trained:.0} | {:.1} | {:.1} | {} | {} | {:.1}% |",
                o.variant,
                e.stage,
                f.mean_distance_m,
                f.mean_speed_kmh,
                f.hits_per_km_text(2),
                f.crashes,
                f.exploration * 100.0
            );
        }
    }
    let bars: Vec<(String, f64)> = outcomes
        .iter()
        .filter_map(|o| {
            let e = o.evals.first()?;
            Some((o.variant.clone(), e.figures.mean_distance_m))
        })
        .collect();
    let first_stage = outcomes
        .iter()
        .find_map(|o| o.evals.first())
        .map_or(options.track.as_str(), |e| e.stage.as_str());
    bar_chart(
        &dir.join("eval-distance.png"),
        &format!("{factor}: evaluation on {first_stage}"),
        factor,
        "mean distance per run (m)",
        &bars,
    )?;
    training_curves(&mut md, dir, factor, outcomes)?;
    let _ = writeln!(md, "![evaluation distance](eval-distance.png)\n");
    run_folders(&mut md, outcomes);
    let path = dir.join("report.md");
    std::fs::write(&path, md).map_err(ClusterError::io("cannot write", &path))?;
    Ok(path)
}

/// Draws `training-speed.png` and `training-distance.png` (every variant's training curve) into
/// `dir` and links them from `md`; says so instead when no variant finished a training run.
pub(super) fn training_curves(
    md: &mut String,
    dir: &Path,
    study: &str,
    outcomes: &[Outcome],
) -> Result<(), StudyError> {
    // A variant too short to finish a run has no curve: say so rather than draw nothing.
    if outcomes.iter().all(|o| o.curve.is_empty()) {
        let _ = writeln!(
            md,
            "\nNo variant finished a training run: no training curves.\n"
        );
        return Ok(());
    }
    let curves = |y_label: &str, pick: fn(&(f64, f64, f64)) -> f64| Chart {
        title: format!("{study}: {y_label} during training (last 50 runs)"),
        x_label: "env steps".into(),
        y_label: y_label.into(),
        series: outcomes
            .iter()
            .map(|o| Series {
                label: o.variant.clone(),
                points: o.curve.iter().map(|c| (c.0, pick(c))).collect(),
                band: None,
            })
            .collect(),
    };
    line_chart(
        &dir.join("training-speed.png"),
        &curves("mean speed (km/h)", |c| c.1),
    )?;
    line_chart(
        &dir.join("training-distance.png"),
        &curves("mean distance per run (m)", |c| c.2),
    )?;
    let _ = writeln!(md, "\n![training speed](training-speed.png)\n");
    let _ = writeln!(md, "![training distance](training-distance.png)\n");
    Ok(())
}

/// Lists the variants' run folders in `md`.
pub(super) fn run_folders(md: &mut String, outcomes: &[Outcome]) {
    let _ = writeln!(md, "Run folders:");
    for o in outcomes {
        let _ = writeln!(md, "- {}: `{}`", o.variant, o.run_dir.display());
    }
}

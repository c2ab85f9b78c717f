//! The generalisation study's report: `report.md` (one row per driver and stage, with each
//! distance against the untrained network's and, on held-out stages, against the driver's own
//! on the training stages), `eval-distance.png` (distance per run per stage, one bar per
//! driver) and the training curves.

use super::report::{run_folders, training_curves};
use super::{CompareOptions, Console, Outcome};
use crate::StudyError;
use rally_cluster::ClusterError;
use rally_eval::EvalReport;
use rally_plot::grouped_bar_chart;
use rally_sim::Stage;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One driver's evaluations: a trained variant or a reference.
#[derive(Debug, Clone)]
pub(super) struct Driven {
    pub name: String,
    /// Env steps it trained for; `None` for the expert, which is not trained.
    pub env_steps: Option<f64>,
    /// One per stage evaluated on, in the study's order.
    pub evals: Vec<EvalReport>,
}

/// The drivers of the report: the trained variants, then the two references.
#[derive(Debug, Clone)]
pub(super) struct Drivers {
    pub variants: Vec<Driven>,
    /// The floor every distance is divided by ("x untrained").
    pub untrained: Driven,
    /// The ceiling.
    pub expert: Driven,
}

impl Drivers {
    /// Every driver, in the report's order.
    fn all(&self) -> impl Iterator<Item = &Driven> {
        self.variants.iter().chain([&self.untrained, &self.expert])
    }
}

/// One row of the table: one driver on one stage.
#[derive(Debug, Clone, PartialEq)]
struct Row<'a> {
    driver: &'a str,
    env_steps: Option<f64>,
    eval: &'a EvalReport,
    /// Distance per run over the untrained network's on the same stage.
    x_untrained: Option<f64>,
    /// On a held-out stage: distance per run over this driver's mean on the training stages.
    share_of_training: Option<f64>,
}

/// `value` over `reference`, when the reference is above 0.
fn ratio(value: f64, reference: f64) -> Option<f64> {
    (reference > 0.0).then(|| value / reference)
}

/// The mean of the distances per run on the training stages ([`Stage::TRAINING`]) among
/// `evals`; `None` when none of them is a training stage.
fn training_stage_distance(evals: &[EvalReport]) -> Option<f64> {
    let on_training: Vec<f64> = evals
        .iter()
        .filter(|e| Stage::TRAINING.contains(&e.stage.as_str()))
        .map(|e| e.figures.mean_distance_m)
        .collect();
    (!on_training.is_empty()).then(|| on_training.iter().sum::<f64>() / on_training.len() as f64)
}

/// The table's rows with their ratios.
fn rows(drivers: &Drivers) -> Vec<Row<'_>> {
    let untrained_on = |stage: &str| {
        drivers
            .untrained
            .evals
            .iter()
            .find(|e| e.stage == stage)
            .map(|e| e.figures.mean_distance_m)
    };
    let mut rows = Vec::new();
    for driven in drivers.all() {
        let training = training_stage_distance(&driven.evals);
        for eval in &driven.evals {
            let distance = eval.figures.mean_distance_m;
            let held_out = Stage::HELD_OUT.contains(&eval.stage.as_str());
            rows.push(Row {
                driver: &driven.name,
                env_steps: driven.env_steps,
                eval,
                x_untrained: untrained_on(&eval.stage).and_then(|u| ratio(distance, u)),
                share_of_training: training
                    .filter(|_| held_out)
                    .and_then(|t| ratio(distance, t)),
            });
        }
    }
    rows
}

/// The markdown table of [`rows`].
fn table(drivers: &Drivers) -> String {
    let mut md = String::from(
        "| driver | stage | env steps trained | mean distance/run (m) | mean speed (km/h) | \
         hits/km | crashes | x untrained | share of training-stage distance |\n\
         | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n",
    );
    let or_dash = |value: Option<String>| value.unwrap_or_else(|| "-".into());
    for row in rows(drivers) {
        let f = &row.eval.figures;
        let _ = writeln!(
            md,
            "| {} | {} | {} | {:.1} | {:.1} | {} | {} | {} | {} |",
            row.driver,
            row.eval.stage,
            or_dash(row.env_steps.map(|s| format!("{s:.0}"))),
            f.mean_distance_m,
            f.mean_speed_kmh,
            f.hits_per_km_text(2),
            f.crashes,
            or_dash(row.x_untrained.map(|x| format!("{x:.2}"))),
            or_dash(row.share_of_training.map(|s| format!("{:.0}%", s * 100.0))),
        );
    }
    md
}

/// Writes the report and its pictures into `dir`; returns the report's path. `outcomes` are
/// the trained variants (for their training curves and run folders).
pub(super) fn write_report(
    options: &CompareOptions,
    dir: &Path,
    outcomes: &[Outcome],
    drivers: &Drivers,
    console: &mut dyn Console,
) -> Result<PathBuf, StudyError> {
    let mut md = String::from("# Experiment: generalisation\n\n");
    let _ = writeln!(
        md,
        "Each variant is what `rally train --track` trained on: `coast` alone, `training` (the \
         training stages {}) or `generated` (a fresh generated stage per run from a seeded pool), \
         for {} min{} with seed {} and the same settings otherwise (extra train flags: {}). \
         Every driver, the untrained network of the variants' architecture and the expert \
         driver included, was evaluated over {} runs per stage {}, the \
         networks sampling from their policy, runs capped at {} game frames. Held out: {}.\n",
        Stage::TRAINING.join(", "),
        options.minutes,
        options
            .steps
            .map_or(String::new(), |s| format!(" or {s} env steps")),
        options.seed,
        if options.train_args.is_empty() {
            "none".to_string()
        } else {
            format!("`{}`", options.train_args.join(" "))
        },
        options.eval_runs,
        super::start_text(options.eval_start),
        options.eval_max_frames,
        Stage::HELD_OUT.join(", "),
    );
    let table = table(drivers);
    md.push_str(&table);
    let _ = writeln!(
        md,
        "\n*x untrained*: distance per run over the untrained network's on the same stage. \
         *share of training-stage distance* (held-out stages only): distance per run over the \
         same driver's mean distance per run on the training stages evaluated.\n"
    );
    console.line(table.trim_end());

    let stages: Vec<String> = drivers
        .untrained
        .evals
        .iter()
        .map(|e| e.stage.clone())
        .collect();
    let series: Vec<(String, Vec<f64>)> = drivers
        .all()
        .map(|d| {
            let distances = d.evals.iter().map(|e| e.figures.mean_distance_m).collect();
            (d.name.clone(), distances)
        })
        .collect();
    grouped_bar_chart(
        &dir.join("eval-distance.png"),
        "generalisation: distance per run on each stage",
        "stage",
        "mean distance per run (m)",
        &stages,
        &series,
    )?;
    let _ = writeln!(md, "![distance per run per stage](eval-distance.png)");
    training_curves(&mut md, dir, "generalisation", outcomes)?;
    run_folders(&mut md, outcomes);
    let _ = writeln!(
        md,
        "\nThe references' evaluations are under `references/untrained/` and \
         `references/expert/`."
    );
    let path = dir.join("report.md");
    std::fs::write(&path, md).map_err(ClusterError::io("cannot write", &path))?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rally_eval::EvalConfig;
    use rally_records::{EvalFigures, StageSegments};

    fn eval(stage: &str, mean_distance_m: f64) -> EvalReport {
        EvalReport {
            stage: stage.into(),
            model: "test".into(),
            config: EvalConfig::default(),
            figures: EvalFigures {
                runs: 2,
                mean_distance_m,
                mean_speed_kmh: 30.0,
                hits_per_km: Some(1.5),
                ..EvalFigures::default()
            },
            runs: Vec::new(),
            segments: StageSegments::new(1000.0),
        }
    }

    fn driven(name: &str, distances: [f64; 3]) -> Driven {
        Driven {
            name: name.into(),
            env_steps: Some(1000.0),
            evals: ["coast", "mountain", "forest"]
                .iter()
                .zip(distances)
                .map(|(stage, d)| eval(stage, d))
                .collect(),
        }
    }

    #[test]
    fn ratios_divide_by_the_untrained_and_by_the_training_stages() {
        let drivers = Drivers {
            variants: vec![driven("training", [300.0, 100.0, 100.0])],
            untrained: driven("untrained", [50.0, 0.0, 25.0]),
            expert: Driven {
                env_steps: None,
                ..driven("expert", [2000.0, 1000.0, 1200.0])
            },
        };
        let rows = rows(&drivers);
        assert_eq!(rows.len(), 9);
        let row = |driver: &str, stage: &str| {
            rows.iter()
                .find(|r| r.driver == driver && r.eval.stage == stage)
                .unwrap()
        };
        assert_eq!(row("training", "coast").x_untrained, Some(6.0));
        // The untrained network drove nothing on mountain: no ratio rather than infinity.
        assert_eq!(row("training", "mountain").x_untrained, None);
        assert_eq!(row("training", "forest").x_untrained, Some(4.0));
        // Forest is held out: 100 m over the mean of coast and mountain, (300 + 100) / 2.
        assert_eq!(row("training", "forest").share_of_training, Some(0.5));
        assert_eq!(row("training", "coast").share_of_training, None);
        assert_eq!(row("expert", "forest").share_of_training, Some(0.8));
        assert_eq!(row("untrained", "forest").x_untrained, Some(1.0));
        assert_eq!(row("untrained", "forest").share_of_training, Some(1.0));

        let table = table(&drivers);
        assert!(
            table.contains("| training | forest | 1000 | 100.0 | 30.0 | 1.50 | 0 | 4.00 | 50% |"),
            "{table}"
        );
        assert!(
            table.contains("| expert | coast | - | 2000.0 | 30.0 | 1.50 | 0 | 40.00 | - |"),
            "{table}"
        );
        assert!(table.contains("| training | mountain | 1000 | 100.0 | 30.0 | 1.50 | 0 | - | - |"));
    }

    #[test]
    fn no_training_stage_evaluated_gives_no_share() {
        let held_out_only = [eval("desert", 10.0), eval("forest", 20.0)];
        assert_eq!(training_stage_distance(&held_out_only), None);
        assert_eq!(
            training_stage_distance(&[eval("snow", 10.0), eval("coast", 30.0)]),
            Some(20.0)
        );
    }
}

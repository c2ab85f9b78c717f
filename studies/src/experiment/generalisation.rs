//! The generalisation study (issue 14): trains with the same budget on coast only, on the
//! paper's three training stages and on generated stages ([`Factor::Track`]'s variants, as
//! [`super::compare`] trains any factor's), evaluates each policy on the training and the
//! held-out stages, and reads the figures against two references evaluated the same way: the
//! untrained network (the floor) and the expert driver (the ceiling).

use super::generalisation_report::{write_report, Driven, Drivers};
use super::{evaluate_on_tracks, CompareOptions, Console, Driver, Factor, Study};
use crate::policy::{load_policy, trained_action_repeat};
use crate::StudyError;
use rally_eval::EvalConfig;
use rally_sim::Stage;
use std::path::PathBuf;

/// The stages every driver is evaluated on unless told otherwise: the training stages, then
/// the held-out ones.
pub fn default_eval_tracks() -> Vec<String> {
    Stage::TRAINING
        .iter()
        .chain(Stage::HELD_OUT.iter())
        .map(|s| s.to_string())
        .collect()
}

/// Runs the study; returns the report's path. `options.track` is not used (the variants are
/// the stages trained on); `options.eval_tracks` are the stages evaluated on.
pub fn generalisation(
    options: &CompareOptions,
    console: &mut dyn Console,
) -> Result<PathBuf, StudyError> {
    let study = Study::start(Factor::Track, options, console)?;
    let outcomes = study.train_and_evaluate(options, console)?;
    let references = study.dir.join("references");

    // The floor: a fresh network of the trained ones' architecture, acting as they were
    // trained to (the same action repeat).
    let first = outcomes
        .first()
        .ok_or_else(|| StudyError::Config("no variant to train".into()))?;
    let untrained = load_policy(&first.run_dir, true, options.seed)?;
    let untrained_config = EvalConfig {
        action_repeat: trained_action_repeat(&untrained.file)?,
        ..study.eval_config.clone()
    };
    let untrained_dir = references.join("untrained");
    let untrained_evals = evaluate_on_tracks(
        console,
        Driver::Policy(&untrained.model),
        "the untrained network",
        &study.eval_tracks,
        &untrained_config,
        |track| untrained_dir.join(track),
    )?;

    // The ceiling: the expert, from the same starts with the same seed and run cap.
    let expert_dir = references.join("expert");
    let expert_evals = evaluate_on_tracks(
        console,
        Driver::Expert,
        "the expert driver",
        &study.eval_tracks,
        &study.eval_config,
        |track| expert_dir.join(track),
    )?;

    let drivers = Drivers {
        variants: outcomes
            .iter()
            .map(|o| Driven {
                name: o.variant.clone(),
                env_steps: Some(o.curve.last().map_or(0.0, |c| c.0)),
                evals: o.evals.clone(),
            })
            .collect(),
        untrained: Driven {
            name: "untrained".into(),
            env_steps: Some(0.0),
            evals: untrained_evals,
        },
        expert: Driven {
            name: "expert".into(),
            env_steps: None,
            evals: expert_evals,
        },
    };
    write_report(options, &study.dir, &outcomes, &drivers, console)
}

//! `rally evaluator`: the evaluator service alone (for a cluster across machines): every few
//! minutes it drives the learner's newest policy on the held-out and training stages and writes
//! eval.csv, TensorBoard eval/*, checkpoints/best.safetensors and a GIF into its run folder.

use super::shared::{BusArgs, ModelArgs};
use crate::say;
use anyhow::{Context, Result};
use clap::Args as ClapArgs;
use rally_bus::zenoh::Wait;
use rally_cluster::signals::shutdown_on_signals;
use rally_evaluator::Evaluator;
use std::path::PathBuf;

#[derive(ClapArgs, Debug)]
pub struct Args {
    /// TOML config file (the run's: its model, training stages and action repeat); flags
    /// override its values.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub bus: BusArgs,
    #[command(flatten)]
    pub model: ModelArgs,
    /// The run's training stages, also evaluated (config: actor.stage).
    #[arg(long, value_name = "SPEC")]
    pub track: Option<String>,
    /// Game frames each action is held for, as the run trains (config: actor.action_repeat).
    #[arg(long, value_name = "FRAMES", value_parser = super::values::at_least_one_u32, allow_negative_numbers = true)]
    pub action_repeat: Option<u32>,
    /// Run folder the records go to (the learner's, when they share a disk).
    #[arg(long, value_name = "DIR")]
    pub run_dir: PathBuf,
    /// Minutes between evaluations (config: evaluator.every_minutes).
    #[arg(long, value_name = "MINUTES")]
    pub every_minutes: Option<f64>,
    /// Held-out stages, a comma list of names, stage files or generated:SEED (config:
    /// evaluator.held_out; default desert,forest).
    #[arg(long, value_name = "STAGES", value_delimiter = ',')]
    pub held_out: Vec<String>,
}

pub fn run(args: Args) -> Result<()> {
    let mut overrides = args.bus.overrides();
    args.model.add_to(&mut overrides);
    overrides
        .set("actor.stage", args.track.as_ref())
        .set("actor.action_repeat", args.action_repeat)
        .set("evaluator.every_minutes", args.every_minutes)
        .set(
            "evaluator.held_out",
            Some(&args.held_out).filter(|h| !h.is_empty()),
        );
    let config = rally_cluster::RunConfig::resolve(args.config.as_deref(), &overrides)?;
    config.validate()?;
    let keys = config.keys()?;
    std::fs::create_dir_all(&args.run_dir)
        .with_context(|| format!("cannot create the run folder {}", args.run_dir.display()))?;
    let log_path = args.run_dir.join("evaluator.log");
    crate::logging::also_to_file(&log_path)
        .with_context(|| format!("cannot open {}", log_path.display()))?;
    // One thread for the network, so the evaluator's share of the CPU is what it rests for.
    tch::set_num_threads(1);
    let mut evaluator = Evaluator::new(
        &config.model,
        &config.evaluator,
        &config.actor.stage,
        config.actor.action_repeat,
        &args.run_dir,
    )?;
    let shutdown = shutdown_on_signals()?;
    let session = config.bus.open().context("cannot join the bus")?;
    say!(
        "evaluator of run {}: every {} min on {}, {} runs each ({} frames, seed {}, from random checkpoints, {}), at most {:.0}% of one core; records in {}",
        config.run,
        config.evaluator.every_minutes,
        evaluator.stage_names().join(", "),
        config.evaluator.runs,
        config.evaluator.max_frames,
        config.evaluator.seed,
        if config.evaluator.greedy { "greedy" } else { "sampling the policy" },
        config.evaluator.cpu_share * 100.0,
        args.run_dir.display()
    );
    let report = rally_evaluator::run(&session, &keys, &mut evaluator, &shutdown, |e| {
        say!("{}", e.status.line())
    })?;
    if let Err(err) = session.close().wait() {
        tracing::warn!("closing the zenoh session: {err}");
    }
    let best = report.best.map_or_else(
        || "no best checkpoint yet".to_string(),
        |b| format!("best v{} ({:.0} m/run held out)", b.version, b.score_m),
    );
    say!(
        "evaluator stopped after {} evaluations ({} weights refused); {best}",
        report.evaluations,
        report.refused
    );
    Ok(())
}

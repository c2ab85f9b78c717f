//! `rally learner`: the learner service alone (for a cluster across machines).

use super::shared::CommonArgs;
use anyhow::{Context, Result};
use clap::Args as ClapArgs;
use rally_bus::zenoh::Wait;
use rally_cluster::signals::shutdown_on_signals;
use std::path::PathBuf;

#[derive(ClapArgs, Debug)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Run folder: checkpoints, metrics, TensorBoard events (resumes from its latest checkpoint).
    #[arg(long, value_name = "DIR")]
    pub run_dir: PathBuf,
    /// Drop gradients computed on weights more than this many versions old.
    #[arg(long)]
    pub max_staleness: Option<u64>,
    /// Minutes between checkpoints (0: only at shutdown).
    #[arg(long)]
    pub checkpoint_minutes: Option<f64>,
    /// Environment steps of the whole run: the learning rate falls linearly to 0 over them.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub steps: Option<u64>,
}

pub fn run(args: Args) -> Result<()> {
    let mut overrides = args.common.overrides();
    overrides
        .set("learner.max_staleness", args.max_staleness)
        .set("learner.checkpoint_minutes", args.checkpoint_minutes)
        .set("train.steps", args.steps);
    let mut config = rally_cluster::RunConfig::resolve(args.common.config.as_deref(), &overrides)?;
    config.optimizer.anneal_env_steps = config.train.steps.unwrap_or(0);
    config.validate()?;
    let keys = config.keys()?;
    std::fs::create_dir_all(&args.run_dir)
        .with_context(|| format!("cannot create the run folder {}", args.run_dir.display()))?;
    let config_path = args.run_dir.join("config.toml");
    if !config_path.exists() {
        config.save(&config_path)?;
    }
    let log_path = args.run_dir.join("learner.log");
    crate::logging::also_to_file(&log_path)
        .with_context(|| format!("cannot open {}", log_path.display()))?;

    let shutdown = shutdown_on_signals()?;
    let session = config.bus.open().context("cannot join the bus")?;
    tracing::info!(
        run = keys.prefix(),
        listen = ?config.bus.listen,
        connect = ?config.bus.connect,
        "learner on the bus; run folder {}",
        args.run_dir.display()
    );
    let report = rally_learner::run(
        &session,
        &keys,
        &config.model,
        &config.optimizer,
        &config.learner,
        &args.run_dir,
        &shutdown,
    )?;
    // A graceful close sends what is still queued (the final weights) before the process ends.
    if let Err(err) = session.close().wait() {
        tracing::warn!("closing the zenoh session: {err}");
    }
    println!(
        "learner stopped at version {} ({} updates applied, {} received, dropped {:?}); checkpoint {}",
        report.version,
        report.updates_applied,
        report.gradients_received,
        report.dropped,
        report
            .checkpoint
            .as_deref()
            .map(|p| p.display().to_string())
            .unwrap_or_default()
    );
    Ok(())
}

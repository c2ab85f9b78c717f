//! `rally learner`: the learner service alone (for a cluster across machines).

use super::shared::{positive_minutes, BusArgs, ModelArgs};
use crate::say;
use anyhow::{Context, Result};
use clap::Args as ClapArgs;
use rally_agent::DeviceChoice;
use rally_bus::zenoh::Wait;
use rally_cluster::signals::shutdown_on_signals;
use std::path::PathBuf;

#[derive(ClapArgs, Debug)]
pub struct Args {
    /// TOML config file (see docs/training.md); flags override its values.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub bus: BusArgs,
    #[command(flatten)]
    pub model: ModelArgs,
    /// Seed of a fresh run's initial network.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Where the shared network runs: auto (CUDA when libtorch sees it), cpu or cuda.
    #[arg(long)]
    pub device: Option<DeviceChoice>,
    /// Run folder: checkpoints, metrics, TensorBoard events (resumes from its latest checkpoint).
    #[arg(long, value_name = "DIR")]
    pub run_dir: PathBuf,
    /// Drop gradients computed on weights more than this many versions old.
    #[arg(long)]
    pub max_staleness: Option<u64>,
    /// Minutes between checkpoints (0: only at shutdown).
    #[arg(long)]
    pub checkpoint_minutes: Option<f64>,
    /// Stop after this many environment steps (decisions) in total (also the learning-rate
    /// horizon).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub steps: Option<u64>,
    /// Stop after this many minutes of training, the run's sessions together (default: the
    /// config's train.minutes, else 30 when no budget is set; also the learning-rate horizon).
    #[arg(long, value_parser = positive_minutes, allow_negative_numbers = true)]
    pub minutes: Option<f64>,
    /// No budget: serve until stopped, at the constant starting learning rate.
    #[arg(long, conflicts_with_all = ["steps", "minutes"])]
    pub forever: bool,
}

pub fn run(args: Args) -> Result<()> {
    let mut overrides = args.bus.overrides();
    args.model.add_to(&mut overrides);
    overrides
        .set("learner.seed", args.seed)
        .set("learner.device", args.device)
        .set("learner.max_staleness", args.max_staleness)
        .set("learner.checkpoint_minutes", args.checkpoint_minutes);
    let mut config = rally_cluster::RunConfig::resolve(args.config.as_deref(), &overrides)?;
    if args.steps.is_some() || args.minutes.is_some() || args.forever {
        // A budget given here replaces the file's whole budget, as in `rally train`.
        config.train = rally_cluster::TrainLimits {
            steps: args.steps,
            minutes: args.minutes,
            forever: args.forever,
        };
    }
    config.apply_budget();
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

    say!("{}", config.budget_line());
    // A run whose budget is spent says so rather than starting and stopping at once.
    let at = rally_cluster::local::resume_point(&args.run_dir, &config)?;
    if at.version > 0 {
        say!(
            "resuming at version {}, {} env steps, after {:.1} min of training",
            at.version,
            at.env_steps,
            at.train_ms as f64 / 60_000.0
        );
    }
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
    say!(
        "learner {} at version {} ({} updates applied, {} received, dropped {:?}); checkpoint {}",
        if report.budget_spent {
            "stopped (budget spent)"
        } else {
            "stopped"
        },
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

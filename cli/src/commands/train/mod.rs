//! `rally train`: the embedded local cluster (`rally_cluster::local`): a learner, an actor with
//! N workers and N game servers in one process (or the game servers `--game` names), writing a
//! run folder; this prints its progress (`progress`: the bar and the lines above it).

mod progress;

use super::shared::{positive_minutes, CommonArgs};
use crate::say;
use anyhow::{Context, Result};
use clap::Args as ClapArgs;
use progress::Progress;
use rally_cluster::config::DEFAULT_BUDGET_MINUTES;
use rally_cluster::local::{self, status_line, TrainRequest};
use rally_cluster::signals::shutdown_on_signals;
use std::path::PathBuf;

#[derive(ClapArgs, Debug)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Run folder name under --runs-dir (default: <track>-<UTC timestamp>); also the bus run name.
    #[arg(long)]
    pub name: Option<String>,
    /// Where run folders go.
    #[arg(long, default_value = "runs", value_name = "DIR")]
    pub runs_dir: PathBuf,
    /// Continue the run --name (default: the newest run folder) from its latest checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Stop after this many environment steps (decisions) in total (also the learning-rate
    /// horizon).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub steps: Option<u64>,
    /// Stop after this many minutes of training, the run's sessions together (default: 30
    /// when neither --minutes nor --steps is given; also the learning-rate horizon).
    #[arg(long, value_parser = positive_minutes, allow_negative_numbers = true)]
    pub minutes: Option<f64>,
    /// No budget: train until Ctrl-C, at the constant starting learning rate.
    #[arg(long, conflicts_with_all = ["steps", "minutes"])]
    pub forever: bool,
    /// Workers (and local game servers).
    #[arg(long, value_parser = super::values::at_least_one, allow_negative_numbers = true)]
    pub workers: Option<usize>,
    /// Train on this game server instead of starting rally's (repeatable; the games spread
    /// over them): any server of the rally.game.v1 protocol, e.g. `python -m rally_gym.serve`.
    /// --track then defaults to empty (each server's default stage) and is not checked here;
    /// use --reward game for a game's own reward. Each must accept a connection within 10 s,
    /// or training does not start.
    #[arg(long = "game", value_name = "HOST:PORT")]
    pub games: Vec<String>,
    /// No evaluation during training (by default an evaluator drives the newest policy on
    /// the held-out and training stages every [evaluator] every_minutes; docs/evaluation.md).
    #[arg(long)]
    pub no_eval: bool,
    /// No progress bar; a status line every 10 s instead.
    #[arg(long)]
    pub no_progress: bool,
}

pub fn run(args: Args) -> Result<()> {
    let mut overrides = args.common.overrides();
    overrides.set("evaluator.enabled", args.no_eval.then_some(false));
    let request = TrainRequest {
        config_file: args.common.config.clone(),
        overrides,
        name: args.name.clone(),
        runs_dir: args.runs_dir.clone(),
        resume: args.resume,
        steps: args.steps,
        minutes: args.minutes,
        forever: args.forever,
        workers: args.workers,
        games: args.games.clone(),
    };
    let prepared = local::prepare_run(&request)?;
    let log_path = prepared.run_dir.join("train.log");
    crate::logging::also_to_file(&log_path)
        .with_context(|| format!("cannot open {}", log_path.display()))?;
    let default_budget = args.steps.is_none() && args.minutes.is_none() && !args.forever;
    let train = &prepared.config.train;
    let note =
        if default_budget && train.minutes == Some(DEFAULT_BUDGET_MINUTES) && train.steps.is_none()
        {
            " (the default; --minutes, --steps or --forever to change)"
        } else {
            ""
        };
    say!("{}{note}", prepared.config.budget_line());
    if let Some(at) = prepared.resumed.filter(|at| at.version > 0) {
        say!(
            "resuming {} at version {}, {} env steps, after {:.1} min of training",
            prepared.run_dir.display(),
            at.version,
            at.env_steps,
            at.train_ms as f64 / 60_000.0
        );
    }
    let shutdown = shutdown_on_signals()?;
    let earlier_s = prepared
        .resumed
        .map_or(0.0, |at| at.train_ms as f64 / 1000.0);
    let mut progress = Progress::new(&prepared.config.train, earlier_s, args.no_progress);
    let report = local::train(prepared, &shutdown, &mut progress)?;
    progress.bar.finish_and_clear();
    say!("{}", report.end_line());
    say!("{}", report.bus_line());
    if let Some(status) = &report.last_status {
        say!("last status: {}", status_line(status));
    }
    if let Some(best) = progress.last_eval.as_ref().and_then(|e| e.best.as_ref()) {
        say!(
            "best checkpoint {}: v{} ({:.0} m/run on the held-out stages; eval.csv has every evaluation)",
            report.run_dir.join(rally_evaluator::BEST_CHECKPOINT).display(),
            best.version,
            best.score_m
        );
    }
    say!(
        "run folder {} (config.toml, checkpoints/, metrics.csv, tensorboard/, train.log); continue with: rally train --resume --name {}",
        report.run_dir.display(),
        report.run
    );
    Ok(())
}

//! `rally train`: the embedded local cluster (`rally_cluster::local`): a learner, an actor with
//! N workers and N game servers in one process (or the game servers `--game` names), writing a
//! run folder; this prints its progress.

use super::shared::{positive_minutes, CommonArgs};
use anyhow::{Context, Result};
use clap::Args as ClapArgs;
use indicatif::{ProgressBar, ProgressStyle};
use rally_bus::Status;
use rally_cluster::local::{self, status_line, Started, TrainObserver, TrainRequest};
use rally_cluster::signals::shutdown_on_signals;
use std::path::PathBuf;
use std::time::{Duration, Instant};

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
    /// Stop after this many environment steps in total (also the learning-rate horizon).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub steps: Option<u64>,
    /// Stop after this many minutes (a positive number).
    #[arg(long, value_parser = positive_minutes, allow_negative_numbers = true)]
    pub minutes: Option<f64>,
    /// Workers (and local game servers).
    #[arg(long)]
    pub workers: Option<usize>,
    /// Train on this game server instead of starting rally's (repeatable; the games spread
    /// over them): any server of the rally.game.v1 protocol, e.g. `python -m rally_gym.serve`.
    /// --track then defaults to empty (each server's default stage) and is not checked here;
    /// use --reward game for a game's own reward.
    #[arg(long = "game", value_name = "HOST:PORT")]
    pub games: Vec<String>,
    /// No progress bar; a status line every 10 s instead.
    #[arg(long)]
    pub no_progress: bool,
}

pub fn run(args: Args) -> Result<()> {
    let request = TrainRequest {
        config_file: args.common.config.clone(),
        overrides: args.common.overrides(),
        name: args.name.clone(),
        runs_dir: args.runs_dir.clone(),
        resume: args.resume,
        steps: args.steps,
        minutes: args.minutes,
        workers: args.workers,
        games: args.games.clone(),
    };
    let prepared = local::prepare_run(&request)?;
    let log_path = prepared.run_dir.join("train.log");
    crate::logging::also_to_file(&log_path)
        .with_context(|| format!("cannot open {}", log_path.display()))?;
    let shutdown = shutdown_on_signals()?;
    let mut progress = Progress::new(prepared.config.train.steps, args.no_progress);
    let report = local::train(prepared, &shutdown, &mut progress)?;
    progress.bar.finish_and_clear();
    println!("{}", report.end_line());
    println!("{}", report.bus_line());
    if let Some(status) = &report.last_status {
        println!("last status: {}", status_line(status));
    }
    println!(
        "run folder {} (config.toml, checkpoints/, metrics.csv, tensorboard/, train.log); continue with: rally train --resume --name {}",
        report.run_dir.display(),
        report.run
    );
    Ok(())
}

/// The progress bar (or, hidden, a status line every 10 s).
struct Progress {
    bar: ProgressBar,
    last_line: Instant,
}

impl Progress {
    fn new(steps: Option<u64>, hidden: bool) -> Progress {
        let bar = if hidden {
            ProgressBar::hidden()
        } else {
            let (bar, template) = match steps {
                Some(steps) => (
                    ProgressBar::new(steps),
                    "[{elapsed_precise}] {bar:25} {human_pos}/{human_len} steps | {msg}",
                ),
                None => (
                    ProgressBar::new_spinner(),
                    "[{elapsed_precise}] {spinner} {human_pos} steps | {msg}",
                ),
            };
            if let Ok(style) = ProgressStyle::with_template(template) {
                bar.set_style(style);
            }
            bar.enable_steady_tick(Duration::from_millis(250));
            bar.set_message("waiting for the first status...");
            bar
        };
        Progress {
            bar,
            last_line: Instant::now(),
        }
    }
}

impl TrainObserver for Progress {
    fn started(&mut self, started: &Started) {
        println!("training; run folder {}", started.run_dir.display());
        println!(
            "bus: learner at {0}; watch it with `rally monitor --run {1} --connect {0}`",
            started.learner_endpoint, started.run
        );
    }

    fn status(&mut self, status: &Status) {
        self.bar.set_position(status.env_steps);
        self.bar.set_message(status_line(status));
        if self.bar.is_hidden() && self.last_line.elapsed() >= Duration::from_secs(10) {
            eprintln!("{} steps | {}", status.env_steps, status_line(status));
            self.last_line = Instant::now();
        }
    }
}

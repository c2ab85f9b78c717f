//! `rally`: one binary for everything a user does with the project: train (an embedded local
//! cluster), run a learner, an actor or a game server alone, drive, evaluate, plot.

mod commands;
#[cfg(test)]
mod doc_commands;
mod logging;
mod output;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "rally",
    version,
    about = "End-to-end race driving with distributed A3C (after Jaritz et al. 2018)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Checks the installation: libtorch version, CUDA, threads.
    Doctor(commands::doctor::Args),
    /// Trains on one machine: a learner, an actor with N workers and N game servers.
    Train(commands::train::Args),
    /// Runs the learner service alone (shared network, RMSProp, weights on the bus).
    Learner(commands::learner::Args),
    /// Runs an actor service alone (workers driving games, gradients on the bus).
    Actor(commands::actor::Args),
    /// Runs the evaluator service alone (the newest policy on held-out stages, every few minutes).
    Evaluator(commands::evaluator::Args),
    /// Lists the stages or draws a top-down map of one.
    Track(commands::track::Args),
    /// Drives one run of a stage (the expert driver), optionally recorded as a GIF.
    Drive(commands::drive::Args),
    /// Drives a checkpoint's policy on a stage: speed, distance per run, hits per km, crashes.
    Eval(commands::eval::Args),
    /// Draws a run folder's pictures: training curves, crash maps, exploration, rewards.
    Plot(commands::plot::Args),
    /// Shows what a policy looks at along one run (guided backpropagation pictures).
    Explain(commands::explain::Args),
    /// Runs a policy open-loop on a folder of images: predictions.csv and a contact sheet.
    Predict(commands::predict::Args),
    /// Trains and compares variants of one factor, or sweeps speed caps (the paper's studies).
    Experiment(commands::experiment::Args),
    /// Measures the compute limit of training on this machine.
    Bench(commands::bench::Args),
    /// Prints the learner's live status from the bus.
    Monitor(commands::monitor::Args),
    /// Serves one rally game over TCP for actors (the game bridge).
    Game(commands::game::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    logging::init(cli.command.terminal());
    let result = match cli.command {
        Command::Doctor(args) => commands::doctor::run(args),
        Command::Track(args) => commands::track::run(args),
        Command::Drive(args) => commands::drive::run(args),
        Command::Train(args) => commands::train::run(args),
        Command::Learner(args) => commands::learner::run(args),
        Command::Actor(args) => commands::actor::run(args),
        Command::Evaluator(args) => commands::evaluator::run(args),
        Command::Eval(args) => commands::eval::run(args),
        Command::Plot(args) => commands::plot::run(args),
        Command::Explain(args) => commands::explain::run(args),
        Command::Predict(args) => commands::predict::run(args),
        Command::Bench(args) => commands::bench::run(args),
        Command::Experiment(args) => commands::experiment::run(args),
        Command::Monitor(args) => commands::monitor::run(args),
        Command::Game(args) => commands::game::run(args),
    };
    match (result, output::finish()) {
        (Ok(()), None) => ExitCode::SUCCESS,
        (Ok(()), Some(stdout)) => {
            eprintln!("{stdout}");
            ExitCode::FAILURE
        }
        (Err(err), _) => {
            logging::print_error(&err);
            ExitCode::FAILURE
        }
    }
}

impl Command {
    /// Who reads the terminal's log: the services run alone log there (their stderr is their
    /// log); every other command shows a person its own output and only warnings.
    ///
    /// SIGPIPE stays ignored (Rust's default) for every command: zenoh and the game bridge
    /// need that (with the default action a write to a peer that has just closed its
    /// connection kills the process), and stdout goes through `say!`, which ends quietly
    /// when the reader has gone.
    fn terminal(&self) -> logging::Terminal {
        match self {
            Command::Learner(_) | Command::Actor(_) | Command::Evaluator(_) | Command::Game(_) => {
                logging::Terminal::Log
            }
            _ => logging::Terminal::Quiet,
        }
    }
}

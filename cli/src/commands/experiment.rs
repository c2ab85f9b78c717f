//! `rally experiment`: the paper's comparative evaluations as one command
//! (`rally_cluster::experiment`): trains each variant of one factor, evaluates them the same
//! way and writes a report; `speed-limit` sweeps speed caps over a trained policy.

use super::printer::Printer;
use super::shared::positive_minutes;
use anyhow::{Context, Result};
use clap::{Args as ClapArgs, Subcommand};
use rally_cluster::experiment::speed_limit::{speed_limit, SpeedLimitOptions};
use rally_cluster::experiment::{compare, CompareOptions, Factor};
use std::path::PathBuf;

#[derive(ClapArgs, Debug)]
pub struct Args {
    #[command(subcommand)]
    pub study: Study,
}

#[derive(Subcommand, Debug)]
pub enum Study {
    /// Trains and compares the encoders: paper vs mnih.
    Encoder(CompareArgs),
    /// Trains and compares the rewards: mnih, ours, ours-margin, ours-sigmoid.
    Reward(CompareArgs),
    /// Trains and compares where runs restart: start vs random-checkpoint.
    Respawn(CompareArgs),
    /// Trains and compares the policy heads: discrete (32 classes) vs continuous.
    Control(CompareArgs),
    /// Trains and compares the gradients' precision on the bus: bf16 vs f32.
    GradDtype(CompareArgs),
    /// Hits per km against speed caps (and design speeds) for one trained policy, per stage.
    SpeedLimit(SpeedLimitArgs),
}

#[derive(ClapArgs, Debug)]
pub struct CompareArgs {
    /// Training budget of each variant, minutes.
    #[arg(long, default_value_t = 10.0, value_parser = positive_minutes, allow_negative_numbers = true)]
    pub minutes: f64,
    /// Or a budget in env steps (whichever comes first).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub steps: Option<u64>,
    /// Stage trained and evaluated on.
    #[arg(long, default_value = "coast")]
    pub track: String,
    /// Also evaluate on these stages (e.g. held-out ones), comma-separated.
    #[arg(long, value_delimiter = ',')]
    pub eval_tracks: Vec<String>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Evaluation runs per variant and stage.
    #[arg(long, default_value_t = 10)]
    pub eval_runs: usize,
    /// Evaluation runs end after this many steps (0: the game's own limit).
    #[arg(long, default_value_t = 3000)]
    pub eval_max_steps: u32,
    /// Only these variants (comma-separated), e.g. `ours,mnih`.
    #[arg(long, value_delimiter = ',')]
    pub variants: Vec<String>,
    /// Where the experiment folder goes.
    #[arg(long, default_value = "experiments")]
    pub out: PathBuf,
    /// More flags for every `rally train` (after `--`), e.g. `-- --workers 3 --encoder mnih`.
    #[arg(last = true)]
    pub train_args: Vec<String>,
}

#[derive(ClapArgs, Debug)]
pub struct SpeedLimitArgs {
    /// A checkpoint file or a run folder.
    #[arg(long, value_name = "PATH")]
    pub checkpoint: PathBuf,
    /// Stages, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "coast,mountain,snow")]
    pub tracks: Vec<String>,
    /// Speed caps, km/h, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "30,50,70,90,110")]
    pub limits: Vec<f32>,
    #[arg(long, default_value_t = 5)]
    pub runs: usize,
    #[arg(long, default_value_t = 3000)]
    pub max_steps: u32,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Where the study's CSV, plot and table go (default: <run folder>/speed-limit).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    let (factor, compare_args) = match args.study {
        Study::Encoder(a) => (Factor::Encoder, a),
        Study::Reward(a) => (Factor::Reward, a),
        Study::Respawn(a) => (Factor::Respawn, a),
        Study::Control(a) => (Factor::Control, a),
        Study::GradDtype(a) => (Factor::GradDtype, a),
        Study::SpeedLimit(a) => return run_speed_limit(a),
    };
    let options = CompareOptions {
        // Each variant trains in a child process of this very binary.
        rally_binary: std::env::current_exe().context("cannot find the rally executable")?,
        minutes: compare_args.minutes,
        steps: compare_args.steps,
        track: compare_args.track,
        eval_tracks: compare_args.eval_tracks,
        seed: compare_args.seed,
        eval_runs: compare_args.eval_runs,
        eval_max_steps: compare_args.eval_max_steps,
        variants: compare_args.variants,
        out: compare_args.out,
        train_args: compare_args.train_args,
    };
    let report = compare(factor, &options, &mut Printer::default())?;
    println!("report {}", report.display());
    Ok(())
}

fn run_speed_limit(args: SpeedLimitArgs) -> Result<()> {
    let options = SpeedLimitOptions {
        checkpoint: args.checkpoint,
        tracks: args.tracks,
        limits: args.limits,
        runs: args.runs,
        max_steps: args.max_steps,
        seed: args.seed,
        out: args.out,
    };
    for file in speed_limit(&options, &mut Printer::default())? {
        println!("wrote {}", file.display());
    }
    Ok(())
}

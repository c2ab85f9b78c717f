//! `rally experiment`: the paper's comparative evaluations as one command
//! (`rally_studies::experiment`): trains each variant of one factor, evaluates them the same
//! way and writes a report; `generalisation` compares the stages trained on, evaluated on
//! training and held-out stages beside the untrained network and the expert driver;
//! `speed-limit` sweeps speed caps over a trained policy.

mod speed_limit;

use super::printer::Printer;
use super::shared::{positive_minutes, RespawnArg};
use super::values::{at_least_one, zero_or_more_u32};
use crate::say;
use anyhow::{Context, Result};
use clap::{Args as ClapArgs, Subcommand};
use rally_studies::experiment::generalisation::{default_eval_tracks, generalisation};
use rally_studies::experiment::{compare, CompareOptions, Factor};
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
    /// Trains on coast, on the three training stages and on generated stages, and evaluates
    /// each on training and held-out stages beside the untrained network and the expert.
    Generalisation(GeneralisationArgs),
    /// Hits per km against speed caps (and design speeds) for one trained policy, per stage.
    SpeedLimit(speed_limit::SpeedLimitArgs),
}

#[derive(ClapArgs, Debug)]
pub struct CompareArgs {
    /// Stage trained and evaluated on.
    #[arg(long, default_value = "coast")]
    pub track: String,
    /// Also evaluate on these stages (e.g. held-out ones), comma-separated.
    #[arg(long, value_delimiter = ',')]
    pub eval_tracks: Vec<String>,
    #[command(flatten)]
    pub study: StudyArgs,
}

#[derive(ClapArgs, Debug)]
pub struct GeneralisationArgs {
    /// Stages every variant and reference is evaluated on, comma-separated (default: the
    /// training stages, then the held-out ones).
    #[arg(long, value_delimiter = ',', default_values_t = default_eval_tracks())]
    pub eval_tracks: Vec<String>,
    #[command(flatten)]
    pub study: StudyArgs,
}

/// What every training study takes: budget, seed, evaluation, variants, folder, train flags.
#[derive(ClapArgs, Debug)]
pub struct StudyArgs {
    /// Training budget of each variant, minutes.
    #[arg(long, default_value_t = 10.0, value_parser = positive_minutes, allow_negative_numbers = true)]
    pub minutes: f64,
    /// Or a budget in env steps (whichever comes first).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub steps: Option<u64>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Evaluation runs per variant and stage.
    #[arg(long, default_value = "10", value_parser = at_least_one, allow_negative_numbers = true)]
    pub eval_runs: usize,
    /// Evaluation runs end (`step_limit`) after this many game frames (0: the game's own limit).
    #[arg(long, alias = "eval-max-steps", default_value = "3000", value_name = "FRAMES",
          value_parser = zero_or_more_u32, allow_negative_numbers = true)]
    pub eval_max_frames: u32,
    /// Where evaluation runs start: the start line (the paper's protocol) or seeded random
    /// checkpoints (the whole stage, not only its first km; the expert's runs then differ).
    #[arg(long, value_enum, default_value = "start")]
    pub eval_respawn: RespawnArg,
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

impl StudyArgs {
    /// The study's options, training on `track` (unused by the generalisation study) and
    /// evaluating on `eval_tracks`.
    fn options(self, track: String, eval_tracks: Vec<String>) -> Result<CompareOptions> {
        Ok(CompareOptions {
            // Each variant trains in a child process of this very binary.
            rally_binary: std::env::current_exe().context("cannot find the rally executable")?,
            minutes: self.minutes,
            steps: self.steps,
            track,
            eval_tracks,
            seed: self.seed,
            eval_runs: self.eval_runs,
            eval_max_frames: self.eval_max_frames,
            eval_start: self.eval_respawn.eval_start(),
            variants: self.variants,
            out: self.out,
            train_args: self.train_args,
        })
    }
}

pub fn run(args: Args) -> Result<()> {
    let (factor, compare_args) = match args.study {
        Study::Encoder(a) => (Factor::Encoder, a),
        Study::Reward(a) => (Factor::Reward, a),
        Study::Respawn(a) => (Factor::Respawn, a),
        Study::Control(a) => (Factor::Control, a),
        Study::GradDtype(a) => (Factor::GradDtype, a),
        Study::Generalisation(a) => return run_generalisation(a),
        Study::SpeedLimit(a) => return speed_limit::run(a),
    };
    let options = compare_args
        .study
        .options(compare_args.track, compare_args.eval_tracks)?;
    let report = compare(factor, &options, &mut Printer::default())?;
    say!("report {}", report.display());
    Ok(())
}

fn run_generalisation(args: GeneralisationArgs) -> Result<()> {
    // The variants are the stages trained on: there is no one training stage.
    let options = args.study.options(String::new(), args.eval_tracks)?;
    let report = generalisation(&options, &mut Printer::default())?;
    say!("report {}", report.display());
    Ok(())
}

#[cfg(test)]
mod tests;

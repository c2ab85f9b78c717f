//! `rally experiment speed-limit`: hits per km against speed caps for one trained policy.

use crate::commands::printer::Printer;
use crate::commands::values::{at_least_one, zero_or_more_u32};
use crate::say;
use anyhow::Result;
use clap::Args as ClapArgs;
use rally_studies::experiment::speed_limit::{speed_limit, SpeedLimitOptions};
use std::path::PathBuf;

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
    /// Runs per stage and cap.
    #[arg(long, default_value = "5", value_parser = at_least_one, allow_negative_numbers = true)]
    pub runs: usize,
    /// Runs end (`step_limit`) after this many game frames (0: the game's own limit).
    #[arg(long, alias = "max-steps", default_value = "3000", value_name = "FRAMES",
          value_parser = zero_or_more_u32, allow_negative_numbers = true)]
    pub max_frames: u32,
    /// Seed of the game and the policy's sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Where the study's CSV, plot and table go (default: <run folder>/speed-limit).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(args: SpeedLimitArgs) -> Result<()> {
    let options = SpeedLimitOptions {
        checkpoint: args.checkpoint,
        tracks: args.tracks,
        limits: args.limits,
        runs: args.runs,
        max_frames: args.max_frames,
        seed: args.seed,
        out: args.out,
    };
    for file in speed_limit(&options, &mut Printer::default())? {
        say!("wrote {}", file.display());
    }
    Ok(())
}

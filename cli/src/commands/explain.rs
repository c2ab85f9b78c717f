//! `rally explain`: what a policy looks at along one run (`rally_studies::explain`): guided
//! backpropagation pictures of frames spread along the run, plus an index.

use super::values::{at_least_one, zero_or_more_u32};
use crate::say;
use anyhow::Result;
use clap::Args as ClapArgs;
use rally_studies::explain::{explain, ExplainOptions};
use std::path::PathBuf;

#[derive(ClapArgs, Debug)]
pub struct Args {
    /// A checkpoint file, or a run folder (its latest checkpoint).
    #[arg(long, value_name = "PATH")]
    pub checkpoint: PathBuf,
    /// A built-in stage name or a stage file.
    #[arg(long, default_value = "coast")]
    pub track: String,
    /// How many frames to explain, spread evenly along the run.
    #[arg(long, default_value = "8", value_parser = at_least_one, allow_negative_numbers = true)]
    pub frames: usize,
    /// End the run (`step_limit`) after this many game frames (30 a second; a decision holds
    /// the run's action repeat of them); 0: the game's 20-minute limit.
    #[arg(long, default_value = "0", value_name = "FRAMES", value_parser = zero_or_more_u32,
          allow_negative_numbers = true)]
    pub max_frames: u32,
    /// Pick the likeliest action instead of sampling from the policy.
    #[arg(long)]
    pub greedy: bool,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Scale of the frames in the pictures.
    #[arg(long, default_value_t = 4)]
    pub scale: u32,
    /// Where the pictures go (default: <run folder>/explain/<track>-v<version>).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    let options = ExplainOptions {
        checkpoint: args.checkpoint,
        track: args.track,
        frames: args.frames,
        max_frames: args.max_frames,
        greedy: args.greedy,
        seed: args.seed,
        scale: args.scale,
        out: args.out,
    };
    for file in explain(&options, &mut |line| say!("{line}"))? {
        say!("{}", file.display());
    }
    Ok(())
}

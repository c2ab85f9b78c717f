//! `rally explain`: what a policy looks at along one run (`rally_cluster::explain`): guided
//! backpropagation pictures of frames spread along the run, plus an index.

use anyhow::Result;
use clap::Args as ClapArgs;
use rally_cluster::explain::{explain, ExplainOptions};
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
    #[arg(long, default_value_t = 8)]
    pub frames: usize,
    /// End the run after this many steps; 0: the game's 20-minute limit.
    #[arg(long, default_value_t = 0)]
    pub max_steps: u32,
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
        max_steps: args.max_steps,
        greedy: args.greedy,
        seed: args.seed,
        scale: args.scale,
        out: args.out,
    };
    for file in explain(&options, &mut |line| println!("{line}"))? {
        println!("{}", file.display());
    }
    Ok(())
}

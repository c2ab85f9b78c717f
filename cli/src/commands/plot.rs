//! `rally plot`: draws a run folder's pictures (`rally_cluster::pictures`): training curves
//! (distance per run, speed, hits per km, with mean ± std bands), crash maps and exploration of
//! the training runs per stage, the four rewards against lateral position, and the crash map of
//! each evaluation found.

use anyhow::Result;
use clap::Args as ClapArgs;
use std::path::PathBuf;

#[derive(ClapArgs, Debug)]
pub struct Args {
    /// A run folder (holding metrics.csv and runs.csv, from `rally train`).
    pub run: PathBuf,
    /// Where the pictures go (default: RUN/plots).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    let out = args.out.unwrap_or_else(|| args.run.join("plots"));
    let drawn = rally_cluster::pictures::plot_run(&args.run, &out)?;
    for note in &drawn.notes {
        eprintln!("{note}");
    }
    for path in &drawn.written {
        println!("{}", path.display());
    }
    println!("{} files in {}", drawn.written.len(), out.display());
    Ok(())
}

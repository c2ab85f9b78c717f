//! `rally plot`: draws a run folder's pictures (`rally_studies::pictures`): training curves
//! (distance per run, speed, hits per km, with mean ± std bands), crash maps and exploration of
//! the training runs per stage, the four rewards against lateral position, and the crash map of
//! each evaluation found. Given several run folders, their training curves on one picture each.

use crate::say;
use anyhow::Result;
use clap::Args as ClapArgs;
use std::path::PathBuf;

#[derive(ClapArgs, Debug)]
pub struct Args {
    /// A run folder (holding metrics.csv and runs.csv, from `rally train`); several: their
    /// training curves compared on one picture each.
    #[arg(required = true, num_args = 1.., value_name = "RUN")]
    pub runs: Vec<PathBuf>,
    /// Where the pictures go (default: RUN/plots; with several runs, required).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    for run in &args.runs {
        check_run_folder(run)?;
    }
    let (drawn, out) = if let [run] = args.runs.as_slice() {
        let out = args.out.unwrap_or_else(|| run.join("plots"));
        (rally_studies::pictures::plot_run(run, &out)?, out)
    } else {
        let Some(out) = args.out else {
            anyhow::bail!(
                "comparing {} runs needs --out DIR for the pictures",
                args.runs.len()
            );
        };
        (
            rally_studies::pictures::compare_runs(&args.runs, &out)?,
            out,
        )
    };
    for note in &drawn.notes {
        eprintln!("{note}");
    }
    for path in &drawn.written {
        say!("{}", path.display());
    }
    say!("{} files in {}", drawn.written.len(), out.display());
    Ok(())
}

/// A folder without a run's records (an empty one, a wrong one) is named before any picture
/// is drawn into it; a path that does not exist is the pictures' own error.
fn check_run_folder(run: &std::path::Path) -> Result<()> {
    let records = ["metrics.csv", "runs.csv"];
    if run.is_dir() && !records.iter().any(|f| run.join(f).is_file()) {
        anyhow::bail!(
            "{} is not a run folder: it has no metrics.csv or runs.csv (rally train writes them)",
            run.display()
        );
    }
    Ok(())
}

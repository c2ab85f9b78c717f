//! `rally predict`: runs a checkpoint's policy open-loop on a folder of images
//! (`rally_studies::predict`); writes `predictions.csv` and a contact sheet.

use crate::say;
use anyhow::Result;
use clap::Args as ClapArgs;
use rally_studies::predict::{predict, PredictOptions};
use std::path::PathBuf;

#[derive(ClapArgs, Debug)]
pub struct Args {
    /// A checkpoint file, or a run folder (its latest checkpoint).
    #[arg(long, value_name = "PATH")]
    pub checkpoint: PathBuf,
    /// A folder of .png / .jpg / .jpeg images, taken in file-name order. An optional
    /// `speeds.csv` there (header `file,speed_kmh`) gives the speed input of each frame (0 km/h
    /// for frames it does not list).
    #[arg(long, value_name = "DIR")]
    pub frames: PathBuf,
    /// Where predictions.csv and predictions.png go (default: DIR/predictions).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// At most this many frames on the contact sheet, spread evenly (the CSV has them all).
    #[arg(long, default_value_t = 24)]
    pub sheet_frames: usize,
}

pub fn run(args: Args) -> Result<()> {
    let options = PredictOptions {
        checkpoint: args.checkpoint,
        frames: args.frames,
        out: args.out,
        sheet_frames: args.sheet_frames,
    };
    let predicted = predict(&options, &mut |line| say!("{line}"))?;
    say!("{}", predicted.csv.display());
    say!("{}", predicted.sheet.display());
    Ok(())
}

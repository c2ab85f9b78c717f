//! `rally drive`: one run of a stage by a driver (the expert, `rally_studies::drive`),
//! optionally recorded as an animated GIF of the camera view; prints distance, average speed
//! and hits per km.

use super::shared::RespawnArg;
use super::values::{at_least_one_u32, zero_or_more_u32};
use crate::say;
use anyhow::Result;
use clap::{Args as ClapArgs, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use rally_sim::ResetPosition;
use rally_studies::drive::{drive_expert, DriveOptions, DriveProgress};
use std::path::PathBuf;

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum Driver {
    /// Pure pursuit and a speed plan on privileged telemetry.
    Expert,
}

#[derive(ClapArgs, Debug)]
pub struct Args {
    #[arg(long, value_enum, default_value = "expert")]
    pub driver: Driver,
    /// A built-in stage name or a stage file.
    #[arg(long, default_value = "coast")]
    pub track: String,
    /// Write the camera view to this animated GIF: the first --record-seconds of the run (120 s
    /// by default; 0 records the whole run).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Where the run starts.
    #[arg(long, value_enum, default_value = "start")]
    pub respawn: RespawnArg,
    /// Seed of the game (random starts).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Camera image width, pixels (the agent sees 84x84; this is for people).
    #[arg(long, default_value = "320", value_parser = at_least_one_u32, allow_negative_numbers = true)]
    pub width: u32,
    /// Camera image height, pixels.
    #[arg(long, default_value = "240", value_parser = at_least_one_u32, allow_negative_numbers = true)]
    pub height: u32,
    /// Frames per second in the GIF, 1 to 30 (the game runs at 30).
    #[arg(long, default_value = "15", value_parser = at_least_one_u32, allow_negative_numbers = true)]
    pub gif_fps: u32,
    /// Stop recording after this many seconds of game time (0: the whole run).
    #[arg(long, default_value_t = 120.0)]
    pub record_seconds: f64,
    /// End the run (`step_limit`, not a crash) after this many game frames (30 a second); 0:
    /// only the game's 20-minute limit (`time_limit`).
    #[arg(long, default_value = "0", value_name = "FRAMES", value_parser = zero_or_more_u32,
          allow_negative_numbers = true)]
    pub max_frames: u32,
}

pub fn run(args: Args) -> Result<()> {
    let Driver::Expert = args.driver;
    let bar = spinner();
    let mut on_second = |p: DriveProgress| {
        bar.set_message(format!(
            "{:.0} s of game time, {:.0} m, {:.0} km/h",
            p.time_s, p.distance_m, p.speed_kmh
        ));
    };
    let report = drive_expert(
        &DriveOptions {
            track: args.track,
            start: match args.respawn {
                RespawnArg::Start => ResetPosition::Start,
                RespawnArg::RandomCheckpoint => ResetPosition::RandomCheckpoint,
            },
            seed: args.seed,
            width: args.width,
            height: args.height,
            record: args.record.clone(),
            gif_fps: args.gif_fps,
            record_seconds: args.record_seconds,
            max_frames: args.max_frames,
        },
        &mut on_second,
    );
    bar.finish_and_clear();
    let report = report?;
    say!(
        "stage          {} ({:.2} km)",
        report.stage,
        report.stage_km
    );
    say!("end            {}", report.end);
    say!(
        "distance       {:.2} km (from {:.0} m)",
        report.distance_km,
        report.start_m
    );
    say!("time           {:.1} s", report.time_s);
    say!("average speed  {:.1} km/h", report.average_kmh);
    say!(
        "hits           {} ({:.2} per km)",
        report.hits,
        report.hits_per_km
    );
    if let Some(path) = &args.record {
        let cut = report.recording_cut_s.map_or_else(String::new, |s| {
            format!("; the first {s} s only, see --record-seconds")
        });
        say!(
            "recording      {} ({} frames{cut})",
            path.display(),
            report.recorded_frames
        );
    }
    Ok(())
}

/// The run's progress on stderr (hidden when stderr is not a terminal).
fn spinner() -> ProgressBar {
    let bar = ProgressBar::new_spinner();
    if let Ok(style) = ProgressStyle::with_template("[{elapsed_precise}] {spinner} driving: {msg}")
    {
        bar.set_style(style);
    }
    bar.enable_steady_tick(std::time::Duration::from_millis(200));
    bar.set_message("starting");
    bar
}

//! `rally drive`: one run of a stage by a driver (the expert, `rally_cluster::drive`),
//! optionally recorded as an animated GIF of the camera view; prints distance, average speed
//! and hits per km.

use super::shared::RespawnArg;
use anyhow::Result;
use clap::{Args as ClapArgs, ValueEnum};
use rally_cluster::drive::{drive_expert, DriveOptions};
use rally_sim::ResetPosition;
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
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Camera image size, pixels (the agent sees 84x84; this is for people).
    #[arg(long, default_value_t = 320)]
    pub width: u32,
    #[arg(long, default_value_t = 240)]
    pub height: u32,
    /// Frames per second in the GIF (the game runs at 30).
    #[arg(long, default_value_t = 15)]
    pub gif_fps: u32,
    /// Stop recording after this many seconds of game time (0: the whole run).
    #[arg(long, default_value_t = 120.0)]
    pub record_seconds: f64,
    /// End the run after this many frames (0: the game's default limit).
    #[arg(long, default_value_t = 0)]
    pub max_frames: u32,
}

pub fn run(args: Args) -> Result<()> {
    let Driver::Expert = args.driver;
    let report = drive_expert(&DriveOptions {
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
    })?;
    println!(
        "stage          {} ({:.2} km)",
        report.stage, report.stage_km
    );
    println!("end            {}", report.end);
    println!(
        "distance       {:.2} km (from {:.0} m)",
        report.distance_km, report.start_m
    );
    println!("time           {:.1} s", report.time_s);
    println!("average speed  {:.1} km/h", report.average_kmh);
    println!(
        "hits           {} ({:.2} per km)",
        report.hits, report.hits_per_km
    );
    if let Some(path) = &args.record {
        let cut = report.recording_cut_s.map_or_else(String::new, |s| {
            format!("; the first {s} s only, see --record-seconds")
        });
        println!(
            "recording      {} ({} frames{cut})",
            path.display(),
            report.recorded_frames
        );
    }
    Ok(())
}

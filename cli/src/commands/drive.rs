//! `rally drive`: one run of a stage by a driver (the expert), optionally recorded as an
//! animated GIF of the camera view; prints distance, average speed and hits per km.

use anyhow::{bail, Context, Result};
use clap::{Args as ClapArgs, ValueEnum};
use rally_sim::{Expert, Game, GameConfig, ResetPosition, Stage, FRAME_RATE_HZ};
use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::sync::Arc;

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum Driver {
    /// Pure pursuit and a speed plan on privileged telemetry.
    Expert,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum Respawn {
    /// Every run from the start line.
    Start,
    /// Every run from a random checkpoint (seeded).
    Random,
}

#[derive(ClapArgs, Debug)]
pub struct Args {
    #[arg(long, value_enum, default_value = "expert")]
    pub driver: Driver,
    /// A built-in stage name or a stage file.
    #[arg(long, default_value = "coast")]
    pub track: String,
    /// Write the camera view to this animated GIF.
    #[arg(long)]
    pub record: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "start")]
    pub respawn: Respawn,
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
    if args.gif_fps == 0 || args.gif_fps > 30 {
        bail!("--gif-fps must be 1 to 30, got {}", args.gif_fps);
    }
    let stage = Arc::new(Stage::load(&args.track)?);
    let mut config = GameConfig {
        image_width: args.width,
        image_height: args.height,
        seed: args.seed,
        ..GameConfig::default()
    };
    if args.max_frames > 0 {
        config.max_frames = args.max_frames;
    }
    let mut game = Game::new(Arc::clone(&stage), config)?;
    let Driver::Expert = args.driver;
    let expert = Expert::new(game.car_params());

    let mut encoder = match &args.record {
        Some(path) => {
            let file =
                File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
            let (w, h) = (u16::try_from(args.width)?, u16::try_from(args.height)?);
            let mut encoder = gif::Encoder::new(BufWriter::new(file), w, h, &[])?;
            encoder.set_repeat(gif::Repeat::Infinite)?;
            Some(encoder)
        }
        None => None,
    };
    game.set_rendering(encoder.is_some());
    let every = (30 / args.gif_fps).max(1) as u64;
    let delay = (100.0 * every as f64 / FRAME_RATE_HZ as f64).round() as u16;
    let record_frames = (args.record_seconds * FRAME_RATE_HZ as f64) as u64;
    let mut recorded = 0usize;

    let at = match args.respawn {
        Respawn::Start => ResetPosition::Start,
        Respawn::Random => ResetPosition::RandomCheckpoint,
    };
    let mut frame = game.reset(at)?;
    let start_s = frame.telemetry.distance_m;
    let end = loop {
        if let Some(encoder) = encoder.as_mut() {
            let within = args.record_seconds <= 0.0 || frame.frame < record_frames;
            if within && frame.frame % every == 0 && !frame.image.is_empty() {
                let mut gif_frame = gif::Frame::from_rgb_speed(
                    args.width as u16,
                    args.height as u16,
                    &frame.image,
                    10,
                );
                gif_frame.delay = delay;
                encoder.write_frame(&gif_frame)?;
                recorded += 1;
            } else if !within {
                // Nothing more to record: drive on without drawing.
                game.set_rendering(false);
            }
        }
        if let Some(end) = frame.end {
            break end;
        }
        let controls = expert.drive(&stage, &frame.telemetry);
        frame = game.step(controls)?;
    };
    drop(encoder);

    let t = &frame.telemetry;
    let distance_km = (t.distance_m - start_s).max(0.0) / 1000.0;
    let time_s = t.time_s as f64;
    let average_kmh = if time_s > 0.0 {
        distance_km / (time_s / 3600.0)
    } else {
        0.0
    };
    let hits_per_km = if distance_km > 0.0 {
        t.hits as f64 / distance_km
    } else {
        0.0
    };
    println!(
        "stage          {} ({:.2} km)",
        stage.name(),
        stage.length_m() / 1000.0
    );
    println!("end            {end}");
    println!("distance       {distance_km:.2} km (from {:.0} m)", start_s);
    println!("time           {time_s:.1} s");
    println!("average speed  {average_kmh:.1} km/h");
    println!("hits           {} ({hits_per_km:.2} per km)", t.hits);
    if let Some(path) = &args.record {
        println!("recording      {} ({recorded} frames)", path.display());
    }
    Ok(())
}

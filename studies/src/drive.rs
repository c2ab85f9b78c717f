//! One run of a stage by the expert driver (`rally drive`), optionally recorded as an animated
//! GIF of the camera view: the first `record_seconds` of game time (0: all of it). A frame cap
//! ends the run as `step_limit`, as `rally eval --max-frames` does; `time_limit` is the game's
//! own 20-minute clock.

use crate::StudyError;
use rally_cluster::ClusterError;
use rally_records::RunEnd;
use rally_sim::{Expert, Game, GameConfig, ResetPosition, Stage, FRAME_RATE_HZ};
use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::sync::Arc;

/// How to drive and what to record.
#[derive(Debug, Clone)]
pub struct DriveOptions {
    pub track: String,
    pub start: ResetPosition,
    pub seed: u64,
    /// Camera image size, pixels.
    pub width: u32,
    pub height: u32,
    /// Write the camera view to this GIF, `gif_fps` frames per second.
    pub record: Option<PathBuf>,
    pub gif_fps: u32,
    /// Stop recording after this many seconds of game time (0: the whole run).
    pub record_seconds: f64,
    /// End the run (`step_limit`) after this many frames (0: only the game's 20-minute limit).
    pub max_frames: u32,
}

/// Where a run is, told once a second of game time (`rally drive`'s progress).
#[derive(Debug, Clone, Copy)]
pub struct DriveProgress {
    pub time_s: f64,
    pub distance_m: f64,
    pub speed_kmh: f64,
}

/// How the run went.
#[derive(Debug, Clone)]
pub struct DriveReport {
    pub stage: String,
    pub stage_km: f64,
    pub end: String,
    pub start_m: f64,
    pub distance_km: f64,
    pub time_s: f64,
    pub average_kmh: f64,
    pub hits: u32,
    pub hits_per_km: f64,
    /// GIF frames written.
    pub recorded_frames: usize,
    /// Game time at which recording stopped before the run ended (`record_seconds`), s.
    pub recording_cut_s: Option<f64>,
}

/// Drives one run with the expert; `on_second` sees it once a second of game time.
pub fn drive_expert(
    options: &DriveOptions,
    on_second: &mut dyn FnMut(DriveProgress),
) -> Result<DriveReport, StudyError> {
    if options.gif_fps == 0 || options.gif_fps > 30 {
        return Err(StudyError::Config(format!(
            "--gif-fps must be 1 to 30, got {}",
            options.gif_fps
        )));
    }
    let stage =
        Arc::new(Stage::load(&options.track).map_err(|e| ClusterError::stage(&options.track, e))?);
    let config = GameConfig {
        image_width: options.width,
        image_height: options.height,
        seed: options.seed,
        ..GameConfig::default()
    };
    let sim = |err: rally_sim::SimError| StudyError::Process(format!("the game: {err}"));
    let mut game = Game::new(Arc::clone(&stage), config).map_err(sim)?;
    let expert = Expert::new(game.car_params());
    let gif_error = |err: gif::EncodingError| StudyError::Process(format!("the GIF: {err}"));
    let mut encoder = match &options.record {
        Some(path) => {
            let file = File::create(path).map_err(ClusterError::io("cannot create", path))?;
            let size = |side: u32| {
                u16::try_from(side).map_err(|_| {
                    StudyError::Config(format!("a GIF side is at most 65535 pixels, got {side}"))
                })
            };
            let (w, h) = (size(options.width)?, size(options.height)?);
            let mut encoder =
                gif::Encoder::new(BufWriter::new(file), w, h, &[]).map_err(gif_error)?;
            encoder
                .set_repeat(gif::Repeat::Infinite)
                .map_err(gif_error)?;
            Some(encoder)
        }
        None => None,
    };
    game.set_rendering(encoder.is_some());
    let every = u64::from((30 / options.gif_fps).max(1));
    let delay = (100.0 * every as f64 / f64::from(FRAME_RATE_HZ)).round() as u16;
    let record_frames = (options.record_seconds * f64::from(FRAME_RATE_HZ)) as u64;
    let (mut recorded, mut recording_cut_s) = (0usize, None);

    let mut frame = game.reset(options.start).map_err(sim)?;
    let start_m = frame.telemetry.distance_m;
    let first_frame = frame.frame;
    let end = loop {
        if let Some(encoder) = encoder.as_mut() {
            let within = options.record_seconds <= 0.0 || frame.frame < record_frames;
            if within && frame.frame % every == 0 && !frame.image.is_empty() {
                let mut gif_frame = gif::Frame::from_rgb_speed(
                    options.width as u16,
                    options.height as u16,
                    &frame.image,
                    10,
                );
                gif_frame.delay = delay;
                encoder.write_frame(&gif_frame).map_err(gif_error)?;
                recorded += 1;
            } else if !within && recording_cut_s.is_none() {
                // Nothing more to record: drive on without drawing.
                game.set_rendering(false);
                recording_cut_s = Some(options.record_seconds);
                tracing::info!(
                    "recording stopped after {} s of game time (--record-seconds; 0 records the whole run)",
                    options.record_seconds
                );
            }
        }
        if let Some(end) = frame.end {
            break end.to_string();
        }
        // The cap counts this run's frames (a reset to a checkpoint does not restart the clock).
        let frames = frame.frame - first_frame;
        if options.max_frames > 0 && frames >= u64::from(options.max_frames) {
            break RunEnd::StepLimit.to_string();
        }
        if frames % (FRAME_RATE_HZ as u64) == 0 {
            on_second(DriveProgress {
                time_s: f64::from(frame.telemetry.time_s),
                distance_m: (frame.telemetry.distance_m - start_m).max(0.0),
                speed_kmh: f64::from(frame.telemetry.speed_mps) * 3.6,
            });
        }
        let controls = expert.drive(&stage, &frame.telemetry);
        frame = game.step(controls).map_err(sim)?;
    };
    drop(encoder);

    let t = &frame.telemetry;
    let distance_km = (t.distance_m - start_m).max(0.0) / 1000.0;
    let time_s = f64::from(t.time_s);
    Ok(DriveReport {
        stage: stage.name().to_string(),
        stage_km: stage.length_m() / 1000.0,
        end,
        start_m,
        distance_km,
        time_s,
        average_kmh: if time_s > 0.0 {
            distance_km / (time_s / 3600.0)
        } else {
            0.0
        },
        hits: t.hits,
        hits_per_km: if distance_km > 0.0 {
            f64::from(t.hits) / distance_km
        } else {
            0.0
        },
        recorded_frames: recorded,
        recording_cut_s,
    })
}

//! The game in protocol terms: a Reset's first frame and a Step's frames as `Observation`s, and
//! the game's types converted to the wire's. Shared by the server's [`GameSession`] and the
//! in-process [`LocalGame`], so that both answer byte for byte alike.
//!
//! [`GameSession`]: crate::session::GameSession
//! [`LocalGame`]: crate::env::LocalGame

use rally_proto::game::{self, ImageFormat, PROTOCOL_VERSION};
use rally_sim::controls::{self, Controls};
use rally_sim::{Game, ResetPosition, SimError, Stage};

/// The most frames one Step may hold its control for (`Step.repeat`). It bounds the work one
/// small message can ask of a server: 64 frames are about 2 s of game time, far more than
/// action repeats are used for (the paper's agents act every frame; Atari agents every 4th).
pub const MAX_STEP_REPEAT: u32 = 64;

/// A per-frame control filter: called before every simulated frame with the Step's control
/// and the telemetry of the frame before, it returns the control the frame is run with.
pub type ControlFilter = Box<dyn FnMut(Controls, &rally_sim::Telemetry) -> Controls + Send>;

/// What a Reset or a Step answered.
pub(crate) struct Played {
    pub observation: game::Observation,
    /// The last frame's telemetry in the game's own terms: what a control filter sees next.
    pub telemetry: rally_sim::Telemetry,
}

/// The Welcome of a session on `stage` with images of `width` x `height`.
pub(crate) fn welcome(stage: &Stage, width: u32, height: u32) -> game::Welcome {
    game::Welcome {
        protocol_version: PROTOCOL_VERSION,
        stage: stage.name().to_string(),
        stage_length_m: stage.length_m(),
        checkpoints_m: stage.checkpoints_m().to_vec(),
        image_format: ImageFormat::Rgb8 as i32,
        image_width: width,
        image_height: height,
        frame_rate_hz: rally_sim::FRAME_RATE_HZ,
        action_classes: controls::NUM_CLASSES as u32,
        server_name: format!("rally-game-bridge {}", env!("CARGO_PKG_VERSION")),
    }
}

/// Starts a new run at `position`; the Observation of its first frame has no `frames`.
pub(crate) fn reset(game: &mut Game, position: ResetPosition) -> Result<Played, SimError> {
    let frame = game.reset(position)?;
    let telemetry = frame.telemetry;
    Ok(Played {
        observation: observation(frame, telemetry_to_proto(&telemetry), Vec::new()),
        telemetry,
    })
}

/// Runs `controls` for `repeat` frames (at least one), or fewer when the run ends first, and
/// renders only the last frame's image: rendering costs far more than a frame's physics, and a
/// client that repeats an action only looks at the last picture. With `filter` (the filter and
/// the telemetry of the frame the step starts from), each frame's controls are the filter's
/// answer to `controls` and the telemetry of the frame before it.
pub(crate) fn hold(
    game: &mut Game,
    controls: Controls,
    repeat: u32,
    mut filter: Option<(&mut ControlFilter, rally_sim::Telemetry)>,
) -> Result<Played, SimError> {
    let mut frames = Vec::with_capacity(repeat.max(1) as usize);
    let mut last = loop {
        let frame_controls = match &mut filter {
            Some((filter, before)) => filter(controls, before),
            None => controls,
        };
        let frame = game.step_without_image(frame_controls)?;
        frames.push(telemetry_to_proto(&frame.telemetry));
        if let Some((_, before)) = &mut filter {
            *before = frame.telemetry;
        }
        if frame.end.is_some() || frames.len() >= repeat as usize {
            break frame;
        }
    };
    last.image = game.render_image();
    let telemetry = last.telemetry;
    let proto_telemetry = frames.last().copied().unwrap_or_default();
    Ok(Played {
        observation: observation(last, proto_telemetry, frames),
        telemetry,
    })
}

/// `frame` on the wire; `telemetry` is its telemetry, already converted.
fn observation(
    frame: rally_sim::Frame,
    telemetry: game::Telemetry,
    frames: Vec<game::Telemetry>,
) -> game::Observation {
    game::Observation {
        frame: frame.frame,
        image: frame.image,
        telemetry: Some(telemetry),
        done: frame.end.is_some(),
        end_reason: frame.end.map_or(game::EndReason::None, end_reason_to_proto) as i32,
        frames,
        // Rally's game defines no reward of its own: actors compute theirs from the telemetry.
        reward: None,
    }
}

/// The game's end reason in protocol terms.
pub fn end_reason_to_proto(reason: rally_sim::EndReason) -> game::EndReason {
    use rally_sim::EndReason as Sim;
    match reason {
        Sim::Finished => game::EndReason::Finished,
        Sim::Stuck => game::EndReason::Stuck,
        Sim::WrongWay => game::EndReason::WrongWay,
        Sim::OffRoad => game::EndReason::OffRoad,
        Sim::TimeLimit => game::EndReason::TimeLimit,
    }
}

/// The game's road surface in protocol terms.
pub fn surface_to_proto(surface: rally_sim::world::Surface) -> game::Surface {
    use rally_sim::world::Surface as Sim;
    match surface {
        Sim::Tarmac => game::Surface::Tarmac,
        Sim::Gravel => game::Surface::Gravel,
        Sim::Snow => game::Surface::Snow,
        Sim::Ice => game::Surface::Ice,
        Sim::OffRoad => game::Surface::OffRoad,
    }
}

/// The game's telemetry in protocol terms; the fields mirror each other one to one.
pub fn telemetry_to_proto(t: &rally_sim::Telemetry) -> game::Telemetry {
    game::Telemetry {
        speed_mps: t.speed_mps,
        heading_error_rad: t.heading_error_rad,
        lateral_offset_m: t.lateral_offset_m,
        road_width_m: t.road_width_m,
        distance_m: t.distance_m,
        hits: t.hits,
        hit_this_frame: t.hit_this_frame,
        surface: surface_to_proto(t.surface) as i32,
        x_m: t.position.x,
        y_m: t.position.y,
        z_m: t.position.z,
        heading_rad: t.heading_rad,
        on_road: t.on_road,
        checkpoint: t.checkpoint,
        curvature_per_m: t.curvature_per_m,
        design_speed_kmh: t.design_speed_kmh,
        slip_angle_rad: t.slip_angle_rad,
        gear: t.gear,
        engine_rpm: t.engine_rpm,
        time_s: t.time_s,
    }
}

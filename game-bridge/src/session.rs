//! One client's game session: the protocol state machine (Hello, then Reset and Step in
//! lock-step) around one game instance. No I/O here: the server feeds it decoded messages.

use crate::error::ProtocolError;
use rally_proto::game::{
    self, client_message::Body, server_message, step, ErrorCode, ImageFormat, ResetKind,
    RespawnStrategy, PROTOCOL_VERSION,
};
use rally_sim::controls::{self, Controls};
use rally_sim::{Game, GameConfig, ResetPosition, Stage};
use std::collections::HashMap;
use std::ops::RangeInclusive;
use std::sync::{Arc, Mutex};

/// Image side used when a Hello leaves the size at 0 (clamped to the server's range).
pub const DEFAULT_IMAGE_SIDE: u32 = 84;

/// The stages a server offers and how it finds them, shared by all its sessions.
pub struct StageCatalog {
    default_stage: Arc<Stage>,
    allow_stage_files: bool,
    /// Built-in stages are built once and shared: building one takes far longer than a Hello.
    built_in: Mutex<HashMap<String, Arc<Stage>>>,
}

impl StageCatalog {
    /// Loads the default stage now so that a bad `--track` fails at start, not at the first
    /// client.
    pub fn new(
        default_stage: &str,
        allow_stage_files: bool,
    ) -> Result<Self, rally_sim::StageError> {
        let stage = Arc::new(Stage::load(default_stage)?);
        let mut built_in = HashMap::new();
        if Stage::built_in_names().contains(&default_stage) {
            built_in.insert(default_stage.to_string(), Arc::clone(&stage));
        }
        Ok(Self {
            default_stage: stage,
            allow_stage_files,
            built_in: Mutex::new(built_in),
        })
    }

    pub fn default_stage(&self) -> &Arc<Stage> {
        &self.default_stage
    }

    /// The stage a Hello asks for: empty means the default, then built-in names, then (only
    /// if the server allows it) a file path.
    fn resolve(&self, requested: &str) -> Result<Arc<Stage>, ProtocolError> {
        if requested.is_empty() {
            return Ok(Arc::clone(&self.default_stage));
        }
        let built_in_names = Stage::built_in_names();
        if built_in_names.contains(&requested) {
            // A poisoned lock only means another session panicked mid-insert; the map is
            // still a valid cache.
            let mut cache = self
                .built_in
                .lock()
                .unwrap_or_else(|poisoned| poisoned.into_inner());
            if let Some(stage) = cache.get(requested) {
                return Ok(Arc::clone(stage));
            }
            let stage = Arc::new(Stage::load(requested).map_err(|err| {
                ProtocolError::new(ErrorCode::Internal, format!("built-in stage: {err}"))
            })?);
            cache.insert(requested.to_string(), Arc::clone(&stage));
            return Ok(stage);
        }
        if !self.allow_stage_files {
            return Err(ProtocolError::new(
                ErrorCode::UnknownStage,
                format!(
                    "no built-in stage {requested:?} (one of {}); this server does not load \
                     stage files (start it with --allow-stage-files)",
                    built_in_names.join(", ")
                ),
            ));
        }
        match Stage::load(requested) {
            Ok(stage) => Ok(Arc::new(stage)),
            Err(err @ rally_sim::StageError::NotFound { .. }) => {
                Err(ProtocolError::new(ErrorCode::UnknownStage, err.to_string()))
            }
            Err(err) => Err(ProtocolError::new(
                ErrorCode::InvalidArgument,
                format!("stage file refused: {err}"),
            )),
        }
    }
}

/// Limits every session of a server applies to its Hello.
#[derive(Clone, Debug, PartialEq)]
pub struct SessionLimits {
    /// Accepted image width and height, pixels.
    pub image_side: RangeInclusive<u32>,
}

impl Default for SessionLimits {
    fn default() -> Self {
        Self {
            image_side: 16..=1024,
        }
    }
}

/// What the server does after handling one message.
#[derive(Debug, PartialEq)]
pub enum Outcome {
    /// Send this answer and wait for the next message.
    Reply(game::ServerMessage),
    /// The client said Close: end the connection without answering.
    Close,
}

/// Where a session is in the protocol.
enum State {
    AwaitingHello,
    Playing {
        game: Box<Game>,
        respawn: RespawnStrategy,
        checkpoints: usize,
        run: Run,
    },
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Run {
    NotStarted,
    Running,
    Ended,
}

/// One connection's game session. Every error is final: the server sends it and closes.
pub struct GameSession {
    catalog: Arc<StageCatalog>,
    limits: SessionLimits,
    state: State,
}

impl GameSession {
    pub fn new(catalog: Arc<StageCatalog>, limits: SessionLimits) -> Self {
        Self {
            catalog,
            limits,
            state: State::AwaitingHello,
        }
    }

    /// Handles one client message.
    pub fn handle(&mut self, message: game::ClientMessage) -> Result<Outcome, ProtocolError> {
        let body = message.body.ok_or_else(|| {
            ProtocolError::new(
                ErrorCode::Malformed,
                "message with no body: empty, or a message type this server does not know",
            )
        })?;
        let answer = match body {
            Body::Hello(hello) => self.hello(hello)?,
            Body::Reset(reset) => self.reset(reset)?,
            Body::Step(step) => self.step(step)?,
            Body::Close(_) => return Ok(Outcome::Close),
        };
        Ok(Outcome::Reply(game::ServerMessage { body: Some(answer) }))
    }

    fn hello(&mut self, hello: game::Hello) -> Result<server_message::Body, ProtocolError> {
        if matches!(self.state, State::Playing { .. }) {
            return Err(unexpected("a second Hello; a connection has exactly one"));
        }
        if hello.protocol_version != PROTOCOL_VERSION {
            return Err(ProtocolError::new(
                ErrorCode::UnsupportedVersion,
                format!(
                    "protocol version {} is not supported; this server speaks {PROTOCOL_VERSION}",
                    hello.protocol_version
                ),
            ));
        }
        let width = self.image_side("image_width", hello.image_width)?;
        let height = self.image_side("image_height", hello.image_height)?;
        let respawn = match RespawnStrategy::try_from(hello.respawn) {
            Ok(RespawnStrategy::Unspecified) => RespawnStrategy::Start,
            Ok(respawn) => respawn,
            Err(_) => {
                return Err(ProtocolError::new(
                    ErrorCode::InvalidArgument,
                    format!("unknown respawn strategy {}", hello.respawn),
                ))
            }
        };
        let stage = self.catalog.resolve(&hello.stage)?;
        let config = GameConfig {
            image_width: width,
            image_height: height,
            seed: hello.seed,
            ..GameConfig::default()
        };
        let game = Game::new(Arc::clone(&stage), config).map_err(|err| {
            ProtocolError::new(
                ErrorCode::InvalidArgument,
                format!("the game refused: {err}"),
            )
        })?;
        let welcome = game::Welcome {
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
        };
        self.state = State::Playing {
            game: Box::new(game),
            respawn,
            checkpoints: stage.checkpoints_m().len(),
            run: Run::NotStarted,
        };
        Ok(server_message::Body::Welcome(welcome))
    }

    fn image_side(&self, field: &str, requested: u32) -> Result<u32, ProtocolError> {
        let (min, max) = (
            *self.limits.image_side.start(),
            *self.limits.image_side.end(),
        );
        // Zero is protobuf's unset value and must always be safe: the default side, brought into
        // this server's range (a server started with --max-image-side 64 gives 64).
        let side = if requested == 0 {
            DEFAULT_IMAGE_SIDE.clamp(min, max.max(min))
        } else {
            requested
        };
        if !self.limits.image_side.contains(&side) {
            return Err(ProtocolError::new(
                ErrorCode::InvalidArgument,
                format!(
                    "{field} {side} is outside {}..={}",
                    self.limits.image_side.start(),
                    self.limits.image_side.end()
                ),
            ));
        }
        Ok(side)
    }

    fn reset(&mut self, reset: game::Reset) -> Result<server_message::Body, ProtocolError> {
        let State::Playing {
            game,
            respawn,
            checkpoints,
            run,
        } = &mut self.state
        else {
            return Err(unexpected("Reset before Hello"));
        };
        let kind = ResetKind::try_from(reset.kind).map_err(|_| {
            ProtocolError::new(
                ErrorCode::InvalidArgument,
                format!("unknown reset kind {}", reset.kind),
            )
        })?;
        let position = match kind {
            ResetKind::Default => match respawn {
                RespawnStrategy::RandomCheckpoint => ResetPosition::RandomCheckpoint,
                _ => ResetPosition::Start,
            },
            ResetKind::Start => ResetPosition::Start,
            ResetKind::RandomCheckpoint => ResetPosition::RandomCheckpoint,
            ResetKind::Checkpoint => {
                let index = reset.checkpoint as usize;
                if index >= *checkpoints {
                    return Err(ProtocolError::new(
                        ErrorCode::InvalidArgument,
                        format!(
                            "checkpoint {index} does not exist; this stage has {checkpoints} \
                             (0..={})",
                            checkpoints.saturating_sub(1)
                        ),
                    ));
                }
                ResetPosition::Checkpoint(index)
            }
        };
        let frame = game.reset(position).map_err(internal)?;
        Ok(observe(frame, run))
    }

    fn step(&mut self, step: game::Step) -> Result<server_message::Body, ProtocolError> {
        let State::Playing { game, run, .. } = &mut self.state else {
            return Err(unexpected("Step before Hello"));
        };
        match run {
            Run::NotStarted => return Err(unexpected("Step before Reset")),
            Run::Ended => {
                return Err(unexpected(
                    "Step after the run ended (done = true); send Reset to start a new run",
                ))
            }
            Run::Running => {}
        }
        let controls = match step.control {
            Some(step::Control::ActionClass(class)) => {
                controls::control_class(class).ok_or_else(|| {
                    ProtocolError::new(
                        ErrorCode::InvalidControl,
                        format!(
                            "action class {class} does not exist (0..={})",
                            controls::NUM_CLASSES - 1
                        ),
                    )
                })?
            }
            Some(step::Control::Controls(c)) => {
                Controls::new(c.steering, c.gas, c.brake, c.hand_brake)
                    .validate()
                    .map_err(|err| ProtocolError::new(ErrorCode::InvalidControl, err.to_string()))?
            }
            None => {
                return Err(ProtocolError::new(
                    ErrorCode::InvalidControl,
                    "Step without a control: set action_class or controls",
                ))
            }
        };
        let frame = game.step(controls).map_err(internal)?;
        Ok(observe(frame, run))
    }
}

fn unexpected(what: &str) -> ProtocolError {
    ProtocolError::new(ErrorCode::UnexpectedMessage, what)
}

fn internal(err: rally_sim::SimError) -> ProtocolError {
    ProtocolError::new(ErrorCode::Internal, format!("the game failed: {err}"))
}

/// Turns a game frame into an Observation and records whether the run goes on.
fn observe(frame: rally_sim::Frame, run: &mut Run) -> server_message::Body {
    let end_reason = frame.end.map_or(game::EndReason::None, end_reason_to_proto);
    *run = if frame.end.is_some() {
        Run::Ended
    } else {
        Run::Running
    };
    server_message::Body::Observation(game::Observation {
        frame: frame.frame,
        image: frame.image,
        telemetry: Some(telemetry_to_proto(&frame.telemetry)),
        done: frame.end.is_some(),
        end_reason: end_reason as i32,
    })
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

//! One client's game session: the protocol state machine (Hello, then Reset and Step in
//! lock-step) around one game instance. No I/O here: the server feeds it decoded messages.

use crate::error::ProtocolError;
use crate::play::{self, Played, MAX_STEP_REPEAT};
use rally_proto::game::{
    self, client_message::Body, server_message, step, ErrorCode, ResetKind, RespawnStrategy,
    PROTOCOL_VERSION,
};
use rally_sim::controls::{self, Controls};
use rally_sim::{Game, GameConfig, ResetPosition};
use std::ops::RangeInclusive;
use std::sync::Arc;

// The conversions moved to `play`, beside the stepping they serve; still importable from here.
pub use crate::play::{end_reason_to_proto, surface_to_proto, telemetry_to_proto};
// The catalog has its own module; still importable from here.
pub use crate::catalog::StageCatalog;

/// Image side used when a Hello leaves the size at 0 (clamped to the server's range).
pub const DEFAULT_IMAGE_SIDE: u32 = 84;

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
        let welcome = play::welcome(&stage, width, height);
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
        let played = play::reset(game, position).map_err(internal)?;
        Ok(observe(played, run))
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
        // Zero is protobuf's unset value: a client from before `repeat` means one frame.
        let repeat = match step.repeat {
            0 => 1,
            repeat @ 1..=MAX_STEP_REPEAT => repeat,
            repeat => {
                return Err(ProtocolError::new(
                    ErrorCode::InvalidRepeat,
                    format!(
                        "repeat {repeat} is over this server's cap of {MAX_STEP_REPEAT} frames \
                         per Step"
                    ),
                ))
            }
        };
        let played = play::hold(game, controls, repeat, None).map_err(internal)?;
        Ok(observe(played, run))
    }
}

fn unexpected(what: &str) -> ProtocolError {
    ProtocolError::new(ErrorCode::UnexpectedMessage, what)
}

fn internal(err: rally_sim::SimError) -> ProtocolError {
    ProtocolError::new(ErrorCode::Internal, format!("the game failed: {err}"))
}

/// The Observation as the server's answer; records whether the run goes on.
fn observe(played: Played, run: &mut Run) -> server_message::Body {
    *run = if played.observation.done {
        Run::Ended
    } else {
        Run::Running
    };
    server_message::Body::Observation(played.observation)
}

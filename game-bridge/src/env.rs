//! One game a policy drives, whether over TCP ([`GameClient`]) or in-process ([`LocalGame`]):
//! the [`Environment`] trait. Both answer alike: the same seed and actions give the same
//! frames, byte for byte, because both run the game through the same code as the server.
//!
//! A step is split into [`Environment::start_step`] and [`Environment::finish_step`] so that
//! one thread can start the steps of several games before waiting for any: over TCP the
//! servers then run their frames in parallel.

use crate::client::{GameClient, GameFrame, ResetTo, SessionOptions};
use crate::error::ClientError;
use crate::play::{self, ControlFilter, MAX_STEP_REPEAT};
use crate::session::DEFAULT_IMAGE_SIDE;
use rally_proto::game::{RespawnStrategy, Telemetry, Welcome};
use rally_sim::controls::{self, ControlError, Controls};
use rally_sim::{Game, GameConfig, ResetPosition, Stage};
use std::sync::Arc;

/// One game a policy drives, over TCP or in-process.
pub trait Environment {
    /// The session's facts: stage name, stage length, checkpoints, image size, frame rate (the
    /// Welcome).
    fn welcome(&self) -> &Welcome;

    /// Where the game runs, for messages about it: the server's address over TCP, `None` for
    /// a game in this process.
    fn address(&self) -> Option<std::net::SocketAddr> {
        None
    }

    /// Starts a run; returns its first frame.
    fn reset(&mut self, to: ResetTo) -> Result<GameFrame, EnvError>;

    /// Starts holding `action` for `repeat` frames (1..=[`MAX_STEP_REPEAT`]);
    /// [`finish_step`](Self::finish_step) returns the result. Split so that a caller can start
    /// the step of several games before waiting for any.
    fn start_step(&mut self, action: StepAction, repeat: u32) -> Result<(), EnvError>;

    /// The result of the step [`start_step`](Self::start_step) started.
    fn finish_step(&mut self) -> Result<Stepped, EnvError>;

    /// [`start_step`](Self::start_step), then [`finish_step`](Self::finish_step).
    fn step(&mut self, action: StepAction, repeat: u32) -> Result<Stepped, EnvError> {
        self.start_step(action, repeat)?;
        self.finish_step()
    }
}

/// What a step holds for its frames.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum StepAction {
    /// One of the 32 control classes, 0..32.
    Class(u32),
    Controls(Controls),
}

impl StepAction {
    /// The controls this action means; refuses a class past the table and values out of range,
    /// as a server would.
    pub fn controls(self) -> Result<Controls, EnvError> {
        match self {
            StepAction::Class(class) => {
                controls::control_class(class).ok_or(EnvError::InvalidActionClass { class })
            }
            StepAction::Controls(controls) => {
                controls.validate().map_err(EnvError::InvalidControls)
            }
        }
    }
}

/// What a step ran.
#[derive(Clone, Debug, PartialEq)]
pub struct Stepped {
    /// The last frame run, with its image.
    pub frame: GameFrame,
    /// Telemetry of every frame run, in order; the last is `frame.telemetry`. As many as the
    /// step's repeat, fewer when the run ended first.
    pub frames: Vec<Telemetry>,
}

/// Why an environment could not reset or step.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The game server or the connection to it failed.
    #[error(transparent)]
    Client(ClientError),
    /// The in-process game refused or failed.
    #[error("the game failed: {0}")]
    Game(#[from] rally_sim::SimError),
    #[error("repeat {repeat} is outside 1..={MAX_STEP_REPEAT}")]
    InvalidRepeat { repeat: u32 },
    #[error("action class {class} does not exist (0..={})", controls::NUM_CLASSES - 1)]
    InvalidActionClass { class: u32 },
    #[error("invalid controls: {0}")]
    InvalidControls(#[source] ControlError),
    /// A step or reset while a started step is still to be finished.
    #[error("a step is in flight: finish_step before the next step or reset")]
    StepInFlight,
    #[error("no step is in flight: start_step first, then finish_step")]
    NoStepInFlight,
}

impl From<ClientError> for EnvError {
    /// The client's own misuse errors are the environment's, whatever the implementation.
    fn from(err: ClientError) -> Self {
        match err {
            ClientError::StepInFlight => EnvError::StepInFlight,
            ClientError::NoStepInFlight => EnvError::NoStepInFlight,
            err => EnvError::Client(err),
        }
    }
}

impl EnvError {
    /// Whether a new environment (a new connection) may succeed where this one failed.
    pub fn is_retryable(&self) -> bool {
        match self {
            EnvError::Client(err) => err.is_retryable(),
            _ => false,
        }
    }
}

/// Checks what every environment refuses before it starts a step.
fn check_step(action: StepAction, repeat: u32) -> Result<Controls, EnvError> {
    if !(1..=MAX_STEP_REPEAT).contains(&repeat) {
        return Err(EnvError::InvalidRepeat { repeat });
    }
    action.controls()
}

impl Environment for GameClient {
    fn welcome(&self) -> &Welcome {
        GameClient::welcome(self)
    }

    fn address(&self) -> Option<std::net::SocketAddr> {
        self.peer_addr()
    }

    fn reset(&mut self, to: ResetTo) -> Result<GameFrame, EnvError> {
        Ok(GameClient::reset(self, to)?)
    }

    /// Refuses a bad repeat or action here, with the connection still usable, rather than
    /// letting the server refuse it and close.
    fn start_step(&mut self, action: StepAction, repeat: u32) -> Result<(), EnvError> {
        check_step(action, repeat)?;
        Ok(self.send_step(action, repeat)?)
    }

    fn finish_step(&mut self) -> Result<Stepped, EnvError> {
        Ok(self.receive_step()?)
    }
}

/// How a [`LocalGame`] is set up: what a Hello asks for, less the stage, which is given.
#[derive(Clone, Debug, PartialEq)]
pub struct LocalOptions {
    /// Pixels; 0 means 84, as in a Hello.
    pub image_width: u32,
    pub image_height: u32,
    /// What [`ResetTo::Default`] does; `Unspecified` means the start.
    pub respawn: RespawnStrategy,
    /// Seeds the game: the same seed and the same actions give the same frames.
    pub seed: u64,
}

impl Default for LocalOptions {
    fn default() -> Self {
        Self::from(&SessionOptions::default())
    }
}

impl From<&SessionOptions> for LocalOptions {
    /// The same game a server would give a client with these options.
    fn from(options: &SessionOptions) -> Self {
        Self {
            image_width: options.image_width,
            image_height: options.image_height,
            respawn: options.respawn,
            seed: options.seed,
        }
    }
}

/// A game in this process, answering as a game server would (the same Welcome, frames and
/// telemetry for the same seed and actions) without the sockets.
pub struct LocalGame {
    game: Game,
    welcome: Welcome,
    respawn: RespawnStrategy,
    filter: Option<ControlFilter>,
    /// The last frame's telemetry, for the filter; `None` before the first reset.
    last: Option<rally_sim::Telemetry>,
    /// The step started and not yet finished: its controls and repeat.
    step_in_flight: Option<(Controls, u32)>,
}

impl LocalGame {
    pub fn new(stage: Arc<Stage>, options: &LocalOptions) -> Result<Self, EnvError> {
        // Zero is a Hello's unset size; an in-process game has no server bounds to clamp to.
        let side = |requested| match requested {
            0 => DEFAULT_IMAGE_SIDE,
            side => side,
        };
        let (width, height) = (side(options.image_width), side(options.image_height));
        let config = GameConfig {
            image_width: width,
            image_height: height,
            seed: options.seed,
            ..GameConfig::default()
        };
        let game = Game::new(Arc::clone(&stage), config)?;
        Ok(Self {
            game,
            welcome: play::welcome(&stage, width, height),
            respawn: options.respawn,
            filter: None,
            last: None,
            step_in_flight: None,
        })
    }

    /// Runs every frame's controls through `filter` first: it gets the step's controls and the
    /// telemetry of the frame before, and returns the controls the frame runs with (evaluation
    /// limits the speed this way). The frames then differ from a server's, which has no filter.
    pub fn with_control_filter(mut self, filter: ControlFilter) -> Self {
        self.filter = Some(filter);
        self
    }
}

impl Environment for LocalGame {
    fn welcome(&self) -> &Welcome {
        &self.welcome
    }

    fn reset(&mut self, to: ResetTo) -> Result<GameFrame, EnvError> {
        if self.step_in_flight.is_some() {
            return Err(EnvError::StepInFlight);
        }
        let position = match to {
            ResetTo::Default => match self.respawn {
                RespawnStrategy::RandomCheckpoint => ResetPosition::RandomCheckpoint,
                RespawnStrategy::Start | RespawnStrategy::Unspecified => ResetPosition::Start,
            },
            ResetTo::Start => ResetPosition::Start,
            ResetTo::RandomCheckpoint => ResetPosition::RandomCheckpoint,
            ResetTo::Checkpoint(index) => ResetPosition::Checkpoint(index as usize),
        };
        let played = play::reset(&mut self.game, position)?;
        self.last = Some(played.telemetry);
        Ok(GameFrame::from_observation(played.observation).0)
    }

    /// Only records the step: the frames run in [`finish_step`](Self::finish_step), since an
    /// in-process game has no other thread to run them on meanwhile.
    fn start_step(&mut self, action: StepAction, repeat: u32) -> Result<(), EnvError> {
        if self.step_in_flight.is_some() {
            return Err(EnvError::StepInFlight);
        }
        let controls = check_step(action, repeat)?;
        self.step_in_flight = Some((controls, repeat));
        Ok(())
    }

    fn finish_step(&mut self) -> Result<Stepped, EnvError> {
        let (controls, repeat) = self.step_in_flight.take().ok_or(EnvError::NoStepInFlight)?;
        let filter = match (&mut self.filter, self.last) {
            (Some(filter), Some(before)) => Some((filter, before)),
            _ => None,
        };
        let played = play::hold(&mut self.game, controls, repeat, filter)?;
        self.last = Some(played.telemetry);
        Ok(Stepped::from_observation(played.observation))
    }
}

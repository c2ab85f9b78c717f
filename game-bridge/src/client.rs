//! The blocking client actors use: one TCP connection to one game session, lock-step.
//!
//! Actor workers are plain OS threads that own a model, so the client is blocking (std::net)
//! with TCP_NODELAY and read/write timeouts. A Step can be sent and its answer received
//! separately ([`GameClient::send_step`], [`GameClient::receive_step`]), so that one thread
//! drives several games at once: it sends every game its Step, then the servers run their
//! frames in parallel while it waits for each answer. After any error the connection is
//! unusable; call [`GameClient::connect_with_backoff`] again and start with a Reset: a new
//! connection is a new game session, nothing of the old run survives.

use crate::env::{StepAction, Stepped};
use crate::error::ClientError;
use crate::frame::{self, MAX_SERVER_FRAME_LEN};
use backon::{BlockingRetryable, ExponentialBuilder};
use rally_proto::game::{
    self, client_message, server_message, step, ClientMessage, EndReason, ErrorCode, ImageFormat,
    ResetKind, RespawnStrategy, Telemetry, Welcome, PROTOCOL_VERSION,
};
use rally_sim::controls::Controls;
use std::io::{BufReader, BufWriter};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

/// What the client asks for in its Hello.
#[derive(Clone, Debug, PartialEq)]
pub struct SessionOptions {
    /// A built-in stage name, a stage file path (if the server allows files), or empty for the
    /// server's default stage.
    pub stage: String,
    pub image_width: u32,
    pub image_height: u32,
    /// What [`ResetTo::Default`] does.
    pub respawn: RespawnStrategy,
    /// Seeds the game session: the same seed and the same controls give the same observations.
    pub seed: u64,
    /// Shown in the server's logs.
    pub client_name: String,
}

impl Default for SessionOptions {
    fn default() -> Self {
        Self {
            stage: String::new(),
            image_width: 84,
            image_height: 84,
            respawn: RespawnStrategy::Start,
            seed: 0,
            client_name: String::new(),
        }
    }
}

impl SessionOptions {
    fn hello(&self) -> game::Hello {
        game::Hello {
            protocol_version: PROTOCOL_VERSION,
            stage: self.stage.clone(),
            image_width: self.image_width,
            image_height: self.image_height,
            respawn: self.respawn as i32,
            seed: self.seed,
            client_name: self.client_name.clone(),
        }
    }
}

/// Where a Reset puts the car.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResetTo {
    /// The Hello's respawn strategy.
    Default,
    Start,
    RandomCheckpoint,
    /// Checkpoint index, 0 being the start.
    Checkpoint(u32),
}

/// One frame of the game as the client receives it (the wire `Observation`, checked).
#[derive(Clone, Debug, PartialEq)]
pub struct GameFrame {
    /// Frames since the reset (0 for the Reset's answer).
    pub frame: u64,
    /// RGB8, row-major, top row first: width * height * 3 bytes.
    pub image: Vec<u8>,
    pub telemetry: Telemetry,
    /// The run has ended; the next request must be a Reset.
    pub done: bool,
    /// Why the run ended ([`EndReason::None`] while it goes on). An end reason this client does
    /// not know (a newer server's) reads as [`EndReason::GameOver`] when the run has ended.
    pub end_reason: EndReason,
    /// The game's own reward for the frames the Step ran, summed (0 in a Reset's answer);
    /// `None` when the game defines none (rally's own game: rewards come from the telemetry).
    pub reward: Option<f32>,
}

impl GameFrame {
    /// The frame an Observation holds, and the telemetry of each frame its Step ran (empty in
    /// a Reset's answer). The caller has checked the image size; a missing telemetry reads as
    /// the default.
    pub(crate) fn from_observation(observation: game::Observation) -> (Self, Vec<Telemetry>) {
        let end_reason = end_reason_of(observation.done, observation.end_reason);
        let frame = GameFrame {
            frame: observation.frame,
            image: observation.image,
            telemetry: observation.telemetry.unwrap_or_default(),
            done: observation.done,
            end_reason,
            reward: observation.reward,
        };
        (frame, observation.frames)
    }
}

/// The end reason of an observation: `done` decides whether the run ended. A reason this
/// client does not know (added by a newer version-1 server) is read as the game's own terminal
/// state, [`EndReason::GameOver`]: the run ended, the car did not crash and no clock stopped
/// it. While the run goes on the reason is [`EndReason::None`] whatever the server wrote.
pub fn end_reason_of(done: bool, wire: i32) -> EndReason {
    if !done {
        return EndReason::None;
    }
    EndReason::try_from(wire).unwrap_or(EndReason::GameOver)
}

impl Stepped {
    /// A Step's answer. A server from before `Step.repeat` sends no `frames`: its one frame is
    /// the observation's own.
    pub(crate) fn from_observation(observation: game::Observation) -> Self {
        let (frame, mut frames) = GameFrame::from_observation(observation);
        if frames.is_empty() {
            frames.push(frame.telemetry);
        }
        Self { frame, frames }
    }
}

/// How [`GameClient::connect_with_backoff`] waits between attempts.
#[derive(Clone, Debug, PartialEq)]
pub struct Backoff {
    pub initial_delay: Duration,
    pub max_delay: Duration,
    /// Each wait is this many times the previous one, up to `max_delay`.
    pub multiplier: f64,
    /// Stop trying after this long; `None` tries forever.
    pub give_up_after: Option<Duration>,
}

impl Default for Backoff {
    fn default() -> Self {
        Self {
            initial_delay: Duration::from_millis(50),
            max_delay: Duration::from_secs(2),
            multiplier: 2.0,
            give_up_after: Some(Duration::from_secs(60)),
        }
    }
}

impl Backoff {
    /// The waits between attempts, as the `backon` crate's exponential schedule.
    fn schedule(&self) -> ExponentialBuilder {
        let schedule = ExponentialBuilder::new()
            .with_min_delay(self.initial_delay)
            .with_max_delay(self.max_delay)
            .with_factor(self.multiplier as f32)
            .without_max_times();
        schedule.with_total_delay(self.give_up_after)
    }
}

/// A connection to one game session. Requests are lock-step: each waits for its answer, except
/// that a Step may be sent first and its answer received later.
pub struct GameClient {
    reader: BufReader<TcpStream>,
    writer: BufWriter<TcpStream>,
    timeout: Duration,
    welcome: Welcome,
    image_len: usize,
    /// The repeat of the Step sent whose answer is still to be received.
    step_in_flight: Option<u32>,
    /// Set by any error: the stream may hold half a message, so it is never used again.
    broken: bool,
    /// The server's address, for messages about this game.
    peer: Option<SocketAddr>,
}

impl GameClient {
    /// Connects, sends the Hello and waits for the Welcome. `timeout` bounds the connect and
    /// every later read and write.
    pub fn connect(
        addr: impl ToSocketAddrs,
        options: &SessionOptions,
        timeout: Duration,
    ) -> Result<(Self, Welcome), ClientError> {
        let stream = connect_any(addr, timeout)?;
        stream.set_nodelay(true).map_err(ClientError::Io)?;
        stream
            .set_read_timeout(Some(timeout))
            .map_err(ClientError::Io)?;
        stream
            .set_write_timeout(Some(timeout))
            .map_err(ClientError::Io)?;
        let writer = BufWriter::new(stream.try_clone().map_err(ClientError::Io)?);
        let peer = stream.peer_addr().ok();
        let mut client = Self {
            peer,
            reader: BufReader::with_capacity(64 * 1024, stream),
            writer,
            timeout,
            welcome: Welcome::default(),
            image_len: 0,
            step_in_flight: None,
            broken: false,
        };
        let answer = client.request(client_message::Body::Hello(options.hello()))?;
        let welcome = match answer {
            server_message::Body::Welcome(welcome) => welcome,
            other => return Err(client.fail(unexpected("Welcome", &other))),
        };
        if welcome.protocol_version != PROTOCOL_VERSION {
            return Err(client.fail(ClientError::Malformed(format!(
                "server speaks protocol version {}, this client {PROTOCOL_VERSION}",
                welcome.protocol_version
            ))));
        }
        if welcome.image_format() != ImageFormat::Rgb8 {
            return Err(client.fail(ClientError::Malformed(format!(
                "unsupported image format {}",
                welcome.image_format
            ))));
        }
        client.image_len = welcome.image_width as usize * welcome.image_height as usize * 3;
        client.welcome = welcome.clone();
        Ok((client, welcome))
    }

    /// The session's facts, as the server's Welcome gave them.
    pub fn welcome(&self) -> &Welcome {
        &self.welcome
    }

    /// The game server's address.
    pub fn peer_addr(&self) -> Option<SocketAddr> {
        self.peer
    }

    /// [`connect`](Self::connect), retried with exponential backoff while the failure is
    /// retryable (server down, restarting, busy). Gives up on permanent refusals at once.
    pub fn connect_with_backoff(
        addr: impl ToSocketAddrs + Clone,
        options: &SessionOptions,
        timeout: Duration,
        backoff: &Backoff,
    ) -> Result<(Self, Welcome), ClientError> {
        let started = Instant::now();
        let mut attempt = 1u32;
        (|| Self::connect(addr.clone(), options, timeout))
            .retry(backoff.schedule())
            .sleep(std::thread::sleep)
            // The schedule bounds the time spent waiting; this bounds the attempts too (each
            // may take up to `timeout`).
            .when(|err| {
                err.is_retryable()
                    && backoff
                        .give_up_after
                        .is_none_or(|limit| started.elapsed() < limit)
            })
            .notify(|err, delay| {
                tracing::debug!(attempt, ?delay, "game server not reachable yet: {err}");
                attempt += 1;
            })
            .call()
    }

    /// Starts a new run and returns its first observation.
    pub fn reset(&mut self, to: ResetTo) -> Result<GameFrame, ClientError> {
        let (kind, checkpoint) = match to {
            ResetTo::Default => (ResetKind::Default, 0),
            ResetTo::Start => (ResetKind::Start, 0),
            ResetTo::RandomCheckpoint => (ResetKind::RandomCheckpoint, 0),
            ResetTo::Checkpoint(index) => (ResetKind::Checkpoint, index),
        };
        self.observe(client_message::Body::Reset(game::Reset {
            kind: kind as i32,
            checkpoint,
        }))
    }

    /// Advances one frame with one of the 32 control classes.
    pub fn step_class(&mut self, class: u32) -> Result<GameFrame, ClientError> {
        Ok(self.step_repeat(StepAction::Class(class), 1)?.frame)
    }

    /// Advances one frame with continuous controls.
    pub fn step(&mut self, controls: Controls) -> Result<GameFrame, ClientError> {
        Ok(self.step_repeat(StepAction::Controls(controls), 1)?.frame)
    }

    /// Holds `action` for `repeat` frames (0 means 1; the server refuses more than its cap,
    /// [`MAX_STEP_REPEAT`](crate::MAX_STEP_REPEAT) on rally servers) and returns the last
    /// frame with the telemetry of every frame run. Fewer frames run when the run ends.
    pub fn step_repeat(&mut self, action: StepAction, repeat: u32) -> Result<Stepped, ClientError> {
        self.send_step(action, repeat)?;
        self.receive_step()
    }

    /// Sends a Step without waiting for its answer; [`receive_step`](Self::receive_step)
    /// returns it. Any other request before then is refused with
    /// [`ClientError::StepInFlight`], since the next answer on the wire is the Step's.
    pub fn send_step(&mut self, action: StepAction, repeat: u32) -> Result<(), ClientError> {
        if self.broken {
            return Err(ClientError::Broken);
        }
        if self.step_in_flight.is_some() {
            return Err(ClientError::StepInFlight);
        }
        let control = match action {
            StepAction::Class(class) => step::Control::ActionClass(class),
            StepAction::Controls(controls) => step::Control::Controls(game::Controls {
                steering: controls.steering,
                gas: controls.gas,
                brake: controls.brake,
                hand_brake: controls.hand_brake,
            }),
        };
        self.send(client_message::Body::Step(game::Step {
            control: Some(control),
            repeat,
        }))?;
        self.step_in_flight = Some(repeat.max(1));
        Ok(())
    }

    /// Waits for the answer to the Step [`send_step`](Self::send_step) sent. Without one in
    /// flight it fails at once with [`ClientError::NoStepInFlight`] rather than wait for an
    /// answer that never comes.
    pub fn receive_step(&mut self) -> Result<Stepped, ClientError> {
        if self.broken {
            return Err(ClientError::Broken);
        }
        let repeat = self
            .step_in_flight
            .take()
            .ok_or(ClientError::NoStepInFlight)?;
        let observation = self.receive_observation()?;
        let stepped = Stepped::from_observation(observation);
        let ran = stepped.frames.len();
        if ran > repeat as usize {
            return Err(self.fail(ClientError::Malformed(format!(
                "a Step of repeat {repeat} ran {ran} frames"
            ))));
        }
        // A server from before `repeat` runs one frame whatever was asked: that is not the
        // trajectory the caller meant to play, so it is not passed off as one.
        if ran < repeat as usize && !stepped.frame.done {
            return Err(self.fail(ClientError::Malformed(format!(
                "a Step of repeat {repeat} ran only {ran} frame(s) and the run goes on \
                 (does the server predate Step.repeat?)"
            ))));
        }
        Ok(stepped)
    }

    /// Says goodbye; the server ends the session without answering.
    pub fn close(mut self) -> Result<(), ClientError> {
        if self.broken {
            return Ok(());
        }
        self.send(client_message::Body::Close(game::Close {}))
    }

    fn observe(&mut self, body: client_message::Body) -> Result<GameFrame, ClientError> {
        self.send_request(body)?;
        let observation = self.receive_observation()?;
        Ok(GameFrame::from_observation(observation).0)
    }

    /// Reads the next answer, which must be an Observation of this session's image size.
    fn receive_observation(&mut self) -> Result<game::Observation, ClientError> {
        let observation = match self.receive()? {
            server_message::Body::Observation(observation) => observation,
            other => return Err(self.fail(unexpected("Observation", &other))),
        };
        if observation.image.len() != self.image_len {
            return Err(self.fail(ClientError::Malformed(format!(
                "image of {} bytes, expected {}",
                observation.image.len(),
                self.image_len
            ))));
        }
        if observation.telemetry.is_none() {
            return Err(self.fail(ClientError::Malformed(
                "observation without telemetry".into(),
            )));
        }
        Ok(observation)
    }

    /// Sends one message and reads its answer; an `Error` answer becomes `Err`.
    fn request(&mut self, body: client_message::Body) -> Result<server_message::Body, ClientError> {
        self.send_request(body)?;
        self.receive()
    }

    /// Sends a request that is answered at once; refused while a Step's answer is due, which
    /// the request's answer would be mistaken for.
    fn send_request(&mut self, body: client_message::Body) -> Result<(), ClientError> {
        if self.step_in_flight.is_some() && !self.broken {
            return Err(ClientError::StepInFlight);
        }
        self.send(body)
    }

    /// Reads the next server message; an `Error` becomes `Err`.
    fn receive(&mut self) -> Result<server_message::Body, ClientError> {
        let answer: game::ServerMessage = frame::read_frame(&mut self.reader, MAX_SERVER_FRAME_LEN)
            .map_err(|err| self.fail(ClientError::from_frame_error(err, self.timeout)))?;
        match answer.body {
            Some(server_message::Body::Error(error)) => Err(self.fail(ClientError::Protocol {
                code: ErrorCode::try_from(error.code).unwrap_or(ErrorCode::Unspecified),
                message: error.message,
            })),
            Some(body) => Ok(body),
            None => Err(self.fail(ClientError::Malformed("server message with no body".into()))),
        }
    }

    fn send(&mut self, body: client_message::Body) -> Result<(), ClientError> {
        if self.broken {
            return Err(ClientError::Broken);
        }
        let message = ClientMessage { body: Some(body) };
        frame::write_frame(&mut self.writer, &message).map_err(|err| {
            let err = if crate::error::is_timeout(&err) {
                ClientError::Timeout(self.timeout)
            } else {
                ClientError::Io(err)
            };
            self.fail(err)
        })
    }

    fn fail(&mut self, err: ClientError) -> ClientError {
        self.broken = true;
        err
    }
}

fn unexpected(wanted: &str, got: &server_message::Body) -> ClientError {
    let got = match got {
        server_message::Body::Welcome(_) => "Welcome",
        server_message::Body::Observation(_) => "Observation",
        server_message::Body::Error(_) => "Error",
    };
    ClientError::Malformed(format!("expected {wanted}, got {got}"))
}

/// Tries each address `addr` resolves to, like `TcpStream::connect`, but with a timeout.
fn connect_any(addr: impl ToSocketAddrs, timeout: Duration) -> Result<TcpStream, ClientError> {
    let addrs: Vec<SocketAddr> = addr.to_socket_addrs().map_err(ClientError::Io)?.collect();
    let mut last_error = None;
    for addr in &addrs {
        match TcpStream::connect_timeout(addr, timeout) {
            Ok(stream) => return Ok(stream),
            Err(err) => last_error = Some(err),
        }
    }
    Err(match last_error {
        Some(err) if crate::error::is_timeout(&err) => ClientError::Timeout(timeout),
        Some(err) => ClientError::Io(err),
        None => ClientError::Io(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "the address resolved to nothing",
        )),
    })
}

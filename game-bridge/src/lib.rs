//! The game bridge: a TCP server that hosts rally game sessions, and the client actors use.
//! Frames are a 4-byte big-endian length followed by one `rally.game.v1` protobuf message.
//!
//! The protocol is written down in `docs/game-bridge-protocol.md`; [`server`] implements its
//! server side on tokio, [`client`] a blocking client for actor threads. [`env`](mod@env) puts the client
//! and an in-process game behind one [`Environment`] trait.

pub mod catalog;
pub mod client;
mod connection;
pub mod env;
pub mod error;
pub mod frame;
pub mod play;
pub mod server;
pub mod session;

pub use client::{Backoff, GameClient, GameFrame, ResetTo, SessionOptions};
pub use env::{EnvError, Environment, LocalGame, LocalOptions, StepAction, Stepped};
pub use error::{ClientError, ProtocolError};
pub use play::{ControlFilter, MAX_STEP_REPEAT};
pub use server::{Server, ServerConfig, ServerError, ServerHandle};

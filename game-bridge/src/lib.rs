//! The game bridge: a TCP server that hosts rally game sessions, and the client actors use.
//! Frames are a 4-byte big-endian length followed by one `rally.game.v1` protobuf message.
//!
//! The protocol is written down in `docs/game-bridge-protocol.md`; [`server`] implements its
//! server side on tokio, [`client`] a blocking client for actor threads.

pub mod client;
mod connection;
pub mod error;
pub mod frame;
pub mod server;
pub mod session;

pub use client::{Backoff, GameClient, GameFrame, ResetTo, SessionOptions};
pub use error::{ClientError, ProtocolError};
pub use server::{Server, ServerConfig, ServerError, ServerHandle};

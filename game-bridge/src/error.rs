//! The two error types: what the server tells a client ([`ProtocolError`], sent as an `Error`
//! message), and what the client library returns to its caller ([`ClientError`]).

use crate::frame::FrameError;
use rally_proto::game::{self, ErrorCode};
use std::io;

/// A refusal the server sends as `Error { code, message }` before closing the connection.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{}: {message}", code.as_str_name())]
pub struct ProtocolError {
    pub code: ErrorCode,
    pub message: String,
}

impl ProtocolError {
    pub fn new(code: ErrorCode, message: impl Into<String>) -> Self {
        Self {
            code,
            message: message.into(),
        }
    }

    /// The wire form of this error.
    pub fn to_message(&self) -> game::ServerMessage {
        game::ServerMessage {
            body: Some(game::server_message::Body::Error(game::Error {
                code: self.code as i32,
                message: self.message.clone(),
            })),
        }
    }

    /// What a failed frame read means to the server; `None` when the client simply left.
    pub fn from_frame_error(err: &FrameError) -> Option<Self> {
        match err {
            FrameError::Closed => None,
            FrameError::Truncated { .. } | FrameError::Decode(_) => {
                Some(Self::new(ErrorCode::Malformed, err.to_string()))
            }
            FrameError::TooLarge { .. } => {
                Some(Self::new(ErrorCode::FrameTooLarge, err.to_string()))
            }
            FrameError::Io(io_err) if is_timeout(io_err) => {
                Some(Self::new(ErrorCode::Timeout, err.to_string()))
            }
            FrameError::Io(_) => None,
        }
    }
}

/// Whether an I/O error is a read or write timeout (platforms differ in which kind they use).
pub(crate) fn is_timeout(err: &io::Error) -> bool {
    matches!(
        err.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
    )
}

/// What can go wrong for a [`GameClient`](crate::client::GameClient).
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// Connecting, reading or writing failed (refused, reset, broken pipe...).
    #[error("game connection failed: {0}")]
    Io(#[source] io::Error),
    /// The server did not answer within the client's timeout.
    #[error("the game server did not answer within {0:?}")]
    Timeout(std::time::Duration),
    /// The server refused a request with an `Error` message and closed the connection.
    #[error("the game server refused: {}: {message}", code.as_str_name())]
    Protocol { code: ErrorCode, message: String },
    /// The server sent something this client cannot make sense of.
    #[error("the game server sent a malformed answer: {0}")]
    Malformed(String),
    /// The server closed the connection without saying why.
    #[error("the game server closed the connection")]
    Closed,
    /// An earlier error left this connection unusable; connect again.
    #[error("this game connection failed earlier; connect again (and Reset)")]
    Broken,
    /// A request while a Step's answer is still to be received. Nothing was sent: the
    /// connection is still usable.
    #[error("a Step's answer is still to be received (receive_step) before the next request")]
    StepInFlight,
    /// `receive_step` without a Step sent. Nothing was read: the connection is still usable.
    #[error("no Step is in flight: send_step first, then receive_step")]
    NoStepInFlight,
}

impl ClientError {
    /// Whether connecting again later may succeed: the server is down, restarting, busy or
    /// unreachable. Refusals such as an unknown stage are permanent and not retryable.
    pub fn is_retryable(&self) -> bool {
        match self {
            Self::Io(_) | Self::Timeout(_) | Self::Closed | Self::Broken => true,
            Self::Protocol { code, .. } => matches!(
                code,
                ErrorCode::ServerBusy | ErrorCode::ShuttingDown | ErrorCode::Timeout
            ),
            Self::Malformed(_) => false,
            // The caller's own mistake, which a new connection does not mend.
            Self::StepInFlight | Self::NoStepInFlight => false,
        }
    }

    pub(crate) fn from_frame_error(err: FrameError, timeout: std::time::Duration) -> Self {
        match err {
            FrameError::Closed => Self::Closed,
            FrameError::Truncated { .. } => Self::Io(io::Error::new(
                io::ErrorKind::UnexpectedEof,
                err.to_string(),
            )),
            FrameError::TooLarge { .. } | FrameError::Decode(_) => Self::Malformed(err.to_string()),
            FrameError::Io(io_err) if is_timeout(&io_err) => Self::Timeout(timeout),
            FrameError::Io(io_err) => Self::Io(io_err),
        }
    }
}

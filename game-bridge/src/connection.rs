//! Serves one TCP connection: reads frames, lets its [`GameSession`] answer them, writes the
//! answers, and closes on the first error. Each connection runs on its own thread.

use crate::error::ProtocolError;
use crate::frame::{self, FrameCodec, FrameError, MAX_CLIENT_FRAME_LEN};
use crate::session::{GameSession, Outcome};
use futures_util::StreamExt;
use rally_proto::game::{client_message::Body, ClientMessage, ErrorCode, ServerMessage};
use std::net::SocketAddr;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::net::TcpStream;
use tokio_util::codec::FramedRead;
use tokio_util::sync::CancellationToken;

/// How long a closing connection keeps reading (and discarding) what the client still sends.
/// Closing a socket with unread input makes the kernel send RST, which can destroy the Error
/// message before the client reads it; draining first lets the FIN arrive after the Error.
const LINGER: Duration = Duration::from_millis(500);

/// One client connection.
pub(crate) struct Connection {
    peer: SocketAddr,
    reader: FramedRead<OwnedReadHalf, FrameCodec<ClientMessage>>,
    writer: OwnedWriteHalf,
    /// Bounds both the wait for the next message and the wait to hand over an answer.
    idle_timeout: Duration,
}

impl Connection {
    pub(crate) fn new(stream: TcpStream, peer: SocketAddr, idle_timeout: Duration) -> Self {
        // Lock-step small messages: Nagle's algorithm would add delay to every answer.
        if let Err(err) = stream.set_nodelay(true) {
            tracing::debug!(%peer, "could not set TCP_NODELAY: {err}");
        }
        let (read_half, write_half) = stream.into_split();
        Self {
            peer,
            reader: FramedRead::new(read_half, FrameCodec::new(MAX_CLIENT_FRAME_LEN)),
            writer: write_half,
            idle_timeout,
        }
    }

    /// Serves the session until the client closes, an error, or `shutdown`.
    pub(crate) async fn serve(mut self, mut session: GameSession, shutdown: CancellationToken) {
        let peer = self.peer;
        loop {
            let read = tokio::select! {
                _ = shutdown.cancelled() => None,
                read = tokio::time::timeout(self.idle_timeout, self.reader.next()) => {
                    // The end of the stream between two frames is a clean close.
                    Some(read.map(|next| next.unwrap_or(Err(FrameError::Closed))))
                }
            };
            let Some(read) = read else {
                let err =
                    ProtocolError::new(ErrorCode::ShuttingDown, "the game server is stopping");
                self.refuse(&err).await;
                return;
            };
            let message = match read {
                Ok(Ok(message)) => message,
                Ok(Err(err)) => {
                    match ProtocolError::from_frame_error(&err) {
                        Some(refusal) => {
                            tracing::warn!(%peer, "closing: {refusal}");
                            self.refuse(&refusal).await;
                        }
                        None => tracing::info!(%peer, "client left: {err}"),
                    }
                    return;
                }
                Err(_elapsed) => {
                    let err = ProtocolError::new(
                        ErrorCode::Timeout,
                        format!("no complete message within {:?}", self.idle_timeout),
                    );
                    tracing::warn!(%peer, "closing: {err}");
                    self.refuse(&err).await;
                    return;
                }
            };
            if let Some(Body::Hello(hello)) = &message.body {
                tracing::info!(
                    %peer,
                    client = %hello.client_name,
                    stage = %hello.stage,
                    seed = hello.seed,
                    "hello"
                );
            }
            // The game runs inline: this thread and its runtime serve this connection alone,
            // so a step stalls nobody else. A panic in the game ends the session, not the server.
            let handled =
                std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| session.handle(message)));
            let outcome = match handled {
                Ok(outcome) => outcome,
                Err(_panic) => {
                    tracing::error!(%peer, "the game panicked; ending this session");
                    let err = ProtocolError::new(ErrorCode::Internal, "the game failed");
                    self.refuse(&err).await;
                    return;
                }
            };
            match outcome {
                Ok(Outcome::Reply(answer)) => {
                    if let Err(err) = self.send(&answer).await {
                        tracing::info!(%peer, "client left while answered: {err}");
                        return;
                    }
                }
                Ok(Outcome::Close) => {
                    tracing::info!(%peer, "client closed the session");
                    return;
                }
                Err(refusal) => {
                    tracing::warn!(%peer, "closing: {refusal}");
                    self.refuse(&refusal).await;
                    return;
                }
            }
        }
    }

    async fn send(&mut self, message: &ServerMessage) -> std::io::Result<()> {
        let write = frame::write_frame_async(&mut self.writer, message);
        match tokio::time::timeout(self.idle_timeout, write).await {
            Ok(result) => result,
            Err(_elapsed) => Err(std::io::Error::new(
                std::io::ErrorKind::TimedOut,
                "the client did not read its answer in time",
            )),
        }
    }

    /// Sends the Error where the connection still allows, then closes politely.
    pub(crate) async fn refuse(mut self, err: &ProtocolError) {
        if self.send(&err.to_message()).await.is_err() {
            return;
        }
        let _ = self.writer.shutdown().await;
        let mut discard = [0u8; 4096];
        let drain = async {
            while let Ok(n) = self.reader.get_mut().read(&mut discard).await {
                if n == 0 {
                    break;
                }
            }
        };
        let _ = tokio::time::timeout(LINGER, drain).await;
    }
}

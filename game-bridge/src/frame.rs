//! Framing: each message is a 4-byte big-endian length N, then N bytes of one protobuf message.
//!
//! The length is checked against a limit before anything is allocated, so a bogus prefix (an
//! HTTP request read as a length is about 1.2 GB) costs nothing. Blocking readers and writers
//! serve the client; async ones serve the server.

use prost::Message;
use std::io::{self, Read, Write};
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};

/// Bytes of the length prefix.
pub const HEADER_LEN: usize = 4;

/// Largest client message the server accepts. Client messages are a few dozen bytes; the
/// longest legitimate one is a Hello with a stage file path.
pub const MAX_CLIENT_FRAME_LEN: usize = 64 * 1024;

/// Largest server message the client accepts: an Observation at the largest image the server
/// allows (1024 x 1024 RGB8 = 3 MiB) plus telemetry fits easily.
pub const MAX_SERVER_FRAME_LEN: usize = 8 * 1024 * 1024;

/// Why a frame could not be read.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    /// The peer closed the connection cleanly between two frames.
    #[error("connection closed")]
    Closed,
    /// The peer closed the connection in the middle of a frame.
    #[error("connection closed mid-frame after {received} of {expected} bytes")]
    Truncated { received: usize, expected: usize },
    /// The length prefix is over the limit; the body was not read.
    #[error("frame of {len} bytes is over the limit of {limit} bytes")]
    TooLarge { len: usize, limit: usize },
    /// The body is not a valid protobuf message of the expected type.
    #[error("frame body does not decode: {0}")]
    Decode(#[from] prost::DecodeError),
    #[error(transparent)]
    Io(io::Error),
}

/// Encodes `message` with its length prefix into one buffer, so it goes out in one write.
pub fn encode_frame(message: &impl Message) -> Vec<u8> {
    let body_len = message.encoded_len();
    let mut buffer = Vec::with_capacity(HEADER_LEN + body_len);
    // Both limits are far below u32::MAX; a larger message is a bug in the sender, not input.
    let prefix = u32::try_from(body_len).expect("a frame body over 4 GiB");
    buffer.extend_from_slice(&prefix.to_be_bytes());
    message
        .encode(&mut buffer)
        .expect("a Vec grows to fit the message");
    buffer
}

/// Checks a length prefix against `limit`.
fn body_len(header: [u8; HEADER_LEN], limit: usize) -> Result<usize, FrameError> {
    let len = u32::from_be_bytes(header) as usize;
    if len > limit {
        return Err(FrameError::TooLarge { len, limit });
    }
    Ok(len)
}

/// Reads into `buffer` until it is full; tells a clean close at byte 0 from a truncation.
/// `offset` is how many bytes of the frame came before `buffer`, for the error message.
fn read_full(
    reader: &mut impl Read,
    buffer: &mut [u8],
    offset: usize,
    expected: usize,
) -> Result<(), FrameError> {
    let mut filled = 0;
    while filled < buffer.len() {
        match reader.read(&mut buffer[filled..]) {
            Ok(0) if offset + filled == 0 => return Err(FrameError::Closed),
            Ok(0) => {
                return Err(FrameError::Truncated {
                    received: offset + filled,
                    expected,
                })
            }
            Ok(n) => filled += n,
            Err(err) if err.kind() == io::ErrorKind::Interrupted => {}
            Err(err) => return Err(FrameError::Io(err)),
        }
    }
    Ok(())
}

/// Reads one frame and decodes it as `M` (blocking).
pub fn read_frame<M: Message + Default>(
    reader: &mut impl Read,
    limit: usize,
) -> Result<M, FrameError> {
    let mut header = [0u8; HEADER_LEN];
    read_full(reader, &mut header, 0, HEADER_LEN)?;
    let len = body_len(header, limit)?;
    let mut body = vec![0u8; len];
    read_full(reader, &mut body, HEADER_LEN, HEADER_LEN + len)?;
    Ok(M::decode(body.as_slice())?)
}

/// Writes one frame (blocking) and flushes it.
pub fn write_frame(writer: &mut impl Write, message: &impl Message) -> io::Result<()> {
    writer.write_all(&encode_frame(message))?;
    writer.flush()
}

/// Async twin of [`read_full`].
async fn read_full_async(
    reader: &mut (impl AsyncRead + Unpin),
    buffer: &mut [u8],
    offset: usize,
    expected: usize,
) -> Result<(), FrameError> {
    let mut filled = 0;
    while filled < buffer.len() {
        match reader.read(&mut buffer[filled..]).await {
            Ok(0) if offset + filled == 0 => return Err(FrameError::Closed),
            Ok(0) => {
                return Err(FrameError::Truncated {
                    received: offset + filled,
                    expected,
                })
            }
            Ok(n) => filled += n,
            Err(err) if err.kind() == io::ErrorKind::Interrupted => {}
            Err(err) => return Err(FrameError::Io(err)),
        }
    }
    Ok(())
}

/// Reads one frame and decodes it as `M` (async).
pub async fn read_frame_async<M: Message + Default>(
    reader: &mut (impl AsyncRead + Unpin),
    limit: usize,
) -> Result<M, FrameError> {
    let mut header = [0u8; HEADER_LEN];
    read_full_async(reader, &mut header, 0, HEADER_LEN).await?;
    let len = body_len(header, limit)?;
    let mut body = vec![0u8; len];
    read_full_async(reader, &mut body, HEADER_LEN, HEADER_LEN + len).await?;
    Ok(M::decode(body.as_slice())?)
}

/// Writes one frame (async) and flushes it.
pub async fn write_frame_async(
    writer: &mut (impl AsyncWrite + Unpin),
    message: &impl Message,
) -> io::Result<()> {
    writer.write_all(&encode_frame(message)).await?;
    writer.flush().await
}

#[cfg(test)]
mod tests {
    use super::*;
    use rally_proto::game::{client_message::Body, ClientMessage, Hello, Step};

    fn hello() -> ClientMessage {
        ClientMessage {
            body: Some(Body::Hello(Hello {
                protocol_version: 1,
                stage: "coast".into(),
                seed: 7,
                ..Default::default()
            })),
        }
    }

    #[test]
    fn frames_round_trip_back_to_back() {
        let step = ClientMessage {
            body: Some(Body::Step(Step {
                control: Some(rally_proto::game::step::Control::ActionClass(31)),
            })),
        };
        let mut wire = Vec::new();
        write_frame(&mut wire, &hello()).unwrap();
        write_frame(&mut wire, &step).unwrap();
        let body_len = hello().encoded_len();
        assert_eq!(&wire[..4], &(body_len as u32).to_be_bytes());

        let mut reader = wire.as_slice();
        let first: ClientMessage = read_frame(&mut reader, MAX_CLIENT_FRAME_LEN).unwrap();
        let second: ClientMessage = read_frame(&mut reader, MAX_CLIENT_FRAME_LEN).unwrap();
        assert_eq!(first, hello());
        assert_eq!(second, step);
        let end = read_frame::<ClientMessage>(&mut reader, MAX_CLIENT_FRAME_LEN);
        assert!(matches!(end, Err(FrameError::Closed)), "{end:?}");
    }

    #[test]
    fn the_example_frame_in_the_protocol_doc_is_exact() {
        let message = ClientMessage {
            body: Some(Body::Hello(Hello {
                protocol_version: 1,
                seed: 7,
                ..Default::default()
            })),
        };
        assert_eq!(
            encode_frame(&message),
            [0x00, 0x00, 0x00, 0x06, 0x0a, 0x04, 0x08, 0x01, 0x30, 0x07]
        );
    }

    #[test]
    fn oversized_prefix_is_refused_before_reading_the_body() {
        // "GET " read as a big-endian length.
        let wire = b"GET / HTTP/1.1\r\n";
        let result = read_frame::<ClientMessage>(&mut wire.as_slice(), MAX_CLIENT_FRAME_LEN);
        match result {
            Err(FrameError::TooLarge { len, limit }) => {
                assert_eq!(len, 0x4745_5420);
                assert_eq!(limit, MAX_CLIENT_FRAME_LEN);
            }
            other => panic!("expected TooLarge, got {other:?}"),
        }
    }

    #[test]
    fn truncated_frames_say_how_much_arrived() {
        let wire = encode_frame(&hello());
        let cut = &wire[..wire.len() - 3];
        match read_frame::<ClientMessage>(&mut &cut[..], MAX_CLIENT_FRAME_LEN) {
            Err(FrameError::Truncated { received, expected }) => {
                assert_eq!(received, wire.len() - 3);
                assert_eq!(expected, wire.len());
            }
            other => panic!("expected Truncated, got {other:?}"),
        }
        let half_header = &wire[..2];
        assert!(matches!(
            read_frame::<ClientMessage>(&mut &half_header[..], MAX_CLIENT_FRAME_LEN),
            Err(FrameError::Truncated {
                received: 2,
                expected: 4
            })
        ));
    }

    #[test]
    fn garbage_body_is_a_decode_error() {
        let wire = [0u8, 0, 0, 4, 0xff, 0xff, 0xff, 0xff];
        let result = read_frame::<ClientMessage>(&mut &wire[..], MAX_CLIENT_FRAME_LEN);
        assert!(matches!(result, Err(FrameError::Decode(_))), "{result:?}");
    }

    #[tokio::test]
    async fn async_reader_agrees_with_blocking_writer() {
        let mut wire = Vec::new();
        write_frame(&mut wire, &hello()).unwrap();
        wire.extend_from_slice(&[0, 1, 0, 1]); // a header of 65537 bytes, one over the limit
        let mut reader = wire.as_slice();
        let first: ClientMessage = read_frame_async(&mut reader, MAX_CLIENT_FRAME_LEN)
            .await
            .unwrap();
        assert_eq!(first, hello());
        let second = read_frame_async::<ClientMessage>(&mut reader, MAX_CLIENT_FRAME_LEN).await;
        assert!(matches!(
            second,
            Err(FrameError::TooLarge { len: 65537, .. })
        ));
    }
}

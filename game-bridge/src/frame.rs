//! Framing: each message is a 4-byte big-endian length N, then N bytes of one protobuf message.
//!
//! [`FrameCodec`] is tokio-util's `LengthDelimitedCodec` (which checks the length against the
//! limit before it allocates anything, so a bogus prefix such as an HTTP request, read as a
//! length of about 1.2 GB, costs nothing) plus the protobuf decoding and errors that say what was
//! wrong. The server reads through it with `FramedRead`; the blocking client with [`read_frame`],
//! which reads exactly one frame's bytes.

use bytes::BytesMut;
use prost::Message;
use std::io::{self, Read, Write};
use std::marker::PhantomData;
use tokio::io::{AsyncWrite, AsyncWriteExt};
use tokio_util::codec::{Decoder, LengthDelimitedCodec};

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
    Io(#[from] io::Error),
}

/// Decodes frames holding one `M` each, refusing lengths over a limit.
#[derive(Debug)]
pub struct FrameCodec<M> {
    lengths: LengthDelimitedCodec,
    limit: usize,
    /// Body length of the frame whose header has been read and whose body is still incomplete.
    pending_body: Option<usize>,
    message: PhantomData<fn() -> M>,
}

impl<M> FrameCodec<M> {
    pub fn new(limit: usize) -> Self {
        Self {
            lengths: LengthDelimitedCodec::builder()
                .length_field_type::<u32>()
                .big_endian()
                .max_frame_length(limit)
                .new_codec(),
            limit,
            pending_body: None,
            message: PhantomData,
        }
    }

    /// How many more bytes the frame being read needs, beyond the `buffered` ones.
    fn wanted(&self, buffered: usize) -> usize {
        match self.pending_body {
            Some(body) => body.saturating_sub(buffered),
            None => HEADER_LEN.saturating_sub(buffered),
        }
    }
}

impl<M: Message + Default> Decoder for FrameCodec<M> {
    type Item = M;
    type Error = FrameError;

    fn decode(&mut self, src: &mut BytesMut) -> Result<Option<M>, FrameError> {
        if self.pending_body.is_none() && src.len() >= HEADER_LEN {
            let header: [u8; HEADER_LEN] = src[..HEADER_LEN].try_into().expect("4 bytes");
            let len = u32::from_be_bytes(header) as usize;
            // The codec refuses this too, but its error does not say how large.
            if len > self.limit {
                return Err(FrameError::TooLarge {
                    len,
                    limit: self.limit,
                });
            }
            self.pending_body = Some(len);
        }
        match self.lengths.decode(src)? {
            Some(body) => {
                self.pending_body = None;
                Ok(Some(M::decode(body.freeze())?))
            }
            None => Ok(None),
        }
    }

    fn decode_eof(&mut self, src: &mut BytesMut) -> Result<Option<M>, FrameError> {
        if let Some(message) = self.decode(src)? {
            return Ok(Some(message));
        }
        match self.pending_body {
            // The header was consumed: `src` holds only part of the body.
            Some(body) => Err(FrameError::Truncated {
                received: HEADER_LEN + src.len(),
                expected: HEADER_LEN + body,
            }),
            None if src.is_empty() => Ok(None),
            None => Err(FrameError::Truncated {
                received: src.len(),
                expected: HEADER_LEN,
            }),
        }
    }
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

/// Reads one frame and decodes it as `M` (blocking). Reads exactly the frame's bytes, never
/// into the next frame, so it can be called on a bare stream.
pub fn read_frame<M: Message + Default>(
    reader: &mut impl Read,
    limit: usize,
) -> Result<M, FrameError> {
    let mut codec = FrameCodec::<M>::new(limit);
    let mut buffer = BytesMut::new();
    loop {
        if let Some(message) = codec.decode(&mut buffer)? {
            return Ok(message);
        }
        let start = buffer.len();
        buffer.resize(start + codec.wanted(start).max(1), 0);
        let read = loop {
            match reader.read(&mut buffer[start..]) {
                Err(err) if err.kind() == io::ErrorKind::Interrupted => {}
                other => break other,
            }
        };
        let read = read?;
        buffer.truncate(start + read);
        if read == 0 {
            return codec.decode_eof(&mut buffer)?.ok_or(FrameError::Closed);
        }
    }
}

/// Writes one frame (blocking) and flushes it.
pub fn write_frame(writer: &mut impl Write, message: &impl Message) -> io::Result<()> {
    writer.write_all(&encode_frame(message))?;
    writer.flush()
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
    use futures_util::StreamExt;
    use rally_proto::game::{client_message::Body, ClientMessage, Hello, Step};
    use tokio_util::codec::FramedRead;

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
                repeat: 0,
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
        let mut reader = wire.as_slice();
        let result = read_frame::<ClientMessage>(&mut reader, MAX_CLIENT_FRAME_LEN);
        match result {
            Err(FrameError::TooLarge { len, limit }) => {
                assert_eq!(len, 0x4745_5420);
                assert_eq!(limit, MAX_CLIENT_FRAME_LEN);
            }
            other => panic!("expected TooLarge, got {other:?}"),
        }
        assert_eq!(
            reader.len(),
            wire.len() - HEADER_LEN,
            "read past the header"
        );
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
    async fn framed_reader_agrees_with_blocking_writer() {
        let mut wire = Vec::new();
        write_frame(&mut wire, &hello()).unwrap();
        write_frame(&mut wire, &hello()).unwrap();
        wire.extend_from_slice(&[0, 1, 0, 1]); // a header of 65537 bytes, one over the limit
        let codec = FrameCodec::<ClientMessage>::new(MAX_CLIENT_FRAME_LEN);
        let mut reader = FramedRead::new(wire.as_slice(), codec);
        for _ in 0..2 {
            assert_eq!(reader.next().await.unwrap().unwrap(), hello());
        }
        let third = reader.next().await.unwrap();
        assert!(matches!(
            third,
            Err(FrameError::TooLarge { len: 65537, .. })
        ));

        let cut = encode_frame(&hello());
        let mut reader =
            FramedRead::new(&cut[..cut.len() - 1], FrameCodec::<ClientMessage>::new(64));
        let truncated = reader.next().await.unwrap();
        assert!(
            matches!(truncated, Err(FrameError::Truncated { .. })),
            "{truncated:?}"
        );
        let mut reader = FramedRead::new(&[][..], FrameCodec::<ClientMessage>::new(64));
        assert!(reader.next().await.is_none(), "a clean close is the end");
    }
}

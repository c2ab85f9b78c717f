//! Property tests of everything a game server reads from the network: the frame decoder, the
//! session's message handling, and a real server over TCP. Each property runs
//! `PROPTEST_CASES` cases (proptest's default, 256, in the test suite; `scripts/fuzz.sh` runs
//! many more). No input may panic anything, and every bad input must be answered with an error.

mod common;

use bytes::BytesMut;
use common::*;
use proptest::prelude::*;
use proptest::test_runner::{Config, TestCaseError, TestRunner};
use prost::Message;
use rally_game_bridge::frame::{
    self, FrameCodec, FrameError, HEADER_LEN, MAX_CLIENT_FRAME_LEN, MAX_SERVER_FRAME_LEN,
};
use rally_game_bridge::session::{GameSession, Outcome, SessionLimits, StageCatalog};
use rally_game_bridge::{ServerConfig, ServerHandle, MAX_STEP_REPEAT};
use rally_proto::game::{
    client_message::Body, server_message, step, ClientMessage, Close, Controls, ErrorCode, Hello,
    Reset, ServerMessage, Step, PROTOCOL_VERSION,
};
use std::io::Write;
use std::net::{Shutdown, SocketAddr, TcpStream};
use std::sync::{Arc, OnceLock};
use tokio_util::codec::Decoder;

/// Image sides the fuzzed sessions accept: small, so that a valid Hello renders cheaply.
const FUZZ_SIDES: std::ops::RangeInclusive<u32> = 16..=48;

/// Runs `test` on `PROPTEST_CASES` values of `strategy` and prints how many ran.
fn run_property<S: Strategy>(
    name: &str,
    strategy: S,
    test: impl Fn(S::Value) -> Result<(), TestCaseError>,
) {
    let config = Config {
        // The cases are generated here, not read from a file: no regression files to keep.
        failure_persistence: None,
        ..Config::default()
    };
    let cases = config.cases;
    let mut runner = TestRunner::new(config);
    if let Err(failure) = runner.run(&strategy, test) {
        panic!("{name}: {failure}");
    }
    println!("fuzz {name}: {cases} cases passed");
}

// ---- Strategies -----------------------------------------------------------------------------

/// Floats biased toward the edges: in range, just out, NaN, infinities, anything.
fn control_value() -> impl Strategy<Value = f32> {
    prop_oneof![
        -1.5f32..1.5,
        Just(f32::NAN),
        Just(f32::INFINITY),
        Just(f32::NEG_INFINITY),
        Just(-0.0f32),
        any::<f32>(),
    ]
}

fn small_or_any_u32(small: u32) -> impl Strategy<Value = u32> {
    prop_oneof![4 => 0..small, 1 => any::<u32>()]
}

fn small_or_any_i32() -> impl Strategy<Value = i32> {
    prop_oneof![4 => -2i32..6, 1 => any::<i32>()]
}

/// Step repeats: mostly a few frames, the edges of the cap, anything (mostly over the cap, so
/// refused before any frame runs; a case never runs more than the cap's frames).
fn any_repeat() -> impl Strategy<Value = u32> {
    prop_oneof![
        4 => 0u32..=4,
        1 => (MAX_STEP_REPEAT - 1)..=(MAX_STEP_REPEAT + 1),
        1 => any::<u32>(),
    ]
}

/// A Hello that is valid on a fuzzing server (version 1, default stage, small image).
fn valid_hello() -> impl Strategy<Value = Hello> {
    (prop_oneof![Just(0u32), FUZZ_SIDES], 0i32..3, any::<u64>()).prop_map(
        |(side, respawn, seed)| Hello {
            protocol_version: PROTOCOL_VERSION,
            image_width: side,
            image_height: side,
            respawn,
            seed,
            ..Default::default()
        },
    )
}

/// Any Hello: wrong versions, unknown stages and paths, sizes out of range, unknown respawns.
fn any_hello() -> impl Strategy<Value = Hello> {
    (
        prop_oneof![3 => Just(PROTOCOL_VERSION), 1 => any::<u32>()],
        prop_oneof![
            Just(String::new()),
            Just("coast".to_string()),
            "[a-z]{1,12}",
            "/[a-z/.]{0,30}",
            ".{0,40}",
        ],
        prop_oneof![Just(0u32), FUZZ_SIDES, any::<u32>()],
        prop_oneof![Just(0u32), FUZZ_SIDES, any::<u32>()],
        small_or_any_i32(),
        any::<u64>(),
        ".{0,40}",
    )
        .prop_map(
            |(protocol_version, stage, image_width, image_height, respawn, seed, client_name)| {
                Hello {
                    protocol_version,
                    stage,
                    image_width,
                    image_height,
                    respawn,
                    seed,
                    client_name,
                }
            },
        )
}

fn any_body() -> impl Strategy<Value = Option<Body>> {
    prop_oneof![
        1 => Just(None),
        2 => any_hello().prop_map(|h| Some(Body::Hello(h))),
        4 => (small_or_any_i32(), small_or_any_u32(40))
            .prop_map(|(kind, checkpoint)| Some(Body::Reset(Reset { kind, checkpoint }))),
        8 => (
            prop_oneof![
                Just(None),
                small_or_any_u32(40).prop_map(|class| Some(step::Control::ActionClass(class))),
                (control_value(), control_value(), control_value(), control_value()).prop_map(
                    |(steering, gas, brake, hand_brake)| Some(step::Control::Controls(Controls {
                        steering,
                        gas,
                        brake,
                        hand_brake,
                    }))
                ),
            ],
            any_repeat(),
        )
            .prop_map(|(control, repeat)| Some(Body::Step(Step { control, repeat }))),
        1 => Just(Some(Body::Close(Close {}))),
    ]
}

/// A conversation: often a valid Hello (and Reset) first, so that the later messages reach the
/// game, then anything.
fn conversation() -> impl Strategy<Value = Vec<ClientMessage>> {
    (
        proptest::option::weighted(0.8, valid_hello()),
        any::<bool>(),
        proptest::collection::vec(any_body(), 0..12),
    )
        .prop_map(|(hello, reset, rest)| {
            let mut messages = Vec::new();
            if let Some(hello) = hello {
                messages.push(Some(Body::Hello(hello)));
                if reset {
                    messages.push(Some(Body::Reset(Reset::default())));
                }
            }
            messages.extend(rest);
            messages
                .into_iter()
                .map(|body| ClientMessage { body })
                .collect()
        })
}

/// Bytes a client might send: noise, noise after a plausible header, valid frames with noise
/// mixed in.
fn client_bytes() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        proptest::collection::vec(any::<u8>(), 0..300),
        (0u32..64, proptest::collection::vec(any::<u8>(), 0..80)).prop_map(|(len, body)| {
            let mut bytes = len.to_be_bytes().to_vec();
            bytes.extend(body);
            bytes
        }),
        (
            conversation(),
            proptest::collection::vec(any::<u8>(), 0..40),
            any::<prop::sample::Index>()
        )
            .prop_map(|(messages, noise, at)| {
                let mut bytes: Vec<u8> = messages.iter().flat_map(frame::encode_frame).collect();
                let at = at.index(bytes.len() + 1);
                bytes.splice(at..at, noise);
                bytes
            }),
    ]
}

// ---- The decoder, directly ------------------------------------------------------------------

/// What the blocking decoder makes of `bytes`: the messages before the first error, and the
/// error (`Closed` when the bytes end cleanly between frames).
fn decode_all(bytes: &[u8]) -> (Vec<ClientMessage>, FrameError) {
    let mut reader = bytes;
    let mut messages = Vec::new();
    loop {
        match frame::read_frame::<ClientMessage>(&mut reader, MAX_CLIENT_FRAME_LEN) {
            Ok(message) => messages.push(message),
            Err(err) => return (messages, err),
        }
    }
}

fn same_kind(a: &FrameError, b: &FrameError) -> bool {
    std::mem::discriminant(a) == std::mem::discriminant(b)
}

#[test]
fn random_bytes_never_panic_the_decoders_and_both_agree() {
    run_property(
        "frame decoders on random bytes, in random chunks",
        (client_bytes(), proptest::collection::vec(1usize..64, 1..20)),
        |(bytes, chunks)| {
            let (expected, expected_err) = decode_all(&bytes);
            // The codec the server uses, fed in arbitrary pieces.
            let mut codec = FrameCodec::<ClientMessage>::new(MAX_CLIENT_FRAME_LEN);
            let mut buffer = BytesMut::new();
            let mut got = Vec::new();
            let mut rest = bytes.as_slice();
            let mut sizes = chunks.iter().cycle();
            let err = 'feed: loop {
                loop {
                    match codec.decode(&mut buffer) {
                        Ok(Some(message)) => got.push(message),
                        Ok(None) => break,
                        Err(err) => break 'feed err,
                    }
                }
                if rest.is_empty() {
                    break match codec.decode_eof(&mut buffer) {
                        Ok(Some(message)) => {
                            got.push(message);
                            continue;
                        }
                        Ok(None) => FrameError::Closed,
                        Err(err) => err,
                    };
                }
                let n = (*sizes.next().expect("cycles")).min(rest.len());
                buffer.extend_from_slice(&rest[..n]);
                rest = &rest[n..];
            };
            // Compared as bytes: a NaN control is not equal to itself.
            let bytes_of = |messages: &[ClientMessage]| -> Vec<Vec<u8>> {
                messages.iter().map(Message::encode_to_vec).collect()
            };
            prop_assert_eq!(bytes_of(&got), bytes_of(&expected));
            prop_assert!(
                same_kind(&err, &expected_err),
                "codec: {err}, blocking: {expected_err}"
            );
            Ok(())
        },
    );
}

#[test]
fn truncated_frames_say_how_much_arrived() {
    run_property(
        "truncated frames",
        (any_body(), any::<prop::sample::Index>()),
        |(body, cut)| {
            let wire = frame::encode_frame(&ClientMessage { body });
            let cut = 1 + cut.index(wire.len() - 1); // 1..len: at least a byte, never all
            let mut reader = &wire[..cut];
            match frame::read_frame::<ClientMessage>(&mut reader, MAX_CLIENT_FRAME_LEN) {
                Err(FrameError::Truncated { received, expected }) => {
                    prop_assert_eq!(received, cut);
                    prop_assert_eq!(
                        expected,
                        if cut < HEADER_LEN {
                            HEADER_LEN
                        } else {
                            wire.len()
                        }
                    );
                }
                other => prop_assert!(false, "cut at {cut} of {}: {other:?}", wire.len()),
            }
            Ok(())
        },
    );
}

#[test]
fn huge_lengths_are_refused_after_the_header_alone() {
    run_property(
        "lengths over the limit",
        (
            (MAX_CLIENT_FRAME_LEN as u32 + 1)..=u32::MAX,
            proptest::collection::vec(any::<u8>(), 0..64),
        ),
        |(len, tail)| {
            let mut wire = len.to_be_bytes().to_vec();
            wire.extend(&tail);
            let mut reader = wire.as_slice();
            match frame::read_frame::<ClientMessage>(&mut reader, MAX_CLIENT_FRAME_LEN) {
                Err(FrameError::TooLarge { len: got, limit }) => {
                    prop_assert_eq!(got, len as usize);
                    prop_assert_eq!(limit, MAX_CLIENT_FRAME_LEN);
                }
                other => prop_assert!(false, "{other:?}"),
            }
            prop_assert_eq!(reader.len(), tail.len(), "read past the header");
            Ok(())
        },
    );
}

#[test]
fn garbage_bodies_in_valid_frames_decode_or_are_refused() {
    run_property(
        "valid frames with random bodies",
        proptest::collection::vec(any::<u8>(), 0..200),
        |body| {
            let mut wire = (body.len() as u32).to_be_bytes().to_vec();
            wire.extend(&body);
            wire.extend([0xde, 0xad]); // the start of the next frame: must not be read
            let mut reader = wire.as_slice();
            match frame::read_frame::<ClientMessage>(&mut reader, MAX_CLIENT_FRAME_LEN) {
                Ok(message) => {
                    prop_assert_eq!(Some(message), ClientMessage::decode(&body[..]).ok())
                }
                Err(FrameError::Decode(_)) => {
                    prop_assert!(ClientMessage::decode(&body[..]).is_err())
                }
                Err(other) => prop_assert!(false, "{other:?}"),
            }
            prop_assert_eq!(reader, &[0xde, 0xad][..]);
            Ok(())
        },
    );
}

// ---- The session, directly ------------------------------------------------------------------

fn catalog() -> Arc<StageCatalog> {
    static CATALOG: OnceLock<Arc<StageCatalog>> = OnceLock::new();
    CATALOG
        .get_or_init(|| Arc::new(StageCatalog::new("coast", false).expect("the coast stage")))
        .clone()
}

#[test]
fn sessions_answer_every_message_or_refuse_it() {
    run_property("session message handling", conversation(), |messages| {
        let mut session = GameSession::new(
            catalog(),
            SessionLimits {
                image_side: FUZZ_SIDES,
            },
        );
        let mut image_len = None;
        for message in messages {
            let body = message.body.clone();
            match session.handle(message) {
                Ok(Outcome::Close) => {
                    prop_assert!(matches!(body, Some(Body::Close(_))));
                    break;
                }
                Ok(Outcome::Reply(answer)) => match (body, answer.body) {
                    (Some(Body::Hello(_)), Some(server_message::Body::Welcome(welcome))) => {
                        prop_assert!(FUZZ_SIDES.contains(&welcome.image_width));
                        prop_assert!(FUZZ_SIDES.contains(&welcome.image_height));
                        image_len = Some(welcome.image_width * welcome.image_height * 3);
                    }
                    (
                        Some(Body::Reset(_)),
                        Some(server_message::Body::Observation(observation)),
                    ) => {
                        prop_assert_eq!(Some(observation.image.len() as u32), image_len);
                        prop_assert!(observation.telemetry.is_some());
                        prop_assert!(observation.frames.is_empty());
                    }
                    (
                        Some(Body::Step(step)),
                        Some(server_message::Body::Observation(observation)),
                    ) => {
                        prop_assert_eq!(Some(observation.image.len() as u32), image_len);
                        let ran = observation.frames.len();
                        prop_assert!(ran >= 1 && ran <= step.repeat.max(1) as usize);
                        prop_assert!(ran == step.repeat.max(1) as usize || observation.done);
                        // As bytes: telemetry holds floats.
                        prop_assert_eq!(
                            observation.frames.last().map(Message::encode_to_vec),
                            observation.telemetry.as_ref().map(Message::encode_to_vec)
                        );
                    }
                    (asked, answer) => {
                        prop_assert!(false, "{asked:?} answered with {answer:?}")
                    }
                },
                Err(refusal) => {
                    // Every error is final; the server closes after sending it.
                    prop_assert!(
                        !matches!(refusal.code, ErrorCode::Unspecified | ErrorCode::Internal),
                        "{refusal}"
                    );
                    prop_assert!(!refusal.message.is_empty());
                    break;
                }
            }
        }
        Ok(())
    });
}

// ---- A real server over TCP -----------------------------------------------------------------

fn fuzz_server() -> ServerHandle {
    ServerHandle::spawn(ServerConfig {
        // Connections end fast, but the server frees their slots a moment later.
        max_connections: 64,
        limits: SessionLimits {
            image_side: FUZZ_SIDES,
        },
        ..test_config()
    })
    .expect("server starts")
}

/// The fuzzing server still serves: a fresh client gets through Hello, Reset and a Step.
fn still_serves(addr: SocketAddr) {
    let options = rally_game_bridge::SessionOptions {
        image_width: 32,
        image_height: 32,
        ..Default::default()
    };
    let (mut client, _) =
        rally_game_bridge::GameClient::connect(addr, &options, TIMEOUT).expect("a new client");
    client
        .reset(rally_game_bridge::ResetTo::Start)
        .expect("reset");
    assert_eq!(client.step_class(2).expect("step").frame, 1);
}

/// Sends `bytes`, closes the sending side, and reads every answer until the server closes.
/// Every answer must be a well-formed server message.
fn exchange(addr: SocketAddr, bytes: &[u8]) -> Result<Vec<ServerMessage>, TestCaseError> {
    let mut stream = TcpStream::connect(addr).map_err(|e| TestCaseError::fail(e.to_string()))?;
    stream.set_read_timeout(Some(TIMEOUT)).unwrap();
    // The server may close before reading everything (after an Error): a failed write is fine.
    let _ = stream.write_all(bytes);
    let _ = stream.shutdown(Shutdown::Write);
    let mut answers = Vec::new();
    loop {
        match frame::read_frame::<ServerMessage>(&mut stream, MAX_SERVER_FRAME_LEN) {
            Ok(answer) => answers.push(answer),
            Err(FrameError::Closed) => return Ok(answers),
            // A reset after the Error was read is the server's close as the kernel tells it.
            Err(FrameError::Io(err)) if err.kind() == std::io::ErrorKind::ConnectionReset => {
                return Ok(answers)
            }
            Err(err) => return Err(TestCaseError::fail(format!("reading answers: {err}"))),
        }
    }
}

fn is_error(message: &ServerMessage) -> bool {
    matches!(message.body, Some(server_message::Body::Error(_)))
}

#[test]
fn a_server_answers_random_bytes_with_an_error_and_keeps_serving() {
    let server = fuzz_server();
    let addr = server.local_addr();
    run_property("server over TCP, random bytes", client_bytes(), |bytes| {
        let answers = exchange(addr, &bytes)?;
        let errors = answers.iter().filter(|m| is_error(m)).count();
        prop_assert!(errors <= 1, "more than one Error: {answers:?}");
        if errors == 1 {
            prop_assert!(is_error(answers.last().expect("one")), "Error not last");
            let Some(server_message::Body::Error(error)) = &answers.last().expect("one").body
            else {
                unreachable!()
            };
            prop_assert!(
                !matches!(error.code(), ErrorCode::Unspecified | ErrorCode::Internal),
                "{error:?}"
            );
        }
        // Bytes that are not a whole number of decodable frames must be answered with an Error
        // (unless the session refused something earlier, which also ends in an Error, or the
        // client said Close before the bad bytes).
        let (messages, framing) = decode_all(&bytes);
        let closed_first = messages
            .iter()
            .any(|m| matches!(m.body, Some(Body::Close(_))));
        if !matches!(framing, FrameError::Closed) && !closed_first {
            prop_assert_eq!(errors, 1, "{} went unanswered: {:?}", framing, answers);
        }
        Ok(())
    });
    still_serves(addr);
}

#[test]
fn a_server_answers_random_conversations_in_order() {
    let server = fuzz_server();
    let addr = server.local_addr();
    run_property(
        "server over TCP, conversations",
        conversation(),
        |messages| {
            let bytes: Vec<u8> = messages.iter().flat_map(frame::encode_frame).collect();
            let answers = exchange(addr, &bytes)?;
            // One answer per message up to the first refusal or Close; a refusal is last.
            prop_assert!(answers.len() <= messages.len().max(1));
            for (i, answer) in answers.iter().enumerate() {
                if is_error(answer) {
                    prop_assert_eq!(i + 1, answers.len(), "an answer after an Error");
                    let Some(server_message::Body::Error(error)) = &answer.body else {
                        unreachable!()
                    };
                    prop_assert!(
                        !matches!(error.code(), ErrorCode::Unspecified | ErrorCode::Internal),
                        "{error:?}"
                    );
                }
            }
            Ok(())
        },
    );
    still_serves(addr);
}

//! Every kind of bad input, through a raw TCP socket: the server answers the documented Error,
//! closes that connection, and goes on serving new clients.

mod common;

use common::*;
use rally_game_bridge::frame::MAX_CLIENT_FRAME_LEN;
use rally_game_bridge::{ServerConfig, ServerHandle};
use rally_proto::game::{
    client_message::Body, step::Control, ClientMessage, Controls, ErrorCode, Hello, Reset,
    ResetKind, Step,
};
use std::net::{Shutdown, SocketAddr};
use std::time::Duration;

fn class_step(class: u32) -> Body {
    Body::Step(Step {
        control: Some(Control::ActionClass(class)),
        repeat: 0,
    })
}

fn controls_step(steering: f32, gas: f32, brake: f32, hand_brake: f32) -> Body {
    Body::Step(Step {
        control: Some(Control::Controls(Controls {
            steering,
            gas,
            brake,
            hand_brake,
        })),
        repeat: 0,
    })
}

fn reset(kind: ResetKind, checkpoint: u32) -> Body {
    Body::Reset(Reset {
        kind: kind as i32,
        checkpoint,
    })
}

/// Sends `bytes` on a fresh connection and checks the Error code and the close.
fn refused_bytes(addr: SocketAddr, bytes: &[u8], code: ErrorCode) -> String {
    let mut stream = raw_connect(addr);
    send_bytes(&mut stream, bytes);
    let (got, message) = expect_error(&mut stream);
    assert_eq!(got, code, "{message}");
    expect_closed(&mut stream);
    message
}

/// Sends `bodies` one frame each on a fresh connection; the last one must be refused.
fn refused_after(addr: SocketAddr, bodies: Vec<Body>, code: ErrorCode) -> String {
    let mut stream = raw_connect(addr);
    let count = bodies.len();
    for (i, body) in bodies.into_iter().enumerate() {
        let is_hello = matches!(body, Body::Hello(_));
        let is_reset = matches!(body, Body::Reset(_));
        let is_step = matches!(body, Body::Step(_));
        send(&mut stream, body);
        if i + 1 < count {
            if is_hello {
                expect_welcome(&mut stream);
            } else if is_reset || is_step {
                expect_observation(&mut stream);
            }
        }
    }
    let (got, message) = expect_error(&mut stream);
    assert_eq!(got, code, "{message}");
    expect_closed(&mut stream);
    message
}

#[test]
fn garbage_bytes_are_malformed() {
    let server = start_server();
    let addr = server.local_addr();
    let message = refused_bytes(
        addr,
        &[0, 0, 0, 4, 0xff, 0xff, 0xff, 0xff],
        ErrorCode::Malformed,
    );
    assert!(message.contains("decode"), "{message}");
    assert_still_serves(addr);
}

#[test]
fn oversized_frames_are_refused_before_reading_them() {
    let server = start_server();
    let addr = server.local_addr();
    // One byte over the limit, announced but never sent: the server must not wait for it.
    let over = (MAX_CLIENT_FRAME_LEN as u32 + 1).to_be_bytes();
    let message = refused_bytes(addr, &over, ErrorCode::FrameTooLarge);
    assert!(
        message.contains(&MAX_CLIENT_FRAME_LEN.to_string()),
        "{message}"
    );
    // Someone pointing a web browser at the port.
    refused_bytes(
        addr,
        b"GET / HTTP/1.1\r\nHost: localhost\r\n\r\n",
        ErrorCode::FrameTooLarge,
    );
    assert_still_serves(addr);
}

#[test]
fn empty_and_unknown_messages_are_malformed() {
    let server = start_server();
    let addr = server.local_addr();
    refused_bytes(addr, &[0, 0, 0, 0], ErrorCode::Malformed);
    // Field 9 of ClientMessage (varint 1): a message type from a future protocol.
    let message = refused_bytes(addr, &[0, 0, 0, 2, 9 << 3, 1], ErrorCode::Malformed);
    assert!(message.contains("no body"), "{message}");
    assert_still_serves(addr);
}

#[test]
fn wrong_protocol_version_is_refused() {
    let server = start_server();
    let addr = server.local_addr();
    let message = refused_after(
        addr,
        vec![Body::Hello(Hello {
            protocol_version: 2,
            ..hello(0)
        })],
        ErrorCode::UnsupportedVersion,
    );
    assert!(message.contains("version 2"), "{message}");
    assert_still_serves(addr);
}

#[test]
fn unknown_stages_and_unpermitted_files_are_refused() {
    let server = start_server();
    let addr = server.local_addr();
    let message = refused_after(
        addr,
        vec![Body::Hello(Hello {
            stage: "atlantis".into(),
            ..hello(0)
        })],
        ErrorCode::UnknownStage,
    );
    assert!(
        message.contains("coast"),
        "names the built-in stages: {message}"
    );
    let stage_file = concat!(env!("CARGO_MANIFEST_DIR"), "/../sim/stages/coast.toml");
    let message = refused_after(
        addr,
        vec![Body::Hello(Hello {
            stage: stage_file.into(),
            ..hello(0)
        })],
        ErrorCode::UnknownStage,
    );
    assert!(message.contains("--allow-stage-files"), "{message}");
    assert_still_serves(addr);
}

#[test]
fn stage_files_load_only_when_allowed_and_valid() {
    let server = ServerHandle::spawn(ServerConfig {
        allow_stage_files: true,
        ..test_config()
    })
    .unwrap();
    let addr = server.local_addr();
    let stage_file = concat!(env!("CARGO_MANIFEST_DIR"), "/../sim/stages/coast.toml");
    let mut stream = raw_connect(addr);
    send(
        &mut stream,
        Body::Hello(Hello {
            stage: stage_file.into(),
            ..hello(0)
        }),
    );
    expect_welcome(&mut stream);
    // A readable file that is not a stage.
    let not_a_stage = concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml");
    refused_after(
        addr,
        vec![Body::Hello(Hello {
            stage: not_a_stage.into(),
            ..hello(0)
        })],
        ErrorCode::InvalidArgument,
    );
    refused_after(
        addr,
        vec![Body::Hello(Hello {
            stage: "/no/such/stage.toml".into(),
            ..hello(0)
        })],
        ErrorCode::UnknownStage,
    );
    assert_still_serves(addr);
}

#[test]
fn messages_out_of_order_are_unexpected() {
    let server = start_server();
    let addr = server.local_addr();
    let message = refused_after(addr, vec![class_step(0)], ErrorCode::UnexpectedMessage);
    assert!(message.contains("before Hello"), "{message}");
    refused_after(
        addr,
        vec![reset(ResetKind::Start, 0)],
        ErrorCode::UnexpectedMessage,
    );
    let message = refused_after(
        addr,
        vec![Body::Hello(hello(0)), class_step(0)],
        ErrorCode::UnexpectedMessage,
    );
    assert!(message.contains("before Reset"), "{message}");
    let message = refused_after(
        addr,
        vec![Body::Hello(hello(0)), Body::Hello(hello(0))],
        ErrorCode::UnexpectedMessage,
    );
    assert!(message.contains("second Hello"), "{message}");
    assert_still_serves(addr);
}

#[test]
fn step_after_the_run_ended_is_unexpected() {
    let server = start_server();
    let addr = server.local_addr();
    let mut stream = raw_session(addr);
    send(&mut stream, reset(ResetKind::Start, 0));
    assert!(!expect_observation(&mut stream).done);
    // Standing on the brake makes no progress: the game ends the run as stuck.
    let ended = loop {
        send(&mut stream, class_step(31));
        let observation = expect_observation(&mut stream);
        if observation.done {
            break observation;
        }
        assert!(observation.frame < 1000, "the run never ended");
    };
    assert_eq!(ended.end_reason(), rally_proto::game::EndReason::Stuck);
    send(&mut stream, class_step(31));
    let (code, message) = expect_error(&mut stream);
    assert_eq!(code, ErrorCode::UnexpectedMessage);
    assert!(message.contains("ended"), "{message}");
    expect_closed(&mut stream);
    assert_still_serves(addr);
}

#[test]
fn invalid_controls_are_refused() {
    let server = start_server();
    let addr = server.local_addr();
    let start = || vec![Body::Hello(hello(0)), reset(ResetKind::Start, 0)];
    let cases = [
        (class_step(32), "32"),
        (controls_step(1.5, 0.0, 0.0, 0.0), "steering"),
        (controls_step(0.0, f32::NAN, 0.0, 0.0), "gas"),
        (controls_step(0.0, 0.0, -0.5, 0.0), "brake"),
        (
            Body::Step(Step {
                control: None,
                repeat: 0,
            }),
            "without a control",
        ),
    ];
    for (bad, named) in cases {
        let mut bodies = start();
        bodies.push(bad);
        let message = refused_after(addr, bodies, ErrorCode::InvalidControl);
        assert!(message.contains(named), "{named}: {message}");
    }
    assert_still_serves(addr);
}

#[test]
fn out_of_range_arguments_are_refused() {
    let server = start_server();
    let addr = server.local_addr();
    let message = refused_after(
        addr,
        vec![Body::Hello(hello(0)), reset(ResetKind::Checkpoint, 100_000)],
        ErrorCode::InvalidArgument,
    );
    assert!(message.contains("checkpoint 100000"), "{message}");
    for (width, height) in [(8, 84), (84, 5000)] {
        refused_after(
            addr,
            vec![Body::Hello(Hello {
                image_width: width,
                image_height: height,
                ..hello(0)
            })],
            ErrorCode::InvalidArgument,
        );
    }
    refused_after(
        addr,
        vec![Body::Hello(Hello {
            respawn: 42,
            ..hello(0)
        })],
        ErrorCode::InvalidArgument,
    );
    refused_after(
        addr,
        vec![
            Body::Hello(hello(0)),
            Body::Reset(Reset {
                kind: 9,
                checkpoint: 0,
            }),
        ],
        ErrorCode::InvalidArgument,
    );
    assert_still_serves(addr);
}

#[test]
fn a_client_vanishing_mid_message_does_not_hurt_the_server() {
    let server = start_server();
    let addr = server.local_addr();
    // Half a frame, then the client stops sending but still listens.
    let hello_frame = framed(&ClientMessage {
        body: Some(Body::Hello(hello(0))),
    });
    let mut stream = raw_connect(addr);
    send_bytes(&mut stream, &hello_frame[..hello_frame.len() / 2]);
    stream.shutdown(Shutdown::Write).unwrap();
    let (code, message) = expect_error(&mut stream);
    assert_eq!(code, ErrorCode::Malformed);
    assert!(message.contains("mid-frame"), "{message}");
    // Half a header, then the socket is gone altogether.
    let mut stream = raw_connect(addr);
    send_bytes(&mut stream, &[0, 0]);
    drop(stream);
    // In the middle of a session.
    let mut stream = raw_session(addr);
    send_bytes(&mut stream, &[0, 0, 0, 9, 1]);
    drop(stream);
    assert_still_serves(addr);
}

#[test]
fn idle_clients_are_timed_out() {
    let server = ServerHandle::spawn(ServerConfig {
        idle_timeout: Duration::from_millis(200),
        ..test_config()
    })
    .unwrap();
    let addr = server.local_addr();
    let mut stream = raw_session(addr);
    let (code, _) = expect_error(&mut stream);
    assert_eq!(code, ErrorCode::Timeout);
    expect_closed(&mut stream);
    assert_still_serves(addr);
}

#[test]
fn connections_over_the_cap_are_told_busy() {
    let server = ServerHandle::spawn(ServerConfig {
        max_connections: 1,
        ..test_config()
    })
    .unwrap();
    let addr = server.local_addr();
    let first = raw_session(addr);
    let mut second = raw_connect(addr);
    let (code, _) = expect_error(&mut second);
    assert_eq!(code, ErrorCode::ServerBusy);
    drop(first);
    // The slot frees once the server sees the first connection close.
    let mut retries = 0;
    loop {
        let mut stream = raw_connect(addr);
        send(&mut stream, Body::Hello(hello(0)));
        match receive(&mut stream).body {
            Some(rally_proto::game::server_message::Body::Welcome(_)) => break,
            other => {
                retries += 1;
                assert!(retries < 50, "the slot never freed: {other:?}");
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    }
}

#[test]
fn close_ends_the_session_without_an_answer() {
    let server = start_server();
    let addr = server.local_addr();
    let mut stream = raw_session(addr);
    send(&mut stream, Body::Close(rally_proto::game::Close {}));
    expect_closed(&mut stream);
    assert_still_serves(addr);
}

#[test]
fn shutdown_tells_connected_clients() {
    let server = start_server();
    let mut stream = raw_session(server.local_addr());
    server.shutdown().unwrap();
    let (code, _) = expect_error(&mut stream);
    assert_eq!(code, ErrorCode::ShuttingDown);
    expect_closed(&mut stream);
}

#[test]
fn a_zero_image_size_is_the_default_clamped_to_the_servers_range() {
    use rally_game_bridge::session::SessionLimits;
    use rally_proto::game::server_message;
    let server = ServerHandle::spawn(ServerConfig {
        limits: SessionLimits {
            image_side: 16..=64,
        },
        ..test_config()
    })
    .unwrap();
    let addr = server.local_addr();
    // Zero is what an unset field reads as: it must work on every server.
    let mut stream = raw_connect(addr);
    send(
        &mut stream,
        Body::Hello(Hello {
            image_width: 0,
            image_height: 0,
            ..hello(0)
        }),
    );
    match receive(&mut stream).body {
        Some(server_message::Body::Welcome(welcome)) => {
            assert_eq!((welcome.image_width, welcome.image_height), (64, 64));
        }
        other => panic!("expected a Welcome, got {other:?}"),
    }
    send(&mut stream, reset(ResetKind::Start, 0));
    assert_eq!(expect_observation(&mut stream).image.len(), 64 * 64 * 3);
    // An explicit size over the maximum is still refused.
    let message = refused_after(
        addr,
        vec![Body::Hello(Hello {
            image_width: 84,
            image_height: 0,
            ..hello(0)
        })],
        ErrorCode::InvalidArgument,
    );
    assert!(message.contains("image_width 84"), "{message}");
    // On a default server zero still means 84.
    let default_server = start_server();
    let mut stream = raw_connect(default_server.local_addr());
    send(&mut stream, Body::Hello(hello(0)));
    match receive(&mut stream).body {
        Some(server_message::Body::Welcome(welcome)) => {
            assert_eq!((welcome.image_width, welcome.image_height), (84, 84));
        }
        other => panic!("expected a Welcome, got {other:?}"),
    }
}

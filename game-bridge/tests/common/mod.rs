//! Helpers shared by the TCP tests: servers on port 0, raw sockets, protocol snippets.

#![allow(dead_code)] // each test binary uses its own subset

use prost::Message;
use rally_game_bridge::frame::{self, MAX_SERVER_FRAME_LEN};
use rally_game_bridge::{GameClient, ResetTo, ServerConfig, ServerHandle, SessionOptions};
use rally_proto::game::{
    client_message::Body, server_message, ClientMessage, ErrorCode, Hello, ServerMessage,
    PROTOCOL_VERSION,
};
use std::io::Write;
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

pub const TIMEOUT: Duration = Duration::from_secs(10);

/// A config for a server on a free loopback port.
pub fn test_config() -> ServerConfig {
    ServerConfig {
        listen: "127.0.0.1:0".parse().unwrap(),
        ..ServerConfig::default()
    }
}

pub fn start_server() -> ServerHandle {
    ServerHandle::spawn(test_config()).expect("server starts")
}

pub fn raw_connect(addr: SocketAddr) -> TcpStream {
    let stream = TcpStream::connect(addr).expect("connects");
    stream.set_read_timeout(Some(TIMEOUT)).unwrap();
    stream
}

pub fn hello(seed: u64) -> Hello {
    Hello {
        protocol_version: PROTOCOL_VERSION,
        seed,
        client_name: "test".into(),
        ..Default::default()
    }
}

pub fn send(stream: &mut TcpStream, body: Body) {
    frame::write_frame(stream, &ClientMessage { body: Some(body) }).expect("sends");
}

pub fn send_bytes(stream: &mut TcpStream, bytes: &[u8]) {
    stream.write_all(bytes).expect("sends bytes");
}

pub fn receive(stream: &mut TcpStream) -> ServerMessage {
    frame::read_frame(stream, MAX_SERVER_FRAME_LEN).expect("a server message")
}

/// Reads the next server message and insists it is an Error; returns its code and text.
pub fn expect_error(stream: &mut TcpStream) -> (ErrorCode, String) {
    match receive(stream).body {
        Some(server_message::Body::Error(error)) => (error.code(), error.message),
        other => panic!("expected an Error, got {other:?}"),
    }
}

/// After an Error the server closes: the next read sees the end of the stream.
pub fn expect_closed(stream: &mut TcpStream) {
    let next = frame::read_frame::<ServerMessage>(stream, MAX_SERVER_FRAME_LEN);
    assert!(
        matches!(next, Err(frame::FrameError::Closed)),
        "expected the server to close, got {next:?}"
    );
}

/// Reads the next message and insists it is a Welcome / an Observation.
pub fn expect_welcome(stream: &mut TcpStream) {
    match receive(stream).body {
        Some(server_message::Body::Welcome(_)) => {}
        other => panic!("expected a Welcome, got {other:?}"),
    }
}

pub fn expect_observation(stream: &mut TcpStream) -> rally_proto::game::Observation {
    match receive(stream).body {
        Some(server_message::Body::Observation(observation)) => observation,
        other => panic!("expected an Observation, got {other:?}"),
    }
}

/// A raw connection that has said Hello and got its Welcome.
pub fn raw_session(addr: SocketAddr) -> TcpStream {
    let mut stream = raw_connect(addr);
    send(&mut stream, Body::Hello(hello(1)));
    expect_welcome(&mut stream);
    stream
}

/// The server still serves: a fresh client gets through Hello, Reset and a Step.
pub fn assert_still_serves(addr: SocketAddr) {
    let (mut client, welcome) =
        GameClient::connect(addr, &SessionOptions::default(), TIMEOUT).expect("a new client");
    assert_eq!(welcome.image_width, 84);
    client.reset(ResetTo::Start).expect("reset");
    let observation = client.step_class(2).expect("step");
    assert_eq!(observation.frame, 1);
    client.close().expect("close");
}

/// The bytes of one frame holding `message`.
pub fn framed(message: &impl Message) -> Vec<u8> {
    frame::encode_frame(message)
}

/// The expert drives up to 300 frames of `stage` over a session with `server` (seeded `seed`);
/// every observation must be, byte for byte, what the same game in-process answers. Returns
/// the distance the remote game says was driven.
pub fn expert_plays_like_in_process(server: SocketAddr, stage: &str, seed: u64) -> f64 {
    use rally_game_bridge::session::telemetry_to_proto;
    use rally_sim::{Expert, Game, GameConfig, ResetPosition, Stage};
    use std::sync::Arc;

    let options = SessionOptions {
        stage: stage.into(),
        seed,
        client_name: "in-process-test".into(),
        ..SessionOptions::default()
    };
    let (mut client, welcome) = GameClient::connect(server, &options, TIMEOUT).unwrap();
    let stage = Arc::new(Stage::load(stage).unwrap());
    assert_eq!(welcome.stage, stage.name());
    assert_eq!(welcome.stage_length_m, stage.length_m());
    assert_eq!(welcome.checkpoints_m, stage.checkpoints_m());
    assert_eq!(welcome.action_classes, 32);
    let config = GameConfig {
        seed,
        ..GameConfig::default()
    };
    let mut game = Game::new(Arc::clone(&stage), config).unwrap();
    let expert = Expert::default();
    let mut local = game.reset(ResetPosition::Start).unwrap();
    let mut remote = client.reset(ResetTo::Start).unwrap();
    for _ in 0..300 {
        assert_eq!(remote.frame, local.frame);
        assert!(
            remote.image == local.image,
            "image differs at frame {}",
            local.frame
        );
        assert_eq!(remote.telemetry, telemetry_to_proto(&local.telemetry));
        assert_eq!(remote.done, local.end.is_some());
        if remote.done {
            break;
        }
        let controls = expert.drive(&stage, &local.telemetry);
        local = game.step(controls).unwrap();
        remote = client.step(controls).unwrap();
    }
    client.close().unwrap();
    remote.telemetry.distance_m
}

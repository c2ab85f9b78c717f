//! A game's own reward and end reasons over real TCP: `Observation.reward` reaches the client
//! (0 in a Reset's answer, the Step's sum after), rally's own server sends none, `GAME_OVER`
//! arrives as such, and an end reason from a newer server reads as `GAME_OVER`.

mod common;

use common::*;
use rally_game_bridge::frame::{read_frame, write_frame, MAX_CLIENT_FRAME_LEN};
use rally_game_bridge::{GameClient, ResetTo, SessionOptions, StepAction};
use rally_proto::game::{
    client_message::Body, server_message, ClientMessage, EndReason, ImageFormat, Observation,
    ServerMessage, Telemetry, Welcome,
};
use std::net::SocketAddr;
use std::thread::JoinHandle;

const SIDE: u32 = 8;

/// A foreign game server: each frame earns `per_frame`, and a run ends after `length` frames
/// with the wire end reason `end` (any number: a newer server's too).
fn foreign_server(per_frame: f32, length: u64, end: i32) -> (SocketAddr, JoinHandle<()>) {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    let serve = std::thread::spawn(move || {
        let (mut stream, _) = listener.accept().unwrap();
        let mut frame = 0;
        while let Ok(message) = read_frame::<ClientMessage>(&mut stream, MAX_CLIENT_FRAME_LEN) {
            let observation = |frame: u64, reward: f32, frames: usize| {
                let done = frame >= length;
                let telemetry = Telemetry {
                    time_s: frame as f32 / 30.0,
                    ..Telemetry::default()
                };
                server_message::Body::Observation(Observation {
                    frame,
                    image: vec![7; (SIDE * SIDE * 3) as usize],
                    telemetry: Some(telemetry),
                    done,
                    end_reason: if done { end } else { 0 },
                    frames: vec![telemetry; frames],
                    reward: Some(reward),
                })
            };
            let body = match message.body {
                Some(Body::Hello(_)) => server_message::Body::Welcome(Welcome {
                    protocol_version: 1,
                    stage: "tiny".into(),
                    image_format: ImageFormat::Rgb8 as i32,
                    image_width: SIDE,
                    image_height: SIDE,
                    frame_rate_hz: 30.0,
                    action_classes: 32,
                    ..Welcome::default()
                }),
                Some(Body::Reset(_)) => {
                    frame = 0;
                    observation(0, 0.0, 0)
                }
                Some(Body::Step(step)) => {
                    let ran = u64::from(step.repeat.max(1)).min(length - frame);
                    frame += ran;
                    observation(frame, ran as f32 * per_frame, ran as usize)
                }
                _ => return,
            };
            if write_frame(&mut stream, &ServerMessage { body: Some(body) }).is_err() {
                return;
            }
        }
    });
    (addr, serve)
}

fn connect(addr: SocketAddr) -> GameClient {
    let options = SessionOptions {
        image_width: SIDE,
        image_height: SIDE,
        ..SessionOptions::default()
    };
    GameClient::connect(addr, &options, TIMEOUT).unwrap().0
}

#[test]
fn a_games_reward_reaches_the_client_and_game_over_ends_the_run() {
    let (addr, serve) = foreign_server(0.25, 6, EndReason::GameOver as i32);
    let mut client = connect(addr);
    assert_eq!(client.peer_addr(), Some(addr));
    let first = client.reset(ResetTo::Default).unwrap();
    assert_eq!(first.reward, Some(0.0), "a Reset's answer earns 0");
    let stepped = client.step_repeat(StepAction::Class(14), 4).unwrap();
    assert_eq!(
        stepped.frame.reward,
        Some(1.0),
        "four frames of 0.25, summed"
    );
    assert!(!stepped.frame.done);
    assert_eq!(stepped.frame.end_reason, EndReason::None);
    let last = client.step_repeat(StepAction::Class(14), 4).unwrap();
    assert_eq!((last.frames.len(), last.frame.reward), (2, Some(0.5)));
    assert!(last.frame.done);
    assert_eq!(last.frame.end_reason, EndReason::GameOver);
    client.close().unwrap();
    serve.join().unwrap();
}

#[test]
fn an_end_reason_from_a_newer_server_reads_as_game_over() {
    let (addr, serve) = foreign_server(1.0, 2, 42);
    let mut client = connect(addr);
    client.reset(ResetTo::Default).unwrap();
    let ended = client.step_repeat(StepAction::Class(0), 2).unwrap();
    assert!(ended.frame.done);
    assert_eq!(ended.frame.end_reason, EndReason::GameOver);
    client.close().unwrap();
    serve.join().unwrap();
    // While the run goes on the reason is None, whatever the wire says.
    assert_eq!(
        rally_game_bridge::client::end_reason_of(false, 42),
        EndReason::None
    );
    assert_eq!(
        rally_game_bridge::client::end_reason_of(true, 0),
        EndReason::None,
        "a run ended without a reason: the runner reads it as a clock"
    );
}

#[test]
fn rallys_own_server_sends_no_reward() {
    let server = start_server();
    let (mut client, _) =
        GameClient::connect(server.local_addr(), &SessionOptions::default(), TIMEOUT).unwrap();
    assert_eq!(client.reset(ResetTo::Start).unwrap().reward, None);
    let stepped = client.step_repeat(StepAction::Class(14), 4).unwrap();
    assert_eq!(stepped.frame.reward, None);
    client.close().unwrap();
}

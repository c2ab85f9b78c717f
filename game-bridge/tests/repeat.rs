//! `Step.repeat` over real TCP: one Step holds its control for several frames, the server
//! renders only the last and sends every frame's telemetry, stops at the end of a run, and
//! refuses repeats over its cap.

mod common;

use common::*;
use rally_game_bridge::{GameClient, ResetTo, SessionOptions, StepAction, MAX_STEP_REPEAT};
use rally_proto::game::{
    client_message::Body, step::Control, EndReason, ErrorCode, Observation, Reset, ResetKind, Step,
};
use std::net::TcpStream;

/// Straight ahead at full gas: a run that goes on for a while.
const FULL_GAS: u32 = 14;
/// Standing on the brake: no progress, so the run ends as stuck after 5 s (150 frames).
const BRAKE: u32 = 31;

fn step(class: u32, repeat: u32) -> Body {
    Body::Step(Step {
        control: Some(Control::ActionClass(class)),
        repeat,
    })
}

/// A raw session with a run started.
fn running(addr: std::net::SocketAddr) -> TcpStream {
    let mut stream = raw_session(addr);
    send(
        &mut stream,
        Body::Reset(Reset {
            kind: ResetKind::Start as i32,
            checkpoint: 0,
        }),
    );
    let first = expect_observation(&mut stream);
    assert!(first.frames.is_empty(), "a Reset's answer has no frames");
    stream
}

fn step_observation(stream: &mut TcpStream, class: u32, repeat: u32) -> Observation {
    send(stream, step(class, repeat));
    expect_observation(stream)
}

#[test]
fn repeat_zero_is_one_frame() {
    let server = start_server();
    let mut stream = running(server.local_addr());
    let observation = step_observation(&mut stream, FULL_GAS, 0);
    assert_eq!(observation.frame, 1);
    assert_eq!(observation.frames.len(), 1);
    assert_eq!(observation.frames.last(), observation.telemetry.as_ref());
    let observation = step_observation(&mut stream, FULL_GAS, 1);
    assert_eq!((observation.frame, observation.frames.len()), (2, 1));
}

#[test]
fn a_step_runs_as_many_frames_as_its_repeat() {
    let server = start_server();
    let mut stream = running(server.local_addr());
    let mut frame = 0;
    for repeat in [2, 5, MAX_STEP_REPEAT, 3] {
        let observation = step_observation(&mut stream, FULL_GAS, repeat);
        assert!(!observation.done);
        frame += u64::from(repeat);
        assert_eq!(observation.frame, frame, "frames since the reset");
        assert_eq!(observation.frames.len(), repeat as usize);
        assert_eq!(observation.frames.last(), observation.telemetry.as_ref());
        assert_eq!(observation.image.len(), 84 * 84 * 3);
        // One frame apart each: the game clock says so.
        let times: Vec<f32> = observation.frames.iter().map(|t| t.time_s).collect();
        let first = (frame - u64::from(repeat) + 1) as f32 / 30.0;
        assert!((times[0] - first).abs() < 1e-4, "{times:?}");
        assert!(times.windows(2).all(|w| w[1] > w[0]), "{times:?}");
    }
}

#[test]
fn a_repeat_over_the_cap_is_refused_naming_it() {
    let server = start_server();
    let addr = server.local_addr();
    for repeat in [MAX_STEP_REPEAT + 1, u32::MAX] {
        let mut stream = running(addr);
        send(&mut stream, step(FULL_GAS, repeat));
        let (code, message) = expect_error(&mut stream);
        assert_eq!(code, ErrorCode::InvalidRepeat, "{message}");
        assert!(message.contains(&format!("repeat {repeat}")), "{message}");
        assert!(
            message.contains(&MAX_STEP_REPEAT.to_string()),
            "names the cap: {message}"
        );
        expect_closed(&mut stream);
    }
    assert_still_serves(addr);
}

#[test]
fn a_repeat_across_the_end_of_a_run_stops_at_done() {
    let server = start_server();
    let addr = server.local_addr();
    let mut stream = running(addr);
    let mut frame = 0;
    let ended = loop {
        let observation = step_observation(&mut stream, BRAKE, MAX_STEP_REPEAT);
        let ran = observation.frames.len() as u64;
        frame += ran;
        assert_eq!(observation.frame, frame);
        assert_eq!(observation.frames.last(), observation.telemetry.as_ref());
        if observation.done {
            break observation;
        }
        assert_eq!(ran, u64::from(MAX_STEP_REPEAT));
        assert!(frame < 1000, "the run never ended");
    };
    assert_eq!(ended.end_reason(), EndReason::Stuck);
    let ran = ended.frames.len();
    assert!(
        (1..MAX_STEP_REPEAT as usize).contains(&ran),
        "stuck after 150 frames is mid-Step: ran {ran}"
    );
    assert_eq!(ended.image.len(), 84 * 84 * 3, "the last frame's image");
    // The run is over, as after a single Step with done.
    send(&mut stream, step(BRAKE, 2));
    let (code, message) = expect_error(&mut stream);
    assert_eq!(code, ErrorCode::UnexpectedMessage, "{message}");
    expect_closed(&mut stream);
    assert_still_serves(addr);
}

/// A Step of repeat k ends where k single Steps end: the same telemetry for every frame, the same
/// last image, whatever the mix of repeats.
#[test]
fn repeats_are_deterministic_against_single_steps() {
    let server = start_server();
    let options = SessionOptions {
        stage: "coast".into(),
        seed: 31,
        ..SessionOptions::default()
    };
    let connect = || {
        GameClient::connect(server.local_addr(), &options, TIMEOUT)
            .unwrap()
            .0
    };
    let (mut singles, mut repeats) = (connect(), connect());
    singles.reset(ResetTo::Start).unwrap();
    repeats.reset(ResetTo::Start).unwrap();
    // Classes that steer both ways, brake and use the hand brake.
    let plan = [
        (14, 7),
        (20, 1),
        (5, 12),
        (29, 3),
        (14, 30),
        (31, 4),
        (23, 64),
    ];
    for (class, repeat) in plan {
        let stepped = repeats
            .step_repeat(StepAction::Class(class), repeat)
            .unwrap();
        let mut single_frames = Vec::new();
        let mut last = None;
        for _ in 0..stepped.frames.len() {
            let frame = singles.step_class(class).unwrap();
            single_frames.push(frame.telemetry);
            last = Some(frame);
        }
        let last = last.expect("at least one frame");
        assert_eq!(stepped.frames, single_frames, "class {class} x {repeat}");
        assert!(
            stepped.frame == last,
            "the last frame (image included) differs after class {class} x {repeat}"
        );
        if stepped.frame.done {
            break;
        }
    }
    singles.close().unwrap();
    repeats.close().unwrap();
}

/// A server from before `Step.repeat`: answers every Step with one frame and no `frames`.
fn old_server() -> (std::net::SocketAddr, std::thread::JoinHandle<()>) {
    use rally_game_bridge::frame::{read_frame, write_frame, MAX_CLIENT_FRAME_LEN};
    use rally_proto::game::{
        server_message, ClientMessage, ImageFormat, ServerMessage, Telemetry, Welcome,
    };
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    let serve = std::thread::spawn(move || {
        let (mut stream, _) = listener.accept().unwrap();
        let mut frame = 0;
        while let Ok(message) = read_frame::<ClientMessage>(&mut stream, MAX_CLIENT_FRAME_LEN) {
            let body = match message.body {
                Some(Body::Hello(_)) => server_message::Body::Welcome(Welcome {
                    protocol_version: 1,
                    image_format: ImageFormat::Rgb8 as i32,
                    image_width: 16,
                    image_height: 16,
                    ..Welcome::default()
                }),
                Some(Body::Reset(_) | Body::Step(_)) => {
                    let observation = Observation {
                        frame,
                        image: vec![0; 16 * 16 * 3],
                        telemetry: Some(Telemetry {
                            time_s: frame as f32 / 30.0,
                            ..Telemetry::default()
                        }),
                        ..Observation::default()
                    };
                    frame += 1;
                    server_message::Body::Observation(observation)
                }
                _ => return,
            };
            let answer = ServerMessage { body: Some(body) };
            if write_frame(&mut stream, &answer).is_err() {
                return;
            }
        }
    });
    (addr, serve)
}

#[test]
fn an_old_servers_single_frame_is_accepted_only_for_repeat_one() {
    let (addr, serve) = old_server();
    let (mut client, _) = GameClient::connect(addr, &SessionOptions::default(), TIMEOUT).unwrap();
    client.reset(ResetTo::Start).unwrap();
    let stepped = client.step_repeat(StepAction::Class(FULL_GAS), 1).unwrap();
    assert_eq!(stepped.frames, vec![stepped.frame.telemetry]);
    let err = client
        .step_repeat(StepAction::Class(FULL_GAS), 4)
        .unwrap_err();
    assert!(
        err.to_string().contains("repeat 4 ran only 1 frame")
            && err.to_string().contains("predate"),
        "{err}"
    );
    drop(client);
    serve.join().unwrap();
}

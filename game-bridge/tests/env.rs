//! The [`Environment`] trait: an in-process [`LocalGame`] answers exactly as a [`GameClient`]
//! against a real server, steps of several games can be in flight at once, misuse is refused
//! without harm, and a control filter sees and changes every frame.

mod common;

use common::*;
use rally_game_bridge::{
    ClientError, EnvError, Environment, GameClient, LocalGame, LocalOptions, ResetTo,
    SessionOptions, StepAction, Stepped, MAX_STEP_REPEAT,
};
use rally_proto::game::RespawnStrategy;
use rally_sim::controls::Controls;
use rally_sim::Stage;
use std::sync::{Arc, Mutex};

fn coast() -> Arc<Stage> {
    Arc::new(Stage::load("coast").expect("the coast stage"))
}

fn options(seed: u64) -> SessionOptions {
    SessionOptions {
        stage: "coast".into(),
        seed,
        respawn: RespawnStrategy::RandomCheckpoint,
        ..SessionOptions::default()
    }
}

/// Mixed actions and repeats: classes and continuous controls, one frame to the cap.
fn plan() -> Vec<(StepAction, u32)> {
    vec![
        (StepAction::Class(14), 1),
        (StepAction::Class(14), 8),
        (StepAction::Controls(Controls::new(0.3, 0.8, 0.0, 0.0)), 5),
        (StepAction::Class(2), 1),
        (StepAction::Controls(Controls::new(-0.6, 1.0, 0.0, 0.0)), 12),
        (StepAction::Class(28), 3),
        (StepAction::Class(31), 2),
        (StepAction::Class(17), MAX_STEP_REPEAT),
    ]
}

/// Resets `env` the ways the plan uses, steps it through the plan, and returns everything
/// it answered.
fn drive(env: &mut dyn Environment) -> (Vec<rally_game_bridge::GameFrame>, Vec<Stepped>) {
    let mut resets = Vec::new();
    let mut steps = Vec::new();
    for to in [ResetTo::Default, ResetTo::Checkpoint(2), ResetTo::Start] {
        resets.push(env.reset(to).unwrap());
        for (action, repeat) in plan() {
            let stepped = env.step(action, repeat).unwrap();
            let done = stepped.frame.done;
            steps.push(stepped);
            if done {
                break;
            }
        }
    }
    (resets, steps)
}

#[test]
fn a_local_game_answers_exactly_as_a_game_server() {
    let server = start_server();
    let (mut remote, _) = GameClient::connect(server.local_addr(), &options(77), TIMEOUT).unwrap();
    let mut local = LocalGame::new(coast(), &LocalOptions::from(&options(77))).unwrap();
    assert_eq!(Environment::welcome(&local), Environment::welcome(&remote));
    let (local_resets, local_steps) = drive(&mut local);
    let (remote_resets, remote_steps) = drive(&mut remote);
    assert!(local_resets == remote_resets, "the resets' frames differ");
    assert_eq!(local_steps.len(), remote_steps.len());
    for (i, (local, remote)) in local_steps.iter().zip(&remote_steps).enumerate() {
        assert!(local == remote, "step {i} differs");
    }
    let frames: usize = local_steps.iter().map(|s| s.frames.len()).sum();
    assert!(frames > 200, "the plan ran {frames} frames");
    remote.close().unwrap();
}

/// Three games over TCP, each step sent to all before any answer is read: the same answers as
/// the same games stepped one at a time in-process.
#[test]
fn steps_of_several_games_can_be_in_flight_at_once() {
    let server = start_server();
    let seeds = [1, 2, 3];
    let mut remotes: Vec<GameClient> = seeds
        .iter()
        .map(|&seed| {
            GameClient::connect(server.local_addr(), &options(seed), TIMEOUT)
                .unwrap()
                .0
        })
        .collect();
    let mut locals: Vec<LocalGame> = seeds
        .iter()
        .map(|&seed| LocalGame::new(coast(), &LocalOptions::from(&options(seed))).unwrap())
        .collect();
    for (remote, local) in remotes.iter_mut().zip(&mut locals) {
        let a = Environment::reset(remote, ResetTo::Default).unwrap();
        let b = local.reset(ResetTo::Default).unwrap();
        assert!(a == b);
    }
    for (action, repeat) in plan().into_iter().take(5) {
        for remote in &mut remotes {
            remote.start_step(action, repeat).unwrap();
        }
        for (remote, local) in remotes.iter_mut().zip(&mut locals) {
            let answered = remote.finish_step().unwrap();
            assert!(answered == local.step(action, repeat).unwrap());
        }
    }
}

#[test]
fn client_misuse_is_refused_at_once_and_leaves_the_connection_usable() {
    let server = start_server();
    let (mut client, _) = GameClient::connect(server.local_addr(), &options(0), TIMEOUT).unwrap();
    client.reset(ResetTo::Start).unwrap();
    // Nothing was sent: waiting would hang until the timeout.
    let started = std::time::Instant::now();
    assert!(matches!(
        client.receive_step(),
        Err(ClientError::NoStepInFlight)
    ));
    assert!(started.elapsed() < TIMEOUT / 10);
    client.send_step(StepAction::Class(14), 3).unwrap();
    assert!(matches!(
        client.send_step(StepAction::Class(14), 1),
        Err(ClientError::StepInFlight)
    ));
    assert!(matches!(
        client.reset(ResetTo::Start),
        Err(ClientError::StepInFlight)
    ));
    assert!(matches!(
        client.step_class(14),
        Err(ClientError::StepInFlight)
    ));
    let stepped = client.receive_step().unwrap();
    assert_eq!((stepped.frame.frame, stepped.frames.len()), (3, 3));
    assert_eq!(client.step_class(14).unwrap().frame, 4);
    assert!(!ClientError::StepInFlight.is_retryable());
    client.close().unwrap();
}

/// Both environments refuse the same mistakes the same way, before anything runs, and go on.
#[test]
fn environments_refuse_bad_steps_alike() {
    let server = start_server();
    let (remote, _) = GameClient::connect(server.local_addr(), &options(0), TIMEOUT).unwrap();
    let local = LocalGame::new(coast(), &LocalOptions::from(&options(0))).unwrap();
    let mut envs: Vec<Box<dyn Environment>> = vec![Box::new(remote), Box::new(local)];
    for env in &mut envs {
        env.reset(ResetTo::Start).unwrap();
        let refusals = [
            (StepAction::Class(14), 0, "repeat 0"),
            (StepAction::Class(14), MAX_STEP_REPEAT + 1, "repeat 65"),
            (StepAction::Class(32), 1, "class 32"),
            (
                StepAction::Controls(Controls::new(0.0, f32::NAN, 0.0, 0.0)),
                1,
                "gas",
            ),
            (
                StepAction::Controls(Controls::new(2.0, 0.0, 0.0, 0.0)),
                1,
                "steering",
            ),
        ];
        for (action, repeat, named) in refusals {
            let err = env.start_step(action, repeat).unwrap_err();
            assert!(
                matches!(
                    err,
                    EnvError::InvalidRepeat { .. }
                        | EnvError::InvalidActionClass { .. }
                        | EnvError::InvalidControls(_)
                ),
                "{err:?}"
            );
            assert!(err.to_string().contains(named), "{named}: {err}");
            assert!(!err.is_retryable());
        }
        assert!(matches!(env.finish_step(), Err(EnvError::NoStepInFlight)));
        env.start_step(StepAction::Class(14), 2).unwrap();
        assert!(matches!(
            env.start_step(StepAction::Class(14), 2),
            Err(EnvError::StepInFlight)
        ));
        assert!(matches!(
            env.reset(ResetTo::Start),
            Err(EnvError::StepInFlight)
        ));
        assert_eq!(env.finish_step().unwrap().frame.frame, 2);
        assert_eq!(env.step(StepAction::Class(14), 1).unwrap().frame.frame, 3);
    }
}

/// The filter runs before every frame, on the telemetry of the frame before, and its controls
/// are the ones the frame runs with.
#[test]
fn a_control_filter_sees_and_sets_every_frame() {
    const LIMIT_MPS: f32 = 6.0;
    let seen: Arc<Mutex<Vec<f32>>> = Arc::default();
    let seen_by_filter = Arc::clone(&seen);
    let options = LocalOptions::from(&options(5));
    let mut limited = LocalGame::new(coast(), &options)
        .unwrap()
        .with_control_filter(Box::new(move |controls, telemetry| {
            seen_by_filter.lock().unwrap().push(telemetry.time_s);
            if telemetry.speed_mps > LIMIT_MPS {
                Controls {
                    gas: 0.0,
                    ..controls
                }
            } else {
                controls
            }
        }));
    let first = limited.reset(ResetTo::Start).unwrap();
    let mut times = vec![first.telemetry.time_s];
    let mut top_speed = 0f32;
    for _ in 0..10 {
        let stepped = limited.step(StepAction::Class(14), 20).unwrap();
        assert_eq!(stepped.frames.len(), 20);
        times.extend(stepped.frames.iter().map(|t| t.time_s));
        top_speed = stepped
            .frames
            .iter()
            .fold(top_speed, |top, t| top.max(t.speed_mps));
    }
    // One call per frame, each on the frame before it.
    let seen = seen.lock().unwrap();
    assert_eq!(seen.len(), 200);
    assert_eq!(seen[..], times[..200]);
    assert!(
        top_speed > LIMIT_MPS - 1.0 && top_speed < LIMIT_MPS + 2.0,
        "full gas under the limiter reached {top_speed} m/s"
    );
    // Unfiltered, the same gas goes well past the limit.
    let mut free = LocalGame::new(coast(), &options).unwrap();
    free.reset(ResetTo::Start).unwrap();
    let free_speed = (0..10)
        .map(|_| free.step(StepAction::Class(14), 20).unwrap())
        .last()
        .map(|s| s.frame.telemetry.speed_mps)
        .unwrap();
    assert!(free_speed > LIMIT_MPS + 4.0, "{free_speed} m/s");
}

#[test]
fn a_local_game_can_move_to_another_thread() {
    fn assert_send<T: Send>() {}
    assert_send::<LocalGame>();
    assert_send::<GameClient>();
}

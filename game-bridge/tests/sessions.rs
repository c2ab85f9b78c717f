//! Whole sessions over real TCP: faithful observations, many servers at once, reconnecting.

mod common;

use common::*;
use rally_game_bridge::{
    Backoff, ClientError, GameClient, ResetTo, ServerConfig, ServerHandle, SessionOptions,
};
use rally_proto::game::{ErrorCode, RespawnStrategy};
use std::time::Duration;

/// The expert drives 300 frames over TCP; every observation is byte for byte what the same
/// game, seeded the same, answers in-process.
#[test]
fn an_episode_over_tcp_matches_the_game_in_process() {
    let server = start_server();
    let distance = expert_plays_like_in_process(server.local_addr(), "coast", 2026);
    assert!(
        distance > 50.0,
        "the expert should have driven somewhere, got {distance} m"
    );
}

/// Same seed, same classes: same observations; the seed matters for the random respawn.
#[test]
fn sessions_are_deterministic_per_seed() {
    let server = start_server();
    let run = |seed| {
        let options = SessionOptions {
            seed,
            respawn: RespawnStrategy::RandomCheckpoint,
            ..SessionOptions::default()
        };
        let (mut client, _) = GameClient::connect(server.local_addr(), &options, TIMEOUT).unwrap();
        let mut checkpoints = Vec::new();
        let mut last = None;
        for _ in 0..4 {
            let first = client.reset(ResetTo::Default).unwrap();
            checkpoints.push(first.telemetry.checkpoint);
            last = Some(client.step_class(14).unwrap());
        }
        client.close().unwrap();
        (checkpoints, last.unwrap())
    };
    let (checkpoints_a, last_a) = run(5);
    let (checkpoints_b, last_b) = run(5);
    assert_eq!(checkpoints_a, checkpoints_b);
    assert_eq!(last_a, last_b);
    let seeds_differ = (6..10).any(|seed| run(seed).0 != checkpoints_a);
    assert!(
        seeds_differ,
        "other seeds never changed the respawn checkpoints"
    );
}

#[test]
fn nine_servers_serve_nine_clients_at_once() {
    let servers: Vec<ServerHandle> = (0..9).map(|_| start_server()).collect();
    let workers: Vec<_> = servers
        .iter()
        .enumerate()
        .map(|(i, server)| {
            let addr = server.local_addr();
            std::thread::spawn(move || {
                let options = SessionOptions {
                    seed: i as u64,
                    client_name: format!("worker-{i}"),
                    ..SessionOptions::default()
                };
                let (mut client, _) = GameClient::connect(addr, &options, TIMEOUT).unwrap();
                let mut observation = client.reset(ResetTo::Start).unwrap();
                for step in 1..=30u64 {
                    observation = client.step_class(26).unwrap(); // full left, full gas
                    assert_eq!(observation.frame, step);
                    assert_eq!(observation.image.len(), 84 * 84 * 3);
                }
                client.close().unwrap();
                observation.telemetry.speed_mps
            })
        })
        .collect();
    for (i, worker) in workers.into_iter().enumerate() {
        let speed = worker.join().expect("worker thread");
        assert!(speed > 1.0, "worker {i} never got going: {speed} m/s");
    }
    let ports: std::collections::HashSet<_> =
        servers.iter().map(|s| s.local_addr().port()).collect();
    assert_eq!(ports.len(), 9);
}

#[test]
fn a_client_reconnects_when_the_server_restarts() {
    let server = start_server();
    let addr = server.local_addr();
    let options = SessionOptions::default();
    let (mut client, _) = GameClient::connect(addr, &options, TIMEOUT).unwrap();
    client.reset(ResetTo::Start).unwrap();
    client.step_class(14).unwrap();

    server.shutdown().unwrap();
    // Usually the server's SHUTTING_DOWN; a reset instead if the socket was already gone.
    let err = client.step_class(14).unwrap_err();
    assert!(err.is_retryable(), "{err:?}");
    assert!(matches!(client.step_class(14), Err(ClientError::Broken)));

    // The game comes back on the same port a little later; the client keeps knocking.
    let restart = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(300));
        ServerHandle::spawn(ServerConfig {
            listen: addr,
            ..test_config()
        })
        .expect("restarts on the same port")
    });
    let backoff = Backoff {
        initial_delay: Duration::from_millis(20),
        max_delay: Duration::from_millis(100),
        multiplier: 2.0,
        give_up_after: Some(Duration::from_secs(10)),
    };
    let (mut client, _) =
        GameClient::connect_with_backoff(addr, &options, TIMEOUT, &backoff).expect("reconnects");
    let observation = client
        .reset(ResetTo::Start)
        .expect("a reset after reconnecting");
    assert_eq!(observation.frame, 0);
    client.step_class(14).unwrap();
    client.close().unwrap();
    drop(restart.join().unwrap());
}

#[test]
fn backoff_gives_up_on_permanent_refusals_and_after_its_deadline() {
    let server = start_server();
    let options = SessionOptions {
        stage: "atlantis".into(),
        ..SessionOptions::default()
    };
    let err = GameClient::connect_with_backoff(
        server.local_addr(),
        &options,
        TIMEOUT,
        &Backoff::default(),
    )
    .err()
    .expect("an unknown stage is refused");
    assert!(
        matches!(
            err,
            ClientError::Protocol {
                code: ErrorCode::UnknownStage,
                ..
            }
        ),
        "{err:?}"
    );
    assert!(!err.is_retryable());
    let addr = server.local_addr();
    drop(server);
    let backoff = Backoff {
        give_up_after: Some(Duration::from_millis(200)),
        ..Backoff::default()
    };
    let err = GameClient::connect_with_backoff(addr, &SessionOptions::default(), TIMEOUT, &backoff)
        .err()
        .expect("nobody listens any more");
    assert!(matches!(err, ClientError::Io(_)), "{err:?}");
}

//! Protocol overhead per step: a Step round trip over loopback TCP against the same game
//! stepped in-process, both at 84x84. Overhead = round trip - in-process step. Also a Step that
//! holds its class for `REPEAT` frames, rendering only the last: the cost per frame an action
//! repeat saves.

use criterion::{criterion_group, criterion_main, Criterion};
use rally_game_bridge::{
    GameClient, ResetTo, ServerConfig, ServerHandle, SessionOptions, StepAction,
};
use rally_sim::controls::control_class;
use rally_sim::{Game, GameConfig, ResetPosition, Stage};
use std::sync::Arc;
use std::time::Duration;

/// Straight ahead at half gas; both sides reset when the run ends, so they do the same work.
const CLASS: u32 = 13;
/// Frames per Step in the repeat benchmark.
const REPEAT: u32 = 4;

fn in_process(c: &mut Criterion) {
    let stage = Arc::new(Stage::load("coast").expect("built-in stage"));
    let mut game = Game::new(stage, GameConfig::default()).expect("game");
    let controls = control_class(CLASS).expect("a valid class");
    game.reset(ResetPosition::Start).expect("reset");
    c.bench_function("game step in-process 84x84", |b| {
        b.iter(|| {
            let frame = game.step(controls).expect("step");
            if frame.end.is_some() {
                game.reset(ResetPosition::Start).expect("reset");
            }
            frame.image.len()
        })
    });
}

fn over_tcp(c: &mut Criterion) {
    let server = ServerHandle::spawn(ServerConfig {
        listen: "127.0.0.1:0".parse().expect("an address"),
        ..ServerConfig::default()
    })
    .expect("server");
    let (mut client, _) = GameClient::connect(
        server.local_addr(),
        &SessionOptions::default(),
        Duration::from_secs(10),
    )
    .expect("connect");
    client.reset(ResetTo::Start).expect("reset");
    c.bench_function("step round trip over loopback TCP 84x84", |b| {
        b.iter(|| {
            let observation = client.step_class(CLASS).expect("step");
            if observation.done {
                client.reset(ResetTo::Start).expect("reset");
            }
            observation.image.len()
        })
    });
    client.reset(ResetTo::Start).expect("reset");
    let name = format!("step of {REPEAT} frames round trip over loopback TCP 84x84");
    c.bench_function(&name, |b| {
        b.iter(|| {
            let stepped = client
                .step_repeat(StepAction::Class(CLASS), REPEAT)
                .expect("step");
            if stepped.frame.done {
                client.reset(ResetTo::Start).expect("reset");
            }
            stepped.frame.image.len()
        })
    });
    client.close().expect("close");
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(50).measurement_time(Duration::from_secs(5));
    targets = in_process, over_tcp
}
criterion_main!(benches);

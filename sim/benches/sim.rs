//! Game steps per second on one core: 84x84 with rendering, and physics only. The expert drives
//! (its cost is measured apart); a run that ends restarts at a random checkpoint.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rally_sim::{Expert, Frame, Game, GameConfig, ResetPosition, Stage};
use std::hint::black_box;
use std::sync::Arc;

struct Driven {
    stage: Arc<Stage>,
    game: Game,
    expert: Expert,
    frame: Frame,
}

impl Driven {
    fn new(stage_name: &str, width: u32, height: u32, render: bool) -> Self {
        let stage = Arc::new(Stage::load(stage_name).expect("built-in stage"));
        let config = GameConfig {
            image_width: width,
            image_height: height,
            seed: 1,
            ..GameConfig::default()
        };
        let mut game = Game::new(Arc::clone(&stage), config).expect("game");
        game.set_rendering(render);
        let frame = game.reset(ResetPosition::RandomCheckpoint).expect("reset");
        Self {
            stage,
            game,
            expert: Expert::default(),
            frame,
        }
    }

    fn step(&mut self) {
        self.frame = if self.frame.end.is_some() {
            self.game.reset(ResetPosition::RandomCheckpoint)
        } else {
            let controls = self.expert.drive(&self.stage, &self.frame.telemetry);
            self.game.step(controls)
        }
        .expect("step");
        black_box(&self.frame.image);
    }
}

fn steps(c: &mut Criterion) {
    let mut group = c.benchmark_group("game_step");
    group.throughput(Throughput::Elements(1));
    for stage in ["coast", "mountain", "snow"] {
        let mut driven = Driven::new(stage, 84, 84, true);
        group.bench_function(format!("{stage}/84x84_rendered"), |b| {
            b.iter(|| driven.step())
        });
        let mut driven = Driven::new(stage, 84, 84, false);
        group.bench_function(format!("{stage}/physics_only"), |b| {
            b.iter(|| driven.step())
        });
    }
    let mut driven = Driven::new("mountain", 320, 240, true);
    group.bench_function("mountain/320x240_rendered", |b| b.iter(|| driven.step()));
    group.finish();

    let driven = Driven::new("mountain", 84, 84, false);
    c.bench_function("expert_drive", |b| {
        b.iter(|| black_box(driven.expert.drive(&driven.stage, &driven.frame.telemetry)))
    });
}

criterion_group!(benches, steps);
criterion_main!(benches);

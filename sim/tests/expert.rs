//! The expert driver finishes every shipped stage: proof that each is drivable.

mod common;

use rally_sim::{EndReason, Expert, ResetPosition, Stage};
use std::sync::Arc;

fn expert_run(name: &str) -> (Option<EndReason>, f64, u32, f64) {
    let stage = Arc::new(Stage::load(name).unwrap());
    let mut game = common::game_without_images(Arc::clone(&stage), 3);
    let expert = Expert::default();
    let mut frame = game.reset(ResetPosition::Start).unwrap();
    while frame.end.is_none() {
        frame = game.step(expert.drive(&stage, &frame.telemetry)).unwrap();
    }
    let t = frame.telemetry;
    let kmh = t.distance_m / t.time_s as f64 * 3.6;
    (frame.end, t.distance_m, t.hits, kmh)
}

#[test]
fn the_expert_finishes_every_shipped_stage() {
    // About 2 s in all in the dev profile (no images).
    for name in Stage::built_in_names() {
        let (end, distance, hits, kmh) = expert_run(name);
        assert_eq!(
            end,
            Some(EndReason::Finished),
            "{name}: ended at {distance:.0} m"
        );
        assert!(hits <= 2, "{name}: {hits} hits");
        assert!(
            (40.0..160.0).contains(&kmh),
            "{name}: {kmh:.0} km/h on average"
        );
    }
}

#[test]
fn the_expert_finishes_from_a_random_checkpoint_too() {
    let stage = Arc::new(Stage::load("snow").unwrap());
    let mut game = common::game_without_images(Arc::clone(&stage), 11);
    let expert = Expert::default();
    for _ in 0..2 {
        let mut frame = game.reset(ResetPosition::RandomCheckpoint).unwrap();
        while frame.end.is_none() {
            frame = game.step(expert.drive(&stage, &frame.telemetry)).unwrap();
        }
        assert_eq!(frame.end, Some(EndReason::Finished));
    }
}

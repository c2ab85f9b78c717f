//! Runs: resets, every way a run ends, hits, errors, telemetry and determinism.

mod common;

use common::{game_without_images, hold, short_stage, straight_stage};
use rally_sim::controls::Controls;
use rally_sim::{EndReason, Game, GameConfig, ResetPosition, SimError, Stage};
use std::sync::Arc;

const GAS: Controls = Controls::new(0.0, 1.0, 0.0, 0.0);
const IDLE: Controls = Controls::new(0.0, 0.0, 0.0, 0.0);

#[test]
fn end_reasons_have_their_wire_names() {
    let names: Vec<_> = EndReason::ALL.iter().map(|r| r.as_str()).collect();
    assert_eq!(
        names,
        ["finished", "stuck", "wrong_way", "off_road", "time_limit"]
    );
}

#[test]
fn a_car_that_does_not_move_is_stuck() {
    let mut game = game_without_images(straight_stage("tarmac", 8.0, 1000.0), 0);
    game.reset(ResetPosition::Start).unwrap();
    let frame = hold(&mut game, IDLE, 30 * 20);
    assert_eq!(frame.end, Some(EndReason::Stuck));
    assert!(
        (140..=160).contains(&frame.frame),
        "stuck after {} frames",
        frame.frame
    );
}

#[test]
fn turning_round_and_driving_back_is_wrong_way() {
    let mut game = game_without_images(straight_stage("tarmac", 20.0, 1000.0), 0);
    game.reset(ResetPosition::Checkpoint(3)).unwrap();
    // Creep forward, turn round on full lock, then drive back.
    hold(&mut game, Controls::new(0.0, 0.4, 0.0, 0.0), 30);
    let mut frame = hold(&mut game, Controls::new(1.0, 0.3, 0.0, 0.0), 30 * 6);
    let mut frames = 0;
    while frame.end.is_none() && frames < 30 * 20 {
        let back = frame.telemetry.heading_error_rad.abs() > 2.8;
        let steer = if back { 0.0 } else { 1.0 };
        frame = game.step(Controls::new(steer, 0.5, 0.0, 0.0)).unwrap();
        frames += 1;
    }
    assert_eq!(
        frame.end,
        Some(EndReason::WrongWay),
        "{:?}",
        frame.telemetry
    );
}

#[test]
fn leaving_the_road_far_behind_is_off_road() {
    let mut game = game_without_images(straight_stage("tarmac", 8.0, 2000.0), 0);
    game.reset(ResetPosition::Start).unwrap();
    hold(&mut game, GAS, 60);
    hold(&mut game, Controls::new(-0.4, 1.0, 0.0, 0.0), 12);
    let frame = hold(&mut game, GAS, 30 * 20);
    assert_eq!(frame.end, Some(EndReason::OffRoad), "{:?}", frame.telemetry);
    assert!(!frame.telemetry.on_road);
}

#[test]
fn the_frame_limit_ends_a_run() {
    let stage = straight_stage("tarmac", 8.0, 5000.0);
    let config = GameConfig {
        max_frames: 45,
        ..GameConfig::default()
    };
    let mut game = Game::new(stage, config).unwrap();
    game.set_rendering(false);
    game.reset(ResetPosition::Start).unwrap();
    let frame = hold(&mut game, GAS, 100);
    assert_eq!((frame.frame, frame.end), (45, Some(EndReason::TimeLimit)));
}

#[test]
fn the_expert_finishes_a_short_stage_with_a_hairpin() {
    let stage = short_stage();
    let mut game = game_without_images(Arc::clone(&stage), 0);
    let expert = rally_sim::Expert::default();
    let mut frame = game.reset(ResetPosition::Start).unwrap();
    while frame.end.is_none() {
        frame = game.step(expert.drive(&stage, &frame.telemetry)).unwrap();
    }
    assert_eq!(frame.end, Some(EndReason::Finished));
    assert_eq!(frame.telemetry.hits, 0);
    assert!(frame.telemetry.distance_m >= stage.length_m() - 0.5);
}

#[test]
fn errors_instead_of_panics() {
    let mut game = game_without_images(straight_stage("tarmac", 8.0, 500.0), 0);
    assert!(matches!(game.step(GAS), Err(SimError::NotReset)));
    let count = game.stage().checkpoints_m().len();
    assert!(matches!(
        game.reset(ResetPosition::Checkpoint(count)),
        Err(SimError::CheckpointOutOfRange { .. })
    ));
    game.reset(ResetPosition::Start).unwrap();
    for bad in [
        Controls::new(1.5, 0.0, 0.0, 0.0),
        Controls::new(0.0, f32::NAN, 0.0, 0.0),
        Controls::new(0.0, 0.0, -1.0, 0.0),
    ] {
        assert!(matches!(game.step(bad), Err(SimError::InvalidControl(_))));
    }
    let frame = hold(&mut game, IDLE, 30 * 10);
    assert_eq!(frame.end, Some(EndReason::Stuck));
    assert!(matches!(
        game.step(GAS),
        Err(SimError::RunEnded(EndReason::Stuck))
    ));
    // A reset starts over.
    assert_eq!(game.reset(ResetPosition::Start).unwrap().frame, 0);
    let zero = GameConfig {
        image_width: 0,
        ..GameConfig::default()
    };
    assert!(matches!(
        Game::new(straight_stage("tarmac", 8.0, 500.0), zero),
        Err(SimError::InvalidImageSize { .. })
    ));
}

#[test]
fn resets_are_at_rest_on_a_checkpoint_chosen_by_the_seed() {
    let stage = Arc::new(Stage::load("coast").unwrap());
    let starts = |seed| {
        let mut game = game_without_images(Arc::clone(&stage), seed);
        (0..8)
            .map(|_| {
                let frame = game.reset(ResetPosition::RandomCheckpoint).unwrap();
                assert_eq!(frame.telemetry.speed_mps, 0.0);
                assert_eq!(frame.frame, 0);
                frame.telemetry.distance_m
            })
            .collect::<Vec<_>>()
    };
    let a = starts(1);
    assert_eq!(a, starts(1));
    assert_ne!(a, starts(2));
    for s in &a {
        assert!(
            stage.checkpoints_m().iter().any(|c| (c - s).abs() < 0.5),
            "{s}"
        );
    }
    let mut game = game_without_images(Arc::clone(&stage), 0);
    let frame = game.reset(ResetPosition::Checkpoint(5)).unwrap();
    assert!((frame.telemetry.distance_m - 500.0).abs() < 0.5);
    assert_eq!(frame.telemetry.checkpoint, 5);
}

#[test]
fn a_guard_rail_is_solid_and_counts_one_hit_per_contact() {
    let text = "name = \"rail\"\ntheme = \"coast\"\n[defaults]\nwidth = 7\n\
                right = { barrier = \"guard_rail\" }\n[[section]]\nkind = \"straight\"\nlength = 1500\n";
    let stage = Arc::new(Stage::from_toml_str(text, "rail").unwrap());
    let mut game = game_without_images(Arc::clone(&stage), 0);
    game.reset(ResetPosition::Start).unwrap();
    let before = hold(&mut game, GAS, 75);
    let mut frame = hold(&mut game, Controls::new(-0.15, 1.0, 0.0, 0.0), 10);
    let limit = 3.5 + 0.5;
    let mut speed_at_hit = None;
    for _ in 0..90 {
        frame = game.step(Controls::new(-0.1, 0.5, 0.0, 0.0)).unwrap();
        let t = frame.telemetry;
        if t.hit_this_frame && speed_at_hit.is_none() {
            speed_at_hit = Some(t.speed_mps);
        }
        // Never through the rail (the car's half width is 0.9 m).
        assert!(t.lateral_offset_m > -(limit - 0.85), "{t:?}");
    }
    assert!(speed_at_hit.is_some(), "never touched the rail");
    assert_eq!(
        frame.telemetry.hits, 1,
        "scraping along the rail is one hit"
    );
    assert!(frame.telemetry.speed_mps < before.telemetry.speed_mps + 10.0);
}

#[test]
fn a_tree_stops_the_car_and_is_a_hit() {
    let text = "name = \"trees\"\ntheme = \"forest\"\n[defaults]\nwidth = 7\n\
                right = { objects = \"tree\", spacing = 8, offset = 0.5 }\n\
                [[section]]\nkind = \"straight\"\nlength = 1000\n";
    let stage = Arc::new(Stage::from_toml_str(text, "trees").unwrap());
    let mut game = game_without_images(Arc::clone(&stage), 0);
    game.reset(ResetPosition::Start).unwrap();
    hold(&mut game, GAS, 45);
    let mut frame = hold(&mut game, Controls::new(-0.3, 0.5, 0.0, 0.0), 10);
    for _ in 0..30 * 5 {
        if frame.telemetry.hits > 0 || frame.end.is_some() {
            break;
        }
        frame = game.step(Controls::new(0.0, 0.5, 0.0, 0.0)).unwrap();
    }
    assert!(frame.telemetry.hits >= 1, "{:?}", frame.telemetry);
    // Out of every tree: no tree centre inside the car's footprint.
    let car = frame.telemetry.position.xy();
    for tree in stage.objects() {
        assert!(
            (tree.position.xy() - car).length() > tree.radius,
            "inside {tree:?}"
        );
    }
    let after = hold(&mut game, Controls::new(0.0, 0.0, 0.0, 0.0), 5);
    assert!(after.telemetry.speed_mps < 15.0, "{:?}", after.telemetry);
}

#[test]
fn telemetry_has_the_protos_signs_and_units() {
    let stage = short_stage();
    let mut game = game_without_images(Arc::clone(&stage), 0);
    game.reset(ResetPosition::Start).unwrap();
    hold(&mut game, GAS, 90);
    // Drift left of the centre, pointing left.
    let frame = hold(&mut game, Controls::new(0.3, 0.5, 0.0, 0.0), 8);
    let t = frame.telemetry;
    assert!(
        t.heading_error_rad > 0.0 && t.lateral_offset_m > 0.0,
        "{t:?}"
    );
    assert!(t.speed_mps > 5.0 && t.time_s > 1.7 && t.gear >= 1 && t.engine_rpm > 900.0);
    assert_eq!(t.road_width_m, 7.0);
    assert!(t.on_road);
    assert_eq!(t.surface, rally_sim::world::Surface::Gravel);
    assert!(t.design_speed_kmh > 0.0 && t.distance_m > 10.0);
    assert_eq!(t.checkpoint, 0);
}

fn scripted(i: u32) -> Controls {
    // A fixed wavy drive.
    let steering = ((i as f32) * 0.05).sin() * 0.6;
    Controls::new(
        steering,
        if i % 40 < 30 { 1.0 } else { 0.0 },
        0.0,
        (i % 97 == 0) as u8 as f32,
    )
}

#[test]
fn the_same_seed_and_controls_give_the_same_frames() {
    let stage = Arc::new(Stage::load("mountain").unwrap());
    let run = |seed| {
        let mut game = Game::new(
            Arc::clone(&stage),
            GameConfig {
                seed,
                ..GameConfig::default()
            },
        )
        .unwrap();
        let mut frames = vec![game.reset(ResetPosition::RandomCheckpoint).unwrap()];
        for i in 0..200 {
            let frame = game.step(scripted(i)).unwrap();
            let end = frame.end.is_some();
            frames.push(frame);
            if end {
                break;
            }
        }
        frames
    };
    let (a, b, c) = (run(9), run(9), run(10));
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.image, y.image);
        assert_eq!(x.telemetry, y.telemetry);
        assert_eq!(x.end, y.end);
    }
    assert_eq!(a[0].image.len(), 84 * 84 * 3);
    assert_ne!(
        a[0].image, c[0].image,
        "another seed, another light or start"
    );
}

/// Skipping the images of some frames changes nothing else: the telemetry of every frame and the
/// images rendered afterwards are what stepping with images gives.
#[test]
fn frames_stepped_without_images_change_nothing_but_the_image() {
    let stage = Arc::new(Stage::load("coast").unwrap());
    let new_game = || {
        Game::new(
            Arc::clone(&stage),
            GameConfig {
                seed: 4,
                ..GameConfig::default()
            },
        )
        .unwrap()
    };
    let (mut with_images, mut skipping) = (new_game(), new_game());
    let first = with_images.reset(ResetPosition::Start).unwrap();
    skipping.reset(ResetPosition::Start).unwrap();
    assert_eq!(skipping.render_image(), first.image, "the reset's image");
    for i in 0..120 {
        let full = with_images.step(scripted(i)).unwrap();
        let bare = skipping.step_without_image(scripted(i)).unwrap();
        assert!(bare.image.is_empty());
        assert_eq!(
            (bare.frame, bare.telemetry, bare.end),
            (full.frame, full.telemetry, full.end)
        );
        // Render only now and then, as a Step with a repeat does.
        if i % 7 == 6 {
            assert!(skipping.render_image() == full.image, "image at frame {i}");
        }
    }
    // Also when rendering is switched off: asked for, the image is rendered.
    skipping.set_rendering(false);
    assert_eq!(skipping.render_image().len(), 84 * 84 * 3);
}

//! What the camera sees in the game: road below, sky above, themes that differ.

mod common;

use rally_sim::controls::Controls;
use rally_sim::{Game, GameConfig, ResetPosition, Stage};
use std::sync::Arc;

fn pixel(image: &[u8], width: usize, x: usize, y: usize) -> [f32; 3] {
    let i = (y * width + x) * 3;
    [image[i] as f32, image[i + 1] as f32, image[i + 2] as f32]
}

fn mean(image: &[u8]) -> [f32; 3] {
    let mut sum = [0.0f32; 3];
    for px in image.chunks(3) {
        for c in 0..3 {
            sum[c] += px[c] as f32;
        }
    }
    sum.map(|s| s / (image.len() / 3) as f32)
}

#[test]
fn on_a_straight_the_road_is_below_and_the_sky_above() {
    let stage = common::straight_stage("tarmac", 8.0, 1000.0);
    let mut game = Game::new(stage, GameConfig::default()).unwrap();
    game.reset(ResetPosition::Start).unwrap();
    let frame = common::hold(&mut game, Controls::new(0.0, 1.0, 0.0, 0.0), 30);
    let (w, h) = (84, 84);
    assert_eq!(frame.image.len(), w * h * 3);
    // Tarmac is a mid grey; the bottom centre of the view is road.
    for x in [38, 42, 46] {
        let p = pixel(&frame.image, w, x, h - 2);
        let grey = (p[0] - p[1]).abs() < 15.0 && (p[2] - p[0]).abs() < 20.0;
        assert!(grey && (35.0..130.0).contains(&p[0]), "bottom centre {p:?}");
    }
    // The top rows are sky: bright and blue.
    for y in [0, 2] {
        for x in [5, 42, 78] {
            let p = pixel(&frame.image, w, x, y);
            assert!(p[2] > p[0] + 15.0 && p[2] > 140.0, "top ({x}, {y}) {p:?}");
        }
    }
}

#[test]
fn themes_look_different() {
    let means: Vec<[f32; 3]> = Stage::built_in_names()
        .into_iter()
        .map(|name| {
            let stage = Arc::new(Stage::load(name).unwrap());
            let mut game = Game::new(stage, GameConfig::default()).unwrap();
            mean(&game.reset(ResetPosition::Start).unwrap().image)
        })
        .collect();
    for (i, a) in means.iter().enumerate() {
        for b in &means[i + 1..] {
            let d: f32 = (0..3).map(|c| (a[c] - b[c]).powi(2)).sum::<f32>().sqrt();
            assert!(d > 8.0, "{a:?} vs {b:?}");
        }
    }
}

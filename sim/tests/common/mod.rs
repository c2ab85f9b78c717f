//! Small stages and drivers shared by the integration tests.
#![allow(dead_code)]

use rally_sim::controls::Controls;
use rally_sim::{Frame, Game, GameConfig, Stage};
use std::sync::Arc;

/// A straight stage of one surface, `width` m wide and `length` m long, nothing beside it.
pub fn straight_stage(surface: &str, width: f64, length: f64) -> Arc<Stage> {
    let text = format!(
        "name = \"straight\"\ntheme = \"coast\"\n[defaults]\nwidth = {width}\nsurface = \"{surface}\"\n\
         [[section]]\nkind = \"straight\"\nlength = {length}\n"
    );
    Arc::new(Stage::from_toml_str(&text, "straight test stage").expect("valid test stage"))
}

/// A short stage with every kind of section: a straight, clothoids, a hairpin, crests.
pub const SHORT_STAGE: &str = r#"
name = "short"
theme = "mountain"
[defaults]
width = 7
surface = "gravel"

[[section]]
kind = "straight"
length = 120
grade = 4

[[section]]
kind = "transition"
length = 20

[[section]]
kind = "arc"
radius = 60
turn = "left"
angle_deg = 60

[[section]]
kind = "transition"
length = 20

[[section]]
kind = "straight"
length = 100
hump = 1.0
grade = -3
left = { barrier = "guard_rail" }
right = { objects = "tree", spacing = 10, offset = 3 }

[[section]]
kind = "transition"
length = 12

[[section]]
kind = "arc"
radius = 12
turn = "right"
angle_deg = 120
bank = 6
surface = "tarmac"

[[section]]
kind = "transition"
length = 12

[[section]]
kind = "straight"
length = 150
"#;

pub fn short_stage() -> Arc<Stage> {
    Arc::new(Stage::from_toml_str(SHORT_STAGE, "short test stage").expect("valid short stage"))
}

pub fn game_without_images(stage: Arc<Stage>, seed: u64) -> Game {
    let mut game = Game::new(
        stage,
        GameConfig {
            seed,
            ..GameConfig::default()
        },
    )
    .expect("game");
    game.set_rendering(false);
    game
}

/// Steps `game` with `controls` until the run ends or `frames` frames went by.
pub fn hold(game: &mut Game, controls: Controls, frames: u32) -> Frame {
    let mut last = None;
    for _ in 0..frames {
        let frame = game.step(controls).expect("step");
        let ended = frame.end.is_some();
        last = Some(frame);
        if ended {
            break;
        }
    }
    last.expect("at least one frame")
}

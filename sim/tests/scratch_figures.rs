mod common;
use rally_sim::controls::Controls;
use rally_sim::math::Vec2;
use rally_sim::physics::{self, CarParams, CarState, Ground, Inputs};
use rally_sim::world::Surface;
use rally_sim::*;
use std::sync::Arc;
#[test]
fn figures() {
    for surf in ["tarmac","gravel","snow"] {
        let mut game = common::game_without_images(common::straight_stage(surf, 8.0, 3000.0), 0);
        game.reset(ResetPosition::Start).unwrap();
        for _ in 0..30*30 { let f = game.step(Controls::new(0.0,1.0,0.0,0.0)).unwrap(); if f.telemetry.speed_mps >= 100.0/3.6 { println!("0-100 {surf}: {:.2} s", f.telemetry.time_s); break; } }
    }
    let p = CarParams::default();
    for s in [Surface::Tarmac, Surface::Gravel, Surface::Snow, Surface::Ice, Surface::OffRoad] {
        let mut car = CarState::at_rest(Vec2::new(0.0,0.0), 0.0, &p); car.vx = 100.0/3.6; car.gear = 3;
        let g = Ground{surface: s, slope_forward: 0.0, slope_left: 0.0};
        let mut n = 0; while car.speed() > 0.05 && n < 240*60 { physics::step(&mut car, &p, &Inputs{brake:1.0, ..Default::default()}, &g, 1.0/240.0); n+=1; }
        println!("brake 100-0 {s:?}: {:.1} m", car.position.length());
    }
    let mut car = CarState::at_rest(Vec2::new(0.0,0.0), 0.0, &p); car.vx=20.0;
    for _ in 0..240*120 { physics::step(&mut car, &p, &Inputs{gas:1.0, ..Default::default()}, &Ground{surface: Surface::Tarmac, slope_forward:0.0, slope_left:0.0}, 1.0/240.0); }
    println!("top speed {:.1} km/h", car.speed()*3.6);
    for name in Stage::built_in_names() {
        let stage = Arc::new(Stage::load(name).unwrap());
        let mut game = common::game_without_images(stage.clone(), 0);
        let e = Expert::default();
        let mut f = game.reset(ResetPosition::Start).unwrap();
        while f.end.is_none() { f = game.step(e.drive(&stage, &f.telemetry)).unwrap(); }
        println!("expert {name}: {:?} {:.2} km in {:.0} s, {:.1} km/h, hits {}", f.end, f.telemetry.distance_m/1000.0, f.telemetry.time_s, f.telemetry.distance_m/f.telemetry.time_s as f64*3.6, f.telemetry.hits);
    }
}

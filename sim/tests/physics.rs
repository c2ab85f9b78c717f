//! Plausibility of the vehicle model: acceleration, braking per surface, the grip limit in
//! corners and the hand brake.

mod common;

use rally_sim::controls::Controls;
use rally_sim::math::Vec2;
use rally_sim::physics::{self, CarParams, CarState, Ground, Inputs};
use rally_sim::world::Surface;
use rally_sim::{Expert, ResetPosition};

const DT: f64 = 1.0 / 240.0;

fn flat(surface: Surface) -> Ground {
    Ground {
        surface,
        slope_forward: 0.0,
        slope_left: 0.0,
    }
}

fn moving_car(speed: f64, params: &CarParams) -> CarState {
    let mut car = CarState::at_rest(Vec2::new(0.0, 0.0), 0.0, params);
    car.vx = speed;
    car.gear = 3;
    car
}

#[test]
fn zero_to_hundred_on_tarmac_takes_a_rally_cars_time() {
    let mut game = common::game_without_images(common::straight_stage("tarmac", 8.0, 1500.0), 0);
    game.reset(ResetPosition::Start).unwrap();
    let mut seconds = None;
    for _ in 0..30 * 15 {
        let frame = game.step(Controls::new(0.0, 1.0, 0.0, 0.0)).unwrap();
        if frame.telemetry.speed_mps >= 100.0 / 3.6 {
            seconds = Some(frame.telemetry.time_s);
            break;
        }
    }
    let seconds = seconds.expect("never reached 100 km/h");
    assert!((2.5..=6.0).contains(&seconds), "0-100 km/h in {seconds} s");
}

#[test]
fn top_speed_is_that_of_a_rally_car() {
    let params = CarParams::default();
    let mut car = moving_car(20.0, &params);
    let full = Inputs {
        gas: 1.0,
        ..Inputs::default()
    };
    for _ in 0..240 * 90 {
        physics::step(&mut car, &params, &full, &flat(Surface::Tarmac), DT);
    }
    let kmh = car.speed() * 3.6;
    assert!((170.0..=210.0).contains(&kmh), "top speed {kmh} km/h");
}

fn braking_distance(surface: Surface) -> f64 {
    let params = CarParams::default();
    let mut car = moving_car(100.0 / 3.6, &params);
    let brake = Inputs {
        brake: 1.0,
        ..Inputs::default()
    };
    for _ in 0..240 * 30 {
        physics::step(&mut car, &params, &brake, &flat(surface), DT);
        if car.speed() < 0.05 {
            break;
        }
    }
    assert!(
        car.speed() < 0.05,
        "{surface:?}: still at {} m/s",
        car.speed()
    );
    car.position.length()
}

#[test]
fn braking_from_100_is_shortest_on_tarmac_then_gravel_then_snow() {
    let tarmac = braking_distance(Surface::Tarmac);
    let gravel = braking_distance(Surface::Gravel);
    let snow = braking_distance(Surface::Snow);
    let ice = braking_distance(Surface::Ice);
    assert!(
        tarmac < gravel && gravel < snow && snow < ice,
        "{tarmac} {gravel} {snow} {ice}"
    );
    // Physics: v^2 / (2 mu g) is 39 m at mu = 1; ABS and load transfer cost a little.
    assert!((35.0..55.0).contains(&tarmac), "tarmac {tarmac} m");
    assert!((80.0..140.0).contains(&snow), "snow {snow} m");
}

/// Drives `stage` with the expert's steering and a speed governor at `target` m/s; returns the
/// largest distance beyond the road edge and the largest body slip angle.
fn corner_at(speed: f64) -> (f32, f32) {
    // A 300 m run-up, then a left arc of radius 40 m.
    let text = r#"
name = "corner"
theme = "coast"
[defaults]
width = 7
surface = "tarmac"
bank = 0
[[section]]
kind = "straight"
length = 300
[[section]]
kind = "transition"
length = 10
[[section]]
kind = "arc"
radius = 40
turn = "left"
angle_deg = 150
[[section]]
kind = "transition"
length = 10
[[section]]
kind = "straight"
length = 200
"#;
    let stage = std::sync::Arc::new(rally_sim::Stage::from_toml_str(text, "corner").unwrap());
    let mut game = common::game_without_images(stage.clone(), 0);
    let expert = Expert::default();
    let mut frame = game.reset(ResetPosition::Start).unwrap();
    let (mut over_edge, mut slip) = (f32::MIN, 0.0f32);
    while frame.end.is_none() && frame.telemetry.distance_m < 450.0 {
        let steer = expert.drive(&stage, &frame.telemetry).steering;
        let v = frame.telemetry.speed_mps as f64;
        let (gas, brake) = if v < speed - 0.5 {
            (1.0, 0.0)
        } else if v > speed + 1.5 {
            (0.0, 1.0)
        } else {
            (0.4, 0.0)
        };
        frame = game.step(Controls::new(steer, gas, brake, 0.0)).unwrap();
        let t = &frame.telemetry;
        if t.distance_m > 300.0 {
            over_edge = over_edge.max(t.lateral_offset_m.abs() - 0.5 * t.road_width_m);
            slip = slip.max(t.slip_angle_rad.abs());
        }
    }
    (over_edge, slip)
}

#[test]
fn cornering_beyond_the_grip_limit_slides_or_leaves_the_road() {
    // Grip limit of a 40 m radius on tarmac: sqrt(mu g R) = 19.8 m/s (71 km/h).
    let (over_edge, slip) = corner_at(14.0);
    assert!(
        over_edge < 0.0 && slip < 0.1,
        "below the limit: {over_edge} m off, slip {slip}"
    );
    let (over_edge, slip) = corner_at(30.0);
    assert!(
        over_edge > 1.0 || slip > 0.2,
        "above the limit: {over_edge} m off, slip {slip}"
    );
}

fn yaw_after_turning(hand_brake: f64) -> (f64, f64) {
    let params = CarParams::default();
    let mut car = moving_car(15.0, &params);
    let inputs = Inputs {
        steering: 0.6,
        hand_brake,
        ..Inputs::default()
    };
    let mut peak_rate: f64 = 0.0;
    for _ in 0..240 {
        physics::step(&mut car, &params, &inputs, &flat(Surface::Gravel), DT);
        peak_rate = peak_rate.max(car.yaw_rate.abs());
    }
    (car.yaw, peak_rate)
}

#[test]
fn the_hand_brake_makes_the_car_rotate_more() {
    let (yaw_plain, rate_plain) = yaw_after_turning(0.0);
    let (yaw_hand, rate_hand) = yaw_after_turning(1.0);
    assert!(
        rate_hand > 1.2 * rate_plain,
        "yaw rate {rate_hand} vs {rate_plain}"
    );
    assert!(yaw_hand > yaw_plain, "turned {yaw_hand} vs {yaw_plain} rad");
}

#[test]
fn a_parked_car_stays_put_and_gravity_pulls_on_slopes() {
    let params = CarParams::default();
    let mut car = CarState::at_rest(Vec2::new(0.0, 0.0), 0.0, &params);
    for _ in 0..240 * 3 {
        physics::step(
            &mut car,
            &params,
            &Inputs::default(),
            &flat(Surface::Tarmac),
            DT,
        );
    }
    assert!(car.position.length() < 0.01, "crept {:?}", car.position);
    let downhill = Ground {
        slope_forward: -0.15,
        ..flat(Surface::Tarmac)
    };
    for _ in 0..240 * 3 {
        physics::step(&mut car, &params, &Inputs::default(), &downhill, DT);
    }
    assert!(car.vx > 2.0, "rolled at {} m/s down a 15% slope", car.vx);
    assert!(car.vx.is_finite() && car.vy.is_finite() && car.yaw_rate.is_finite());
}

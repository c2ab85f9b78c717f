use rally_sim::*;
use std::sync::Arc;

#[test]
fn trace() {
    let name = std::env::var("STAGE").unwrap_or("coast".into());
    let stage = Arc::new(Stage::load(&name).unwrap());
    let mut g = Game::new(stage.clone(), GameConfig::default()).unwrap();
    g.set_rendering(false);
    let mut f = g.reset(ResetPosition::Start).unwrap();
    let e = Expert::default();
    while f.end.is_none() {
        let c = e.drive(&stage, &f.telemetry);
        f = g.step(c).unwrap();
        let t = &f.telemetry;
        if f.frame % 10 == 0 || f.end.is_some() {
            println!("{:5} s {:6.1} lat {:5.1} he {:5.2} slip {:5.2} v {:5.1} k {:6.3} steer {:5.2} gas {:.1} br {:.0} yawr {:5.2} {:?}", f.frame, t.distance_m, t.lateral_offset_m, t.heading_error_rad, t.slip_angle_rad, t.speed_mps*3.6, t.curvature_per_m, c.steering, c.gas, c.brake, g.car().yaw_rate, t.surface);
        }
    }
    println!("{:?}", f.end);
}

//! The expert driver: pure pursuit of the centre line on privileged telemetry, and a speed plan
//! from the road's curvature and grip that brakes early enough for every corner ahead. A
//! baseline for agents and the proof that every stage can be driven to the finish.

use crate::controls::Controls;
use crate::game::Telemetry;
use crate::physics::{grip, CarParams, GRAVITY};
use crate::stage::Stage;

/// Tuning of the expert.
#[derive(Clone, Debug)]
pub struct Expert {
    /// Share of the surface's grip used in corners (the rest is margin).
    pub cornering_grip: f64,
    /// Share of the surface's grip used when braking for a corner.
    pub braking_grip: f64,
    /// Fastest the expert ever goes, m/s.
    pub max_speed_mps: f64,
    /// Steering per metre off the centre line, rad/m.
    pub cross_track_gain: f64,
    wheelbase: f64,
    max_steer_rad: f64,
}

impl Default for Expert {
    fn default() -> Self {
        Self::new(&CarParams::default())
    }
}

impl Expert {
    pub fn new(car: &CarParams) -> Self {
        Self {
            cornering_grip: 0.7,
            braking_grip: 0.55,
            max_speed_mps: 45.0,
            cross_track_gain: 0.03,
            wheelbase: car.wheelbase(),
            max_steer_rad: car.max_steer_rad,
        }
    }

    /// Controls for the next frame, from the telemetry of the last one.
    pub fn drive(&self, stage: &Stage, t: &Telemetry) -> Controls {
        let speed = t.speed_mps as f64;
        let s = t.distance_m;
        let position = t.position.xy();
        let heading = t.heading_rad as f64;

        // Pure pursuit: steer onto the arc through a point of the centre line ahead.
        let look_ahead = (4.0 + 0.6 * speed).clamp(6.0, 35.0);
        let target = stage.sample_at(s + look_ahead).centre.xy();
        let d = target - position;
        // Pursuit from the direction of travel, which differs from the heading in a slide; the
        // slip angle added back is the counter-steer that keeps a slide in check.
        let slip = if speed > 3.0 {
            t.slip_angle_rad as f64
        } else {
            0.0
        };
        let alpha = crate::stage::wrap_angle(d.y.atan2(d.x) - heading - slip);
        let distance = d.length().max(1.0);
        let curvature = 2.0 * alpha.sin() / distance;
        // A little more than the kinematic angle: tires need slip to turn.
        // Cross-track feedback removes the steady offset pursuit leaves when tires slip in long
        // corners.
        let cross_track = -self.cross_track_gain * t.lateral_offset_m as f64;
        let steer_angle = 1.2 * (curvature * self.wheelbase).atan() + slip + cross_track;
        let steering = (steer_angle / self.max_steer_rad).clamp(-1.0, 1.0);

        // Speed plan: the slowest of "corner speed plus what braking gains over the distance to
        // it" over the road ahead.
        let mut mu_braking = grip(t.surface).mu;
        let horizon =
            (speed * speed / (2.0 * self.braking_grip * mu_braking * GRAVITY) + 40.0).min(300.0);
        // Less grip, less control authority: slower on slippery straights too.
        let mut allowed = self.max_speed_mps * grip(t.surface).mu.sqrt();
        let mut d_ahead = 0.0;
        while d_ahead <= horizon {
            let sample = stage.sample_at(s + d_ahead);
            let mu = grip(sample.surface).mu;
            // Braking happens on the worst surface between here and there.
            mu_braking = mu_braking.min(mu);
            let braking = self.braking_grip * mu_braking * GRAVITY;
            let k = sample.curvature.abs().max(1e-4);
            let corner = (self.cornering_grip * mu * GRAVITY / k).sqrt();
            let reachable = (corner * corner + 2.0 * braking * d_ahead).sqrt();
            allowed = allowed.min(reachable);
            d_ahead += 2.0;
        }
        // Off the line: slow down to get back.
        let margin = 0.5 * t.road_width_m as f64 - t.lateral_offset_m.abs() as f64;
        if margin < 0.5 {
            allowed *= 0.85;
        }
        let error = allowed - speed;
        let (gas, brake) = if error < -1.5 {
            (0.0, 1.0)
        } else if error < 0.0 {
            (0.0, 0.0)
        } else if slip.abs() > 0.15 {
            // Sliding: ease off until the tires grip again.
            (0.3, 0.0)
        } else {
            ((error / 2.0).clamp(0.3, 1.0), 0.0)
        };
        Controls::new(steering as f32, gas as f32, brake as f32, 0.0)
    }
}

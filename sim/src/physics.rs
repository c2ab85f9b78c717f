//! The car: a dynamic single-track (bicycle) model with per-axle tire slip, a Pacejka-like
//! lateral force limited by a friction circle, load transfer, a geared engine with a power curve,
//! 4WD, brakes, a hand brake that locks the rear wheels, aerodynamic drag, rolling resistance and
//! gravity along slopes and across banking.
//!
//! Body frame: x forward, y left; yaw counter-clockwise. Forces in newtons, SI units throughout.

use crate::math::Vec2;
use crate::world::Surface;

pub const GRAVITY: f64 = 9.81;
/// Share of an axle's grip its brake may use (the ABS limit).
const ABS_SHARE: f64 = 0.95;

/// Fixed parameters of the car (a 4WD rally car).
#[derive(Clone, Debug)]
pub struct CarParams {
    pub mass_kg: f64,
    /// Yaw moment of inertia, kg m^2.
    pub yaw_inertia: f64,
    /// Centre of mass to front / rear axle, m.
    pub cg_to_front: f64,
    pub cg_to_rear: f64,
    pub cg_height: f64,
    pub track_width: f64,
    pub wheel_radius: f64,
    /// Peak engine power, W, reached at `peak_power_rpm`.
    pub peak_power_w: f64,
    pub peak_power_rpm: f64,
    pub max_torque_nm: f64,
    pub idle_rpm: f64,
    pub redline_rpm: f64,
    pub gear_ratios: Vec<f64>,
    pub final_drive: f64,
    pub drivetrain_efficiency: f64,
    /// Share of drive force at the front axle.
    pub front_drive_share: f64,
    /// Brake force at full pedal as a multiple of the weight.
    pub max_brake_g: f64,
    pub front_brake_share: f64,
    /// Drag coefficient times frontal area, m^2.
    pub drag_area: f64,
    pub air_density: f64,
    /// Road-wheel angle at full steering, rad.
    pub max_steer_rad: f64,
    /// How fast the road wheels turn, rad/s.
    pub steer_rate_rad_s: f64,
    /// The front tires reach their peak at this many times the rear's slip angle: softer front
    /// tires make the car understeer a little, so it is stable at speed.
    pub front_slip_factor: f64,
    /// Half the car's width and length, m (for collisions).
    pub half_width: f64,
    pub half_length: f64,
}

impl Default for CarParams {
    fn default() -> Self {
        Self {
            mass_kg: 1250.0,
            yaw_inertia: 1800.0,
            cg_to_front: 1.2,
            cg_to_rear: 1.3,
            cg_height: 0.5,
            track_width: 1.55,
            wheel_radius: 0.32,
            peak_power_w: 220_000.0,
            peak_power_rpm: 6500.0,
            max_torque_nm: 450.0,
            idle_rpm: 1000.0,
            redline_rpm: 7500.0,
            gear_ratios: vec![3.0, 2.2, 1.7, 1.38, 1.16, 1.0],
            final_drive: 4.6,
            drivetrain_efficiency: 0.88,
            front_drive_share: 0.45,
            max_brake_g: 1.4,
            front_brake_share: 0.7,
            drag_area: 0.95,
            air_density: 1.2,
            max_steer_rad: 0.5,
            steer_rate_rad_s: 3.0,
            front_slip_factor: 1.4,
            half_width: 0.9,
            half_length: 2.1,
        }
    }
}

impl CarParams {
    pub fn wheelbase(&self) -> f64 {
        self.cg_to_front + self.cg_to_rear
    }
}

/// How a surface grips: peak friction, the slip angle of the peak, rolling resistance.
#[derive(Clone, Copy, Debug)]
pub struct Grip {
    pub mu: f64,
    pub peak_slip_rad: f64,
    pub rolling_resistance: f64,
}

/// Tire-road properties of each surface.
pub fn grip(surface: Surface) -> Grip {
    let (mu, peak_slip_rad, rolling_resistance) = match surface {
        Surface::Tarmac => (1.0, 0.12, 0.015),
        Surface::Gravel => (0.65, 0.17, 0.03),
        Surface::Snow => (0.4, 0.2, 0.04),
        Surface::Ice => (0.15, 0.2, 0.015),
        Surface::OffRoad => (0.5, 0.2, 0.15),
    };
    Grip {
        mu,
        peak_slip_rad,
        rolling_resistance,
    }
}

/// Driver inputs, already validated.
#[derive(Clone, Copy, Debug, Default)]
pub struct Inputs {
    pub steering: f64,
    pub gas: f64,
    pub brake: f64,
    pub hand_brake: f64,
}

/// The ground under the car: slopes as dz per metre along the car's forward and left axes.
#[derive(Clone, Copy, Debug)]
pub struct Ground {
    pub surface: Surface,
    pub slope_forward: f64,
    pub slope_left: f64,
}

/// The car's moving state.
#[derive(Clone, Debug)]
pub struct CarState {
    /// World position of the centre of mass in the ground plane.
    pub position: Vec2,
    /// Yaw, rad, counter-clockwise from +x.
    pub yaw: f64,
    /// Body-frame velocity, m/s.
    pub vx: f64,
    pub vy: f64,
    /// Yaw rate, rad/s.
    pub yaw_rate: f64,
    /// Road-wheel angle, rad.
    pub steer: f64,
    /// Body-frame acceleration of the last substep (for load transfer, body roll and pitch).
    pub ax: f64,
    pub ay: f64,
    /// 1-based gear.
    pub gear: usize,
    pub engine_rpm: f64,
}

impl CarState {
    /// At rest at `position`, pointing along `yaw`.
    pub fn at_rest(position: Vec2, yaw: f64, params: &CarParams) -> Self {
        Self {
            position,
            yaw,
            vx: 0.0,
            vy: 0.0,
            yaw_rate: 0.0,
            steer: 0.0,
            ax: 0.0,
            ay: 0.0,
            gear: 1,
            engine_rpm: params.idle_rpm,
        }
    }
    pub fn speed(&self) -> f64 {
        self.vx.hypot(self.vy)
    }
    /// World-frame velocity.
    pub fn velocity(&self) -> Vec2 {
        let (s, c) = self.yaw.sin_cos();
        Vec2::new(self.vx * c - self.vy * s, self.vx * s + self.vy * c)
    }
    pub fn set_velocity(&mut self, v: Vec2) {
        let (s, c) = self.yaw.sin_cos();
        self.vx = v.x * c + v.y * s;
        self.vy = -v.x * s + v.y * c;
    }
    /// Body slip angle: direction of travel relative to the heading, rad.
    pub fn slip_angle(&self) -> f64 {
        if self.speed() < 0.5 {
            0.0
        } else {
            self.vy.atan2(self.vx)
        }
    }
}

/// Engine torque at `rpm` and full throttle, N m: constant up to the torque cap, then the power
/// curve (a parabola peaking at `peak_power_rpm`), nothing past the redline.
pub fn engine_torque(params: &CarParams, rpm: f64) -> f64 {
    if rpm >= params.redline_rpm {
        return 0.0;
    }
    let rpm = rpm.max(params.idle_rpm);
    let x = rpm / params.peak_power_rpm;
    // Power shape 2x - x^2 (peak 1 at x = 1), a usual fit of a power curve.
    let power = params.peak_power_w * (2.0 * x - x * x).max(0.0);
    let omega = rpm * std::f64::consts::TAU / 60.0;
    (power / omega).min(params.max_torque_nm)
}

/// Lateral force of one axle, Pacejka's magic formula with shape C = 1.3 (so a sliding tire keeps
/// about 90% of its peak) and stiffness set by the surface's peak slip angle.
fn lateral_force(slip: f64, peak: f64, peak_slip_rad: f64) -> f64 {
    const SHAPE: f64 = 1.3;
    // atan(B * alpha_peak) = pi / (2 C).
    let stiffness = (std::f64::consts::FRAC_PI_2 / SHAPE).tan() / peak_slip_rad;
    -peak * (SHAPE * (stiffness * slip).atan()).sin()
}

/// Combined slip: a tire asked for more than its grip (spinning, locking or sliding) delivers its
/// grip in the direction of the combined demand, so wheelspin costs some lateral force, not all.
fn friction_circle(fx: f64, fy: f64, grip: f64) -> (f64, f64) {
    let demand = fx.hypot(fy);
    if demand <= grip || demand == 0.0 {
        (fx, fy)
    } else {
        let k = grip / demand;
        (fx * k, fy * k)
    }
}

/// Axle grip with load sensitivity: the more-loaded tire of the pair gains less than the other
/// loses, so lateral load transfer lowers the axle's grip.
fn axle_grip(mu: f64, load: f64, transfer: f64) -> f64 {
    const SENSITIVITY: f64 = 0.08;
    let per_wheel_nominal = 0.5 * load;
    let wheel = |n: f64| {
        let n = n.max(0.0);
        mu * n * (1.0 - SENSITIVITY * (n / per_wheel_nominal.max(1.0) - 1.0))
    };
    let t = transfer.min(per_wheel_nominal);
    wheel(per_wheel_nominal + t) + wheel(per_wheel_nominal - t)
}

/// Advances the car by `dt` seconds on `ground` under `inputs`.
pub fn step(car: &mut CarState, params: &CarParams, inputs: &Inputs, ground: &Ground, dt: f64) {
    let m = params.mass_kg;
    let (a, b) = (params.cg_to_front, params.cg_to_rear);
    let wheelbase = a + b;
    let grip = grip(ground.surface);

    // Steering: the road wheels follow the wheel at a limited rate.
    let target = inputs.steering * params.max_steer_rad;
    let max_delta = params.steer_rate_rad_s * dt;
    car.steer += (target - car.steer).clamp(-max_delta, max_delta);

    // Normal loads: weight on the slope (cos), then longitudinal transfer from the last
    // acceleration.
    let slope_norm = (1.0 + ground.slope_forward.powi(2) + ground.slope_left.powi(2)).sqrt();
    let weight_normal = m * GRAVITY / slope_norm;
    let transfer_long = m * car.ax * params.cg_height / wheelbase;
    let load_front = (weight_normal * b / wheelbase - transfer_long).max(0.0);
    let load_rear = (weight_normal * a / wheelbase + transfer_long).max(0.0);
    let transfer_lat = m * car.ay.abs() * params.cg_height / params.track_width;
    let grip_front = axle_grip(grip.mu, load_front, transfer_lat * b / wheelbase);
    let grip_rear = axle_grip(grip.mu, load_rear, transfer_lat * a / wheelbase);

    // Gears: shift up near the redline, down when the engine would bog.
    let wheel_omega = car.vx.max(0.0) / params.wheel_radius;
    let rpm_in = |gear: usize| {
        wheel_omega * params.gear_ratios[gear - 1] * params.final_drive * 60.0
            / std::f64::consts::TAU
    };
    if car.gear < params.gear_ratios.len() && rpm_in(car.gear) > 0.97 * params.redline_rpm {
        car.gear += 1;
    } else if car.gear > 1 && rpm_in(car.gear - 1) < 0.75 * params.redline_rpm {
        car.gear -= 1;
    }
    car.engine_rpm = rpm_in(car.gear).max(params.idle_rpm);
    let ratio = params.gear_ratios[car.gear - 1] * params.final_drive;
    let drive_total =
        inputs.gas * engine_torque(params, car.engine_rpm) * ratio * params.drivetrain_efficiency
            / params.wheel_radius;

    // The hand brake disconnects and locks the rear axle: all drive goes to the front.
    let rear_locked = inputs.hand_brake > 0.5;
    let (drive_front, drive_rear) = if rear_locked {
        (drive_total, 0.0)
    } else {
        (
            drive_total * params.front_drive_share,
            drive_total * (1.0 - params.front_drive_share),
        )
    };
    let brake_total = inputs.brake * params.max_brake_g * m * GRAVITY;
    let brake_front = brake_total * params.front_brake_share;
    let brake_rear = brake_total * (1.0 - params.front_brake_share);

    // Velocities of the axle centres in the body frame.
    let (vfx, vfy) = (car.vx, car.vy + a * car.yaw_rate);
    let (vrx, vry) = (car.vx, car.vy - b * car.yaw_rate);
    // Slip angles, with the speed floored so they stay tame when nearly stopped.
    let (sin_d, cos_d) = car.steer.sin_cos();
    // Front in the wheel's frame.
    let vfx_w = vfx * cos_d + vfy * sin_d;
    let vfy_w = -vfx * sin_d + vfy * cos_d;
    let slip_front = vfy_w.atan2(vfx_w.abs().max(2.0));
    let slip_rear = vry.atan2(vrx.abs().max(2.0));

    // Longitudinal demands: drive minus brakes (brakes oppose the wheel's rolling direction).
    let brake_dir = |v: f64| if v.abs() < 0.3 { v / 0.3 } else { v.signum() };
    // ABS: the brakes never ask an axle for more than most of its grip, so the wheels keep
    // rolling and steering while braking (the hand brake is what locks wheels).
    let brake_front = brake_front.min(ABS_SHARE * grip_front);
    let brake_rear = brake_rear.min(ABS_SHARE * grip_rear);
    let fx_front_demand = drive_front - brake_front * brake_dir(vfx_w);
    let fy_front_pure = lateral_force(
        slip_front,
        grip_front,
        grip.peak_slip_rad * params.front_slip_factor,
    );
    let (fx_front, fy_front) = friction_circle(fx_front_demand, fy_front_pure, grip_front);

    let (fx_rear, fy_rear) = if rear_locked {
        // Locked wheels slide: the whole (sliding) friction opposes the contact's velocity.
        let speed = vrx.hypot(vry);
        let sliding = 0.9 * grip_rear / speed.max(0.5);
        (-sliding * vrx, -sliding * vry)
    } else {
        let fx_demand = drive_rear - brake_rear * brake_dir(vrx);
        let fy_pure = lateral_force(slip_rear, grip_rear, grip.peak_slip_rad);
        friction_circle(fx_demand, fy_pure, grip_rear)
    };

    // Front forces into the body frame.
    let front_x = fx_front * cos_d - fy_front * sin_d;
    let front_y = fx_front * sin_d + fy_front * cos_d;

    // Resistances: aero drag, rolling resistance, gravity along the slopes.
    let speed = car.speed();
    let drag = 0.5 * params.air_density * params.drag_area * speed;
    let rolling = grip.rolling_resistance * weight_normal;
    let gravity_x = -m * GRAVITY * ground.slope_forward / slope_norm;
    let gravity_y = -m * GRAVITY * ground.slope_left / slope_norm;

    let mut fx = front_x + fx_rear - drag * car.vx + gravity_x;
    let mut fy = front_y + fy_rear - drag * car.vy + gravity_y;
    let mut torque = a * front_y - b * fy_rear;

    // Rolling resistance and the brakes at a stand-still must not push the car backwards: apply
    // rolling resistance against the motion, at most what stops it.
    let roll_x = rolling * brake_dir(car.vx);
    fx -= roll_x;

    // When nearly stopped with the brakes or hand brake on and little drive, static friction holds
    // the car (on slopes too).
    let holding = (inputs.brake > 0.5 || rear_locked) && drive_total < 1.0 && speed < 0.3;
    if holding {
        let hold = (grip_front + grip_rear) * 0.9;
        if fx.hypot(fy) <= hold {
            car.vx *= 0.5;
            car.vy *= 0.5;
            car.yaw_rate *= 0.5;
            fx = 0.0;
            fy = 0.0;
            torque = 0.0;
        }
    }

    let ax_body = fx / m;
    let ay_body = fy / m;
    car.vx += (ax_body + car.yaw_rate * car.vy) * dt;
    car.vy += (ay_body - car.yaw_rate * car.vx) * dt;
    car.yaw_rate += torque / params.yaw_inertia * dt;
    // Without drive the car does not creep backwards from the rolling resistance alone.
    if drive_total < 1.0 && car.vx.abs() < 0.05 && gravity_x.abs() < rolling {
        car.vx = 0.0;
    }
    car.ax = ax_body;
    car.ay = ay_body;
    let v = car.velocity();
    car.position += v * dt;
    car.yaw += car.yaw_rate * dt;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn engine_torque_is_capped_and_stops_at_the_redline() {
        let p = CarParams::default();
        assert!(engine_torque(&p, 3000.0) <= p.max_torque_nm + 1e-9);
        let power =
            engine_torque(&p, p.peak_power_rpm) * p.peak_power_rpm * std::f64::consts::TAU / 60.0;
        assert!((power - p.peak_power_w).abs() < 1.0, "{power}");
        assert_eq!(engine_torque(&p, p.redline_rpm + 1.0), 0.0);
    }
}

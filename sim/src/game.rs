//! One game instance: a car on a stage, stepped one 1/30 s frame per call in lock-step, with the
//! camera image, telemetry and the end of the run (finish or "crash") reported each frame.

use crate::controls::{ControlError, Controls};
use crate::math::{Vec2, Vec3};
use crate::physics::{self, CarParams, CarState, Ground, Inputs};
use crate::stage::{wrap_angle, RoadPoint, Stage};
use crate::world::{Camera, Lighting, Side, Surface};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

/// The game clock: one step advances the game by 1/30 s.
pub const FRAME_RATE_HZ: f32 = 30.0;
/// Physics substeps per frame.
pub const SUBSTEPS: u32 = 8;
/// Camera height above the ground, m.
pub const CAMERA_HEIGHT_M: f64 = 1.2;
/// Vertical field of view, degrees.
pub const CAMERA_FOV_Y_DEG: f64 = 50.0;
/// Largest image side the game renders, pixels.
pub const MAX_IMAGE_SIDE: u32 = 2048;

/// A run ends as "stuck" after this long without 1 m of progress, s.
pub const STUCK_AFTER_S: f64 = 5.0;
/// A run ends as "wrong way" after driving against the stage for this long, s, or this far, m.
pub const WRONG_WAY_AFTER_S: f64 = 2.0;
pub const WRONG_WAY_DISTANCE_M: f64 = 30.0;
/// A run ends as "off road" this far beyond the road edge, m.
pub const OFF_ROAD_LIMIT_M: f64 = 25.0;

/// Where a run starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResetPosition {
    Start,
    /// A checkpoint drawn uniformly by the game's seeded RNG.
    RandomCheckpoint,
    /// Checkpoint index (0 is the start).
    Checkpoint(usize),
}

/// Why a run ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum EndReason {
    Finished,
    Stuck,
    WrongWay,
    OffRoad,
    TimeLimit,
}

impl EndReason {
    pub const ALL: [EndReason; 5] = [
        EndReason::Finished,
        EndReason::Stuck,
        EndReason::WrongWay,
        EndReason::OffRoad,
        EndReason::TimeLimit,
    ];
    pub fn as_str(self) -> &'static str {
        match self {
            EndReason::Finished => "finished",
            EndReason::Stuck => "stuck",
            EndReason::WrongWay => "wrong_way",
            EndReason::OffRoad => "off_road",
            EndReason::TimeLimit => "time_limit",
        }
    }
}

impl std::fmt::Display for EndReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GameConfig {
    pub image_width: u32,
    pub image_height: u32,
    /// Seeds everything stochastic: light, animations, respawn choice.
    pub seed: u64,
    /// A run ends with [`EndReason::TimeLimit`] after this many frames (0: no limit).
    pub max_frames: u32,
}

impl Default for GameConfig {
    fn default() -> Self {
        Self {
            image_width: 84,
            image_height: 84,
            seed: 0,
            // 20 minutes of game time: longer than any shipped stage takes a slow driver.
            max_frames: 20 * 60 * 30,
        }
    }
}

/// The paper's metadata, plus what the physics knows. Signs and units as proto's Telemetry.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Telemetry {
    pub speed_mps: f32,
    /// Car heading minus road direction, rad, positive = car points left of the road.
    pub heading_error_rad: f32,
    /// Distance from the centre line, m, positive left.
    pub lateral_offset_m: f32,
    pub road_width_m: f32,
    /// Distance along the stage centre line, m.
    pub distance_m: f64,
    pub hits: u32,
    pub hit_this_frame: bool,
    pub surface: Surface,
    pub position: Vec3,
    pub heading_rad: f32,
    pub on_road: bool,
    /// Index of the last checkpoint passed.
    pub checkpoint: u32,
    pub curvature_per_m: f32,
    pub design_speed_kmh: f32,
    /// Velocity direction minus heading, rad.
    pub slip_angle_rad: f32,
    pub gear: u32,
    pub engine_rpm: f32,
    /// Seconds since the reset.
    pub time_s: f32,
}

/// What the game answers to a reset or a step.
#[derive(Clone, Debug)]
pub struct Frame {
    /// Frames since the reset (0 for the reset's answer).
    pub frame: u64,
    /// RGB8, width * height * 3 bytes, top row first. Empty when rendering is switched off.
    pub image: Vec<u8>,
    pub telemetry: Telemetry,
    /// Set when the run has ended; the next call must be a reset.
    pub end: Option<EndReason>,
}

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("step before the first reset")]
    NotReset,
    #[error("step after the run ended ({0}); reset first")]
    RunEnded(EndReason),
    #[error(transparent)]
    InvalidControl(#[from] ControlError),
    #[error("checkpoint {index} is out of range: the stage has {count} checkpoints (0..{count})")]
    CheckpointOutOfRange { index: usize, count: usize },
    #[error(
        "image size {width}x{height} is out of range: each side must be 1 to {MAX_IMAGE_SIDE}"
    )]
    InvalidImageSize { width: u32, height: u32 },
}

/// Something solid the car is touching.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Contact {
    Barrier(usize),
    Object(usize),
}

/// The state of one run, from a reset to its end.
#[derive(Debug)]
struct Run {
    frame: u64,
    point: RoadPoint,
    best_s: f64,
    best_frame: u64,
    wrong_way_frames: u32,
    hits: u32,
    contacts: Vec<Contact>,
    end: Option<EndReason>,
}

pub struct Game {
    stage: Arc<Stage>,
    config: GameConfig,
    rng: ChaCha8Rng,
    params: CarParams,
    car: CarState,
    lighting: Lighting,
    animation_phase_s: f32,
    run: Option<Run>,
    render_enabled: bool,
    renderer: crate::render::Renderer,
}

impl Game {
    pub fn new(stage: Arc<Stage>, config: GameConfig) -> Result<Game, SimError> {
        let (width, height) = (config.image_width, config.image_height);
        if !(1..=MAX_IMAGE_SIDE).contains(&width) || !(1..=MAX_IMAGE_SIDE).contains(&height) {
            return Err(SimError::InvalidImageSize { width, height });
        }
        let params = CarParams::default();
        let start = stage.road()[0];
        Ok(Game {
            car: CarState::at_rest(start.centre.xy(), start.heading, &params),
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            renderer: crate::render::Renderer::new(width, height),
            stage,
            config,
            params,
            lighting: Lighting::default(),
            animation_phase_s: 0.0,
            run: None,
            render_enabled: true,
        })
    }

    pub fn stage(&self) -> &Stage {
        &self.stage
    }
    pub fn config(&self) -> &GameConfig {
        &self.config
    }
    pub fn car(&self) -> &CarState {
        &self.car
    }
    pub fn car_params(&self) -> &CarParams {
        &self.params
    }

    /// Switches the camera image off (frames then carry an empty image) or on: for benchmarks
    /// and tests that only need physics and telemetry.
    pub fn set_rendering(&mut self, enabled: bool) {
        self.render_enabled = enabled;
    }

    /// Starts a new run at 0 km/h and answers its first frame.
    pub fn reset(&mut self, at: ResetPosition) -> Result<Frame, SimError> {
        let checkpoints = self.stage.checkpoints_m();
        let index = match at {
            ResetPosition::Start => 0,
            ResetPosition::Checkpoint(i) if i < checkpoints.len() => i,
            ResetPosition::Checkpoint(index) => {
                return Err(SimError::CheckpointOutOfRange {
                    index,
                    count: checkpoints.len(),
                })
            }
            ResetPosition::RandomCheckpoint => self.rng.random_range(0..checkpoints.len()),
        };
        let s = checkpoints[index];
        let sample = self.stage.sample_at(s);
        self.car = CarState::at_rest(sample.centre.xy(), sample.heading, &self.params);
        self.lighting = Lighting {
            brightness: self.rng.random_range(0.75..1.1),
            sky_tint: [
                self.rng.random_range(-0.05..0.05),
                self.rng.random_range(-0.05..0.05),
                self.rng.random_range(-0.05..0.05),
            ],
            haze: self.rng.random_range(0.05..0.45),
            time_s: 0.0,
        };
        self.animation_phase_s = self.rng.random_range(0.0..600.0);
        let point = self.stage.locate(self.car.position, Some(s));
        self.run = Some(Run {
            frame: 0,
            point,
            best_s: point.s,
            best_frame: 0,
            wrong_way_frames: 0,
            hits: 0,
            contacts: Vec::new(),
            end: None,
        });
        Ok(self.frame(false))
    }

    /// Advances the game by one frame under `controls`.
    pub fn step(&mut self, controls: Controls) -> Result<Frame, SimError> {
        let hit_this_frame = self.advance(controls)?;
        Ok(self.frame(hit_this_frame))
    }

    /// [`step`](Self::step) without the camera image (the frame's image is empty), whatever
    /// [`set_rendering`](Self::set_rendering) says: rendering costs far more than the physics,
    /// so a caller that holds one control for several frames renders only the last, with
    /// [`render_image`](Self::render_image). The game's state is exactly what `step` leaves.
    pub fn step_without_image(&mut self, controls: Controls) -> Result<Frame, SimError> {
        let hit_this_frame = self.advance(controls)?;
        Ok(self.frame_without_image(hit_this_frame))
    }

    /// The camera image of the current frame: the image [`step`](Self::step) or
    /// [`reset`](Self::reset) answered (or would have) for it. Renders even when rendering is
    /// switched off, since the caller asks for it.
    pub fn render_image(&mut self) -> Vec<u8> {
        let telemetry = self.telemetry(false);
        self.render(&telemetry)
    }

    /// Runs one frame's physics and the run's bookkeeping; true when a new hit began.
    fn advance(&mut self, controls: Controls) -> Result<bool, SimError> {
        let controls = controls.validate()?;
        let run = self.run.as_ref().ok_or(SimError::NotReset)?;
        if let Some(end) = run.end {
            return Err(SimError::RunEnded(end));
        }
        let inputs = Inputs {
            steering: controls.steering as f64,
            gas: controls.gas as f64,
            brake: controls.brake as f64,
            hand_brake: controls.hand_brake as f64,
        };
        let dt = 1.0 / (FRAME_RATE_HZ as f64 * SUBSTEPS as f64);
        let mut hit_this_frame = false;
        for _ in 0..SUBSTEPS {
            let point = self.locate();
            let ground = self.ground(&point);
            physics::step(&mut self.car, &self.params, &inputs, &ground, dt);
            hit_this_frame |= self.collide();
        }
        let point = self.locate();
        let Some(run) = self.run.as_mut() else {
            return Err(SimError::NotReset);
        };
        run.point = point;
        run.frame += 1;
        if point.s > run.best_s + 1.0 {
            run.best_s = point.s;
            run.best_frame = run.frame;
        }
        let road_direction = Vec2::from_angle(self.stage.sample_at(point.s).heading);
        let along = self.car.velocity().dot(road_direction);
        if along < -1.0 {
            run.wrong_way_frames += 1;
        } else {
            run.wrong_way_frames = 0;
        }
        let end = self.end_reason();
        if let Some(run) = self.run.as_mut() {
            run.end = end;
        }
        Ok(hit_this_frame)
    }

    fn locate(&self) -> RoadPoint {
        let hint = self.run.as_ref().map(|r| r.point.s);
        self.stage.locate(self.car.position, hint)
    }

    /// Surface and slopes under the car, along the car's own axes.
    fn ground(&self, point: &RoadPoint) -> Ground {
        let sample = self.stage.sample_at(point.s);
        let grade = self.stage.grade_at(point.s);
        let on_road = point.lateral_m.abs() <= sample.half_width;
        // Positive bank lowers the left side; off the road the ground is level across.
        let cross = if on_road { -sample.bank.tan() } else { 0.0 };
        let he = wrap_angle(self.car.yaw - sample.heading);
        let (sin_he, cos_he) = he.sin_cos();
        Ground {
            surface: self.stage.surface_at(point),
            slope_forward: grade * cos_he + cross * sin_he,
            slope_left: -grade * sin_he + cross * cos_he,
        }
    }

    /// Pushes the car out of barriers and objects it overlaps; true when a new hit began.
    fn collide(&mut self) -> bool {
        /// Contacts within this distance still count as the same contact (no double hits when
        /// scraping along a rail).
        const CONTACT_TOLERANCE_M: f64 = 0.15;
        let point = self.locate();
        let sample = self.stage.sample_at(point.s);
        let mut touching: Vec<Contact> = Vec::new();
        let mut new_hit = false;
        let left = Vec2::from_angle(sample.heading).perp();
        let he = wrap_angle(self.car.yaw - sample.heading);
        // The car's half extent across the road.
        let extent =
            self.params.half_width * he.cos().abs() + self.params.half_length * he.sin().abs();

        let stage = Arc::clone(&self.stage);
        let mut pushes: Vec<(Contact, Vec2, f64)> = Vec::new();
        for (i, barrier) in stage.barriers().iter().enumerate() {
            if point.s < barrier.s_start || point.s > barrier.s_end {
                continue;
            }
            let sign = barrier.side.sign();
            let limit = sample.half_width + barrier.offset;
            let penetration = sign * point.lateral_m + extent - limit;
            if penetration > -CONTACT_TOLERANCE_M {
                let outward = match barrier.side {
                    Side::Left => left,
                    Side::Right => -left,
                };
                pushes.push((Contact::Barrier(i), outward, penetration));
            }
        }
        let objects = stage.objects();
        let reach = self.params.half_length + 3.0;
        let first = objects.partition_point(|o| o.s < point.s - reach);
        let (sin_y, cos_y) = self.car.yaw.sin_cos();
        for (i, object) in objects.iter().enumerate().skip(first) {
            if object.s > point.s + reach {
                break;
            }
            // Nearest point of the car's rectangle to the object's centre, in the body frame.
            let d = object.position.xy() - self.car.position;
            let (bx, by) = (d.x * cos_y + d.y * sin_y, -d.x * sin_y + d.y * cos_y);
            let cx = bx.clamp(-self.params.half_length, self.params.half_length);
            let cy = by.clamp(-self.params.half_width, self.params.half_width);
            let gap_body = Vec2::new(bx - cx, by - cy);
            let gap = gap_body.length();
            let penetration = object.radius - gap;
            if penetration > -CONTACT_TOLERANCE_M {
                // Direction from the car towards the object, world frame.
                let toward_body = if gap > 1e-6 {
                    gap_body * (1.0 / gap)
                } else {
                    let n = Vec2::new(bx, by);
                    n * (1.0 / n.length().max(1e-6))
                };
                let toward = Vec2::new(
                    toward_body.x * cos_y - toward_body.y * sin_y,
                    toward_body.x * sin_y + toward_body.y * cos_y,
                );
                pushes.push((Contact::Object(i), toward, penetration));
            }
        }

        let previous = self
            .run
            .as_ref()
            .map(|r| r.contacts.clone())
            .unwrap_or_default();
        for (contact, toward, penetration) in pushes {
            let known = previous.contains(&contact);
            if penetration <= 0.0 {
                // Just clear of it: still the same contact if it was one, not a new one.
                if known {
                    touching.push(contact);
                }
                continue;
            }
            touching.push(contact);
            if !known {
                new_hit = true;
            }
            // Out of the object, then no velocity into it; sliding along it costs speed.
            self.car.position += toward * (-penetration);
            let v = self.car.velocity();
            let into = v.dot(toward);
            if into > 0.0 {
                let normal = toward * into;
                let tangential = v - normal;
                const RESTITUTION: f64 = 0.2;
                const SCRAPE: f64 = 0.9;
                self.car
                    .set_velocity(tangential * SCRAPE - normal * RESTITUTION);
                self.car.yaw_rate *= 0.7;
            }
        }
        if new_hit {
            // A knock costs speed beyond what the contact itself takes.
            let v = self.car.velocity();
            self.car.set_velocity(v * 0.85);
        }
        if let Some(run) = self.run.as_mut() {
            if new_hit {
                run.hits += 1;
            }
            run.contacts = touching;
        }
        new_hit
    }

    fn end_reason(&self) -> Option<EndReason> {
        let run = self.run.as_ref()?;
        let point = &run.point;
        let sample = self.stage.sample_at(point.s);
        let frames_per_s = FRAME_RATE_HZ as f64;
        if point.s >= self.stage.length_m() - 0.5 {
            Some(EndReason::Finished)
        } else if point.lateral_m.abs() > sample.half_width + OFF_ROAD_LIMIT_M {
            Some(EndReason::OffRoad)
        } else if run.wrong_way_frames as f64 >= WRONG_WAY_AFTER_S * frames_per_s
            || point.s < run.best_s - WRONG_WAY_DISTANCE_M
        {
            Some(EndReason::WrongWay)
        } else if (run.frame - run.best_frame) as f64 >= STUCK_AFTER_S * frames_per_s {
            Some(EndReason::Stuck)
        } else if self.config.max_frames > 0 && run.frame >= self.config.max_frames as u64 {
            Some(EndReason::TimeLimit)
        } else {
            None
        }
    }

    /// The camera on the car: its full pose, with body pitch and roll from the accelerations.
    pub fn camera(&self) -> Camera {
        let point = self.run.as_ref().map_or_else(|| self.locate(), |r| r.point);
        let ground = self.ground(&point);
        let height = self.stage.ground_height(&point);
        Camera {
            position: self.car.position.extend(height + CAMERA_HEIGHT_M),
            yaw: self.car.yaw,
            pitch: ground.slope_forward.atan() + 0.004 * self.car.ax,
            roll: ground.slope_left.atan() + 0.006 * self.car.ay,
            fov_y_deg: CAMERA_FOV_Y_DEG,
        }
    }

    fn telemetry(&self, hit_this_frame: bool) -> Telemetry {
        let (point, hits, frame) = match &self.run {
            Some(run) => (run.point, run.hits, run.frame),
            None => (self.locate(), 0, 0),
        };
        let sample = self.stage.sample_at(point.s);
        let surface = self.stage.surface_at(&point);
        let height = self.stage.ground_height(&point);
        Telemetry {
            speed_mps: self.car.speed() as f32,
            heading_error_rad: wrap_angle(self.car.yaw - sample.heading) as f32,
            lateral_offset_m: point.lateral_m as f32,
            road_width_m: (2.0 * sample.half_width) as f32,
            distance_m: point.s,
            hits,
            hit_this_frame,
            surface,
            position: self.car.position.extend(height),
            heading_rad: wrap_angle(self.car.yaw) as f32,
            on_road: surface != Surface::OffRoad,
            checkpoint: self.stage.checkpoint_index(point.s) as u32,
            curvature_per_m: sample.curvature as f32,
            design_speed_kmh: self.stage.design_speed_at(point.s) as f32,
            slip_angle_rad: self.car.slip_angle() as f32,
            gear: self.car.gear as u32,
            engine_rpm: self.car.engine_rpm as f32,
            time_s: frame as f32 / FRAME_RATE_HZ,
        }
    }

    fn frame(&mut self, hit_this_frame: bool) -> Frame {
        let mut frame = self.frame_without_image(hit_this_frame);
        if self.render_enabled {
            frame.image = self.render(&frame.telemetry);
        }
        frame
    }

    fn frame_without_image(&self, hit_this_frame: bool) -> Frame {
        let telemetry = self.telemetry(hit_this_frame);
        let (frame, end) = self
            .run
            .as_ref()
            .map_or((0, None), |run| (run.frame, run.end));
        Frame {
            frame,
            image: Vec::new(),
            telemetry,
            end,
        }
    }

    /// The camera image of the current state; `telemetry` is this frame's.
    fn render(&mut self, telemetry: &Telemetry) -> Vec<u8> {
        let mut image =
            vec![0u8; self.config.image_width as usize * self.config.image_height as usize * 3];
        let camera = self.camera();
        let lighting = Lighting {
            time_s: self.animation_phase_s + telemetry.time_s,
            ..self.lighting
        };
        self.renderer.render(
            &self.stage.scene(),
            &camera,
            &lighting,
            telemetry.distance_m,
            &mut image,
        );
        image
    }
}

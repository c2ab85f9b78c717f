//! The rally game that stands in for WRC6: stages, vehicle physics, a 3D renderer, telemetry
//! and an expert driver, stepped in lock-step at a fixed 30 Hz game clock.

pub mod controls;
pub mod expert;
pub mod game;
pub mod math;
pub mod physics;
pub mod render;
pub mod stage;
pub mod world;

pub use expert::Expert;
pub use game::{
    EndReason, Frame, Game, GameConfig, ResetPosition, SimError, Telemetry, FRAME_RATE_HZ,
};
pub use stage::{RoadPoint, Stage, StageError, TrackPart, TrackSpec, TrackSpecError};

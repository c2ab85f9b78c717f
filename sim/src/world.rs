//! What the renderer draws: the road ribbon sampled along the stage, barriers, side objects, the
//! scenery theme, the camera and the light. Produced by the stage and the game; read by `render`.
//!
//! Conventions: world frame x east, y north, z up, metres. Angles in radians, yaw counter-clockwise
//! from +x. "Left" is the left of a driver going along the stage (+s).

use crate::math::Vec3;

/// Road surface, each with its own grip (see `physics`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Surface {
    Tarmac,
    Gravel,
    Snow,
    Ice,
    /// Off the road: grass, dirt, sand; low grip, high rolling drag.
    OffRoad,
}

/// One sample of the road centre line; stages sample their road every metre.
#[derive(Clone, Copy, Debug)]
pub struct RoadSample {
    /// Distance along the stage, m.
    pub s: f64,
    /// Centre of the road surface.
    pub centre: Vec3,
    /// Direction of travel (yaw of the tangent), rad.
    pub heading: f64,
    /// Superelevation angle, rad; positive raises the right edge (banked into a left turn).
    pub bank: f64,
    /// Half the road width, m.
    pub half_width: f64,
    /// Signed curvature, 1/m, positive turning left.
    pub curvature: f64,
    pub surface: Surface,
}

impl RoadSample {
    /// Unit vector to the left of the direction of travel, in the ground plane.
    pub fn left(&self) -> Vec3 {
        Vec3::new(-self.heading.sin(), self.heading.cos(), 0.0)
    }
    /// A point at signed lateral `offset` (m, positive left) on the banked road plane.
    pub fn lateral_point(&self, offset: f64) -> Vec3 {
        let left = self.left();
        // Positive bank raises the right edge, so the left side goes down.
        self.centre
            + left * (offset * self.bank.cos())
            + Vec3::new(0.0, 0.0, -offset * self.bank.sin())
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    Left,
    Right,
}

impl Side {
    /// +1 for left, -1 for right: multiply a lateral distance by this.
    pub fn sign(self) -> f64 {
        match self {
            Side::Left => 1.0,
            Side::Right => -1.0,
        }
    }
}

/// Continuous side objects that run along the road edge.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BarrierKind {
    GuardRail,
    RockWall,
    SnowBank,
}

/// A barrier along `side` of the road from `s_start` to `s_end`, `offset` metres beyond the edge.
#[derive(Clone, Copy, Debug)]
pub struct Barrier {
    pub kind: BarrierKind,
    pub side: Side,
    pub s_start: f64,
    pub s_end: f64,
    /// Gap between the road edge and the barrier, m.
    pub offset: f64,
    /// Height above the road, m.
    pub height: f64,
}

/// Single side objects, drawn as upright billboards and solid for collisions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectKind {
    Tree,
    Pole,
    Rock,
    Bush,
}

#[derive(Clone, Copy, Debug)]
pub struct SideObject {
    pub kind: ObjectKind,
    /// Where along the stage (the road sample nearest to it).
    pub s: f64,
    /// Base of the object in the world.
    pub position: Vec3,
    /// Collision radius and drawn half-width, m.
    pub radius: f64,
    pub height: f64,
}

/// Scenery theme: ground, sky and far-away colours.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Theme {
    /// Sea and sand.
    Coast,
    /// Rock and grass.
    Mountain,
    /// White.
    Snow,
    /// Held-out look: red earth, dry scrub.
    Desert,
    /// Held-out look: dark green woods.
    Forest,
}

/// Everything static the renderer needs to draw one stage.
#[derive(Clone, Copy)]
pub struct Scene<'a> {
    /// The road, sampled every metre along the stage, ascending s.
    pub road: &'a [RoadSample],
    /// Spacing of `road` samples, m.
    pub sample_spacing: f64,
    pub barriers: &'a [Barrier],
    /// Sorted by s.
    pub objects: &'a [SideObject],
    pub theme: Theme,
}

/// Camera pose: where the eye is and where it looks.
#[derive(Clone, Copy, Debug)]
pub struct Camera {
    pub position: Vec3,
    /// rad, counter-clockwise from +x.
    pub yaw: f64,
    /// rad, positive looks up.
    pub pitch: f64,
    /// rad, positive rolls the view clockwise as the driver sees it (car leaning right).
    pub roll: f64,
    /// Vertical field of view, degrees. Narrow, as the paper's camera.
    pub fov_y_deg: f64,
}

/// Per-run light and small animation state, drawn from the game's seeded RNG at each reset.
#[derive(Clone, Copy, Debug)]
pub struct Lighting {
    /// Multiplies every colour: 0.6 (dusk) to 1.15 (bright noon).
    pub brightness: f32,
    /// Added to the sky colour, RGB in [-0.1, 0.1].
    pub sky_tint: [f32; 3],
    /// 0 (clear) to 1 (thick haze); blends far things into the sky colour.
    pub haze: f32,
    /// Animation clock, seconds (e.g. waves on the sea, swaying trees).
    pub time_s: f32,
}

impl Default for Lighting {
    fn default() -> Self {
        Self {
            brightness: 1.0,
            sky_tint: [0.0; 3],
            haze: 0.2,
            time_s: 0.0,
        }
    }
}

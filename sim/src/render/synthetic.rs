//! A synthetic stage for looking at and measuring the renderer without the stage files: a curving,
//! hilly, banked road with changing surfaces, barriers and side objects. Used by the renderer's
//! benchmark and example (`cargo run -p rally-sim --example render_demo`).

use crate::math::Vec3;
use crate::world::{
    Barrier, BarrierKind, Camera, ObjectKind, RoadSample, Scene, Side, SideObject, Surface, Theme,
};

/// Owns the road, barriers and objects of a synthetic stage; [`SyntheticStage::scene`] borrows
/// them as a [`Scene`].
pub struct SyntheticStage {
    pub road: Vec<RoadSample>,
    pub barriers: Vec<Barrier>,
    pub objects: Vec<SideObject>,
    pub theme: Theme,
}

impl SyntheticStage {
    /// `length_m` metres of road sampled every metre, in the look of `theme`.
    pub fn new(theme: Theme, length_m: usize) -> Self {
        let n = length_m.max(2);
        let surfaces: [Surface; 2] = match theme {
            Theme::Coast => [Surface::Tarmac, Surface::Tarmac],
            Theme::Mountain => [Surface::Tarmac, Surface::Gravel],
            Theme::Snow => [Surface::Snow, Surface::Ice],
            Theme::Desert => [Surface::Gravel, Surface::Tarmac],
            Theme::Forest => [Surface::Gravel, Surface::Gravel],
        };
        let mut road = Vec::with_capacity(n);
        let (mut x, mut y, mut heading) = (0.0f64, 0.0f64, 0.0f64);
        for i in 0..n {
            let s = i as f64;
            // Gentle S-bends with a tight bend every 700 m.
            let mut curvature = 0.012 * (s / 70.0).sin() + 0.006 * (s / 23.0).sin();
            let m = s % 700.0;
            if (450.0..530.0).contains(&m) {
                curvature += 0.035 * ((m - 450.0) / 80.0 * std::f64::consts::PI).sin();
            }
            let z = 9.0 * (s / 110.0).sin() + 2.5 * (s / 41.0).sin();
            let bank = (curvature * 4.0).clamp(-0.1, 0.1);
            road.push(RoadSample {
                s,
                centre: Vec3::new(x, y, z),
                heading,
                bank,
                half_width: 3.5 + 0.5 * (s / 300.0).sin(),
                curvature,
                surface: surfaces[(i / 350) % 2],
            });
            x += heading.cos();
            y += heading.sin();
            heading += curvature;
        }
        let (wall, bank_kind) = match theme {
            Theme::Snow => (BarrierKind::SnowBank, BarrierKind::SnowBank),
            Theme::Coast => (BarrierKind::RockWall, BarrierKind::GuardRail),
            _ => (BarrierKind::RockWall, BarrierKind::GuardRail),
        };
        let mut barriers = Vec::new();
        let mut s0 = 40.0;
        let mut left = true;
        while s0 < n as f64 {
            let kind = if left { wall } else { bank_kind };
            barriers.push(Barrier {
                kind,
                side: if left { Side::Left } else { Side::Right },
                s_start: s0,
                s_end: (s0 + 160.0).min(n as f64 - 1.0),
                offset: if kind == BarrierKind::GuardRail {
                    0.6
                } else {
                    1.5
                },
                height: match kind {
                    BarrierKind::GuardRail => 0.75,
                    BarrierKind::RockWall => 4.0,
                    BarrierKind::SnowBank => 1.2,
                },
            });
            s0 += 230.0;
            left = !left;
        }
        let mut objects = Vec::new();
        let mut s = 10usize;
        let mut k = 0u32;
        while s < n {
            let rs = &road[s];
            for side in [Side::Left, Side::Right] {
                k = k.wrapping_mul(1_103_515_245).wrapping_add(12_345);
                let r = (k >> 16) as f64 / 65536.0;
                let kind = match (theme, (k >> 8) % 10) {
                    (Theme::Desert, 0..=5) => ObjectKind::Bush,
                    (Theme::Desert, _) => ObjectKind::Rock,
                    (_, 0..=5) => ObjectKind::Tree,
                    (_, 6) => ObjectKind::Pole,
                    (_, 7 | 8) => ObjectKind::Bush,
                    _ => ObjectKind::Rock,
                };
                let off = side.sign() * (rs.half_width + 3.0 + 6.0 * r);
                let mut position = rs.lateral_point(0.0) + rs.left() * off;
                position.z -= 0.04 * (off.abs() - rs.half_width);
                let (radius, height) = match kind {
                    ObjectKind::Tree => (0.4, 7.0 + 5.0 * r),
                    ObjectKind::Pole => (0.08, 2.0),
                    ObjectKind::Rock => (0.8 + r, 1.0 + r),
                    ObjectKind::Bush => (0.9, 1.0 + 0.5 * r),
                };
                objects.push(SideObject {
                    kind,
                    s: s as f64,
                    position,
                    radius,
                    height,
                });
            }
            s += if theme == Theme::Forest { 6 } else { 14 };
        }
        Self {
            road,
            barriers,
            objects,
            theme,
        }
    }

    pub fn scene(&self) -> Scene<'_> {
        Scene {
            road: &self.road,
            sample_spacing: 1.0,
            barriers: &self.barriers,
            objects: &self.objects,
            theme: self.theme,
        }
    }

    /// A driver's camera at `s`: `lateral` metres left of the centre, 1.2 m above the road,
    /// turned `slip` radians from the road direction.
    pub fn camera(&self, s: f64, lateral: f64, slip: f64, fov_y_deg: f64) -> Camera {
        let i = (s.max(0.0) as usize).min(self.road.len() - 1);
        let rs = &self.road[i];
        let mut position = rs.lateral_point(lateral);
        position.z += 1.2;
        let ahead = &self.road[(i + 5).min(self.road.len() - 1)];
        let pitch = if i + 5 < self.road.len() {
            ((ahead.centre.z - rs.centre.z) / 5.0).atan()
        } else {
            0.0
        };
        Camera {
            position,
            yaw: rs.heading + slip,
            pitch: pitch - 0.02,
            // Positive bank raises the right edge: the car leans left.
            roll: -rs.bank,
            fov_y_deg,
        }
    }
}

//! The far scenery on the horizon: mountain peaks, headlands, mesas or a wooded ridge, as flat
//! polygons on a ring far around the eye. They turn with the camera but never come closer, like
//! things at the horizon do.

use super::palette::{hash, Palette, Skyline};
use crate::math::Vec3;

/// A polygon of the skyline: vertices as (azimuth, elevation) in radians, and which colour
/// (0: far and hazier, 1: near, 2: caps).
#[derive(Clone, Copy, Debug)]
pub(crate) struct SkyPoly {
    pub pts: [(f32, f32); 4],
    pub n: usize,
    pub colour: usize,
}

/// A skyline polygon placed around the eye: offsets from the eye in the world, m.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Placed {
    pub pts: [Vec3; 4],
    pub n: usize,
    pub colour: usize,
}

/// Places `shapes` on a ring of radius `radius`: the far range at the full radius, the near
/// one a little nearer and caps just in front of their peaks, so the depth test sorts them.
pub(crate) fn place(shapes: &[SkyPoly], radius: f64) -> Vec<Placed> {
    shapes
        .iter()
        .map(|s| {
            let d = radius
                * match s.colour {
                    0 => 1.0,
                    1 => 0.85,
                    _ => 0.84,
                };
            let mut pts = [Vec3::default(); 4];
            for (p, &(az, el)) in pts.iter_mut().zip(&s.pts[..s.n]) {
                let (sa, ca) = (az as f64).sin_cos();
                *p = Vec3::new(d * ca, d * sa, d * (el as f64).tan());
            }
            Placed {
                pts,
                n: s.n,
                colour: s.colour,
            }
        })
        .collect()
}

/// Below the horizon, so shapes meet the far ground without a gap.
const BASE: f32 = -0.012;

/// A pseudo-random number in [0, 1) from a seed.
fn rnd(seed: u32) -> f32 {
    (hash(seed) >> 8) as f32 / (1u32 << 24) as f32
}

/// The skyline polygons of a theme, drawn in order (far first: the depth test keeps near ones
/// in front since they are placed a little nearer).
pub(crate) fn shapes(p: &Palette) -> Vec<SkyPoly> {
    let tau = std::f32::consts::TAU;
    let h = p.skyline_height;
    let mut out = Vec::new();
    let mut tri = |az: f32, half: f32, height: f32, colour: usize, cap: Option<f32>| {
        out.push(SkyPoly {
            pts: [
                (az - half, BASE),
                (az + half, BASE),
                (az, height),
                (0.0, 0.0),
            ],
            n: 3,
            colour,
        });
        if let Some(c) = cap {
            if height > c {
                // The part above the snow line: a similar triangle at the same apex.
                let k = (height - c) / (height - BASE);
                out.push(SkyPoly {
                    pts: [
                        (az - half * k, c),
                        (az + half * k, c),
                        (az, height),
                        (0.0, 0.0),
                    ],
                    n: 3,
                    colour: 2,
                });
            }
        }
    };
    match p.skyline {
        Skyline::Peaks => {
            // A far range and a nearer one, each peak a triangle with a snow cap.
            for i in 0..22u32 {
                let far = i % 2 == 0;
                let az = tau * (i as f32 + 0.7 * rnd(i * 7 + 1)) / 22.0;
                let height = h * if far {
                    0.55 + 0.45 * rnd(i * 7 + 2)
                } else {
                    0.3 + 0.4 * rnd(i * 7 + 3)
                };
                let half = height * (1.6 + 1.6 * rnd(i * 7 + 4));
                tri(az, half, height, far as usize ^ 1, Some(p.snowline));
            }
        }
        Skyline::Headlands => {
            // Low rounded hills on one half of the horizon; open sea on the other.
            for i in 0..7u32 {
                let az = 0.35 + 2.4 * i as f32 / 6.0 + 0.2 * rnd(i + 11);
                let height = h * (0.5 + 0.5 * rnd(i + 21));
                let half = 0.12 + 0.1 * rnd(i + 31);
                out.push(SkyPoly {
                    pts: [
                        (az - half, BASE),
                        (az + half, BASE),
                        (az + 0.35 * half, height),
                        (az - 0.45 * half, height * 0.9),
                    ],
                    n: 4,
                    colour: (i % 2) as usize,
                });
            }
        }
        Skyline::Mesas => {
            for i in 0..12u32 {
                let az = tau * (i as f32 + 0.8 * rnd(i + 41)) / 12.0;
                let height = h * (0.35 + 0.65 * rnd(i + 51));
                let top = 0.04 + 0.12 * rnd(i + 61);
                let slope = height * 1.2;
                out.push(SkyPoly {
                    pts: [
                        (az - top - slope, BASE),
                        (az + top + slope, BASE),
                        (az + top, height),
                        (az - top, height),
                    ],
                    n: 4,
                    colour: (i % 2) as usize,
                });
            }
        }
        Skyline::Woods => {
            // Rolling ridges, each with a ragged tree line on top.
            for i in 0..10u32 {
                let az = tau * (i as f32 + 0.5 * rnd(i + 71)) / 10.0;
                let height = h * (0.45 + 0.35 * rnd(i + 81));
                let half = 0.45 + 0.2 * rnd(i + 91);
                out.push(SkyPoly {
                    pts: [
                        (az - half, BASE),
                        (az + half, BASE),
                        (az + 0.4 * half, height),
                        (az - 0.4 * half, height),
                    ],
                    n: 4,
                    colour: (i % 2) as usize,
                });
                for j in 0..5u32 {
                    let t = az - 0.4 * half + 0.8 * half * (j as f32 + 0.5) / 5.0;
                    let tip = height + h * (0.12 + 0.15 * rnd(i * 5 + j + 101));
                    out.push(SkyPoly {
                        pts: [
                            (t - 0.05, height - 0.002),
                            (t + 0.05, height - 0.002),
                            (t, tip),
                            (0.0, 0.0),
                        ],
                        n: 3,
                        colour: (i % 2) as usize,
                    });
                }
            }
        }
    }
    out
}

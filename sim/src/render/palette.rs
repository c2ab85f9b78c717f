//! Per-theme colours and far scenery (linear-ish RGB in [0, 1], before light and haze).

use crate::world::{Surface, Theme};

pub(crate) type Rgb = [f32; 3];

/// What the far ring of hills looks like.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Skyline {
    /// Jagged peaks with snow caps.
    Peaks,
    /// Low headlands on one half of the horizon, open sea on the other.
    Headlands,
    /// Flat-topped mesas.
    Mesas,
    /// Rolling wooded hills with a ragged tree line.
    Woods,
}

#[derive(Clone, Copy, Debug)]
pub(crate) struct Palette {
    pub sky_zenith: Rgb,
    pub sky_horizon: Rgb,
    /// Ground near the road (two alternating patches) and the verge next to the road edge.
    pub ground: Rgb,
    pub ground_alt: Rgb,
    pub shoulder: Rgb,
    /// Far away below the horizon: the ground plane, or the sea.
    pub far: Rgb,
    /// The far plane is water (shimmers with time).
    pub sea: bool,
    pub skyline: Skyline,
    /// Elevation of the highest far hills, rad.
    pub skyline_height: f32,
    /// Far hills: the farther range, the nearer one, and snow caps.
    pub hills: Rgb,
    pub hills_near: Rgb,
    pub hill_caps: Rgb,
    /// Elevation above which far peaks are capped, rad.
    pub snowline: f32,
    /// Trees: conifers (triangles) or broadleaf (round crowns).
    pub conifer: bool,
    pub canopy: Rgb,
    pub trunk: Rgb,
    pub bush: Rgb,
    pub rock: Rgb,
    pub rock_wall: Rgb,
}

pub(crate) fn palette(theme: Theme) -> Palette {
    match theme {
        Theme::Coast => Palette {
            sky_zenith: [0.22, 0.48, 0.90],
            sky_horizon: [0.70, 0.84, 0.97],
            ground: [0.86, 0.78, 0.56],
            ground_alt: [0.80, 0.72, 0.50],
            shoulder: [0.74, 0.68, 0.52],
            far: [0.08, 0.36, 0.62],
            sea: true,
            skyline: Skyline::Headlands,
            skyline_height: 0.035,
            hills: [0.42, 0.52, 0.36],
            hills_near: [0.34, 0.44, 0.28],
            hill_caps: [0.42, 0.52, 0.36],
            snowline: 1.0,
            conifer: false,
            canopy: [0.25, 0.50, 0.22],
            trunk: [0.42, 0.30, 0.18],
            bush: [0.45, 0.58, 0.30],
            rock: [0.62, 0.58, 0.52],
            rock_wall: [0.66, 0.60, 0.50],
        },
        Theme::Mountain => Palette {
            sky_zenith: [0.28, 0.48, 0.85],
            sky_horizon: [0.74, 0.84, 0.95],
            ground: [0.30, 0.50, 0.20],
            ground_alt: [0.37, 0.55, 0.24],
            shoulder: [0.52, 0.49, 0.44],
            far: [0.34, 0.48, 0.28],
            sea: false,
            skyline: Skyline::Peaks,
            skyline_height: 0.12,
            hills: [0.46, 0.47, 0.52],
            hills_near: [0.36, 0.38, 0.42],
            hill_caps: [0.95, 0.96, 0.98],
            snowline: 0.075,
            conifer: true,
            canopy: [0.13, 0.35, 0.15],
            trunk: [0.35, 0.25, 0.15],
            bush: [0.28, 0.45, 0.18],
            rock: [0.50, 0.49, 0.47],
            rock_wall: [0.48, 0.45, 0.41],
        },
        Theme::Snow => Palette {
            sky_zenith: [0.50, 0.62, 0.82],
            sky_horizon: [0.86, 0.89, 0.95],
            ground: [0.95, 0.96, 0.99],
            ground_alt: [0.89, 0.91, 0.96],
            shoulder: [0.86, 0.88, 0.93],
            far: [0.90, 0.92, 0.97],
            sea: false,
            skyline: Skyline::Peaks,
            skyline_height: 0.10,
            hills: [0.62, 0.66, 0.76],
            hills_near: [0.50, 0.55, 0.66],
            hill_caps: [0.97, 0.98, 1.0],
            snowline: 0.04,
            conifer: true,
            canopy: [0.10, 0.26, 0.16],
            trunk: [0.30, 0.22, 0.15],
            bush: [0.30, 0.38, 0.30],
            rock: [0.42, 0.42, 0.45],
            rock_wall: [0.45, 0.45, 0.48],
        },
        Theme::Desert => Palette {
            sky_zenith: [0.36, 0.56, 0.86],
            sky_horizon: [0.93, 0.86, 0.72],
            ground: [0.74, 0.42, 0.22],
            ground_alt: [0.66, 0.44, 0.26],
            shoulder: [0.80, 0.58, 0.38],
            far: [0.76, 0.50, 0.30],
            sea: false,
            skyline: Skyline::Mesas,
            skyline_height: 0.05,
            hills: [0.62, 0.32, 0.18],
            hills_near: [0.52, 0.26, 0.14],
            hill_caps: [0.62, 0.32, 0.18],
            snowline: 1.0,
            conifer: false,
            canopy: [0.42, 0.45, 0.22],
            trunk: [0.40, 0.30, 0.20],
            bush: [0.55, 0.52, 0.28],
            rock: [0.60, 0.34, 0.20],
            rock_wall: [0.66, 0.38, 0.22],
        },
        Theme::Forest => Palette {
            sky_zenith: [0.34, 0.48, 0.68],
            sky_horizon: [0.70, 0.77, 0.80],
            ground: [0.14, 0.30, 0.12],
            ground_alt: [0.19, 0.34, 0.14],
            shoulder: [0.36, 0.30, 0.22],
            far: [0.14, 0.26, 0.12],
            sea: false,
            skyline: Skyline::Woods,
            skyline_height: 0.06,
            hills: [0.09, 0.20, 0.10],
            hills_near: [0.06, 0.15, 0.07],
            hill_caps: [0.09, 0.20, 0.10],
            snowline: 1.0,
            conifer: true,
            canopy: [0.06, 0.22, 0.08],
            trunk: [0.28, 0.20, 0.12],
            bush: [0.16, 0.34, 0.12],
            rock: [0.40, 0.40, 0.38],
            rock_wall: [0.38, 0.36, 0.33],
        },
    }
}

/// Colour of the road surface.
pub(crate) fn surface_colour(surface: Surface, p: &Palette) -> Rgb {
    match surface {
        Surface::Tarmac => [0.30, 0.30, 0.32],
        Surface::Gravel => [0.56, 0.46, 0.34],
        Surface::Snow => [0.70, 0.75, 0.86],
        Surface::Ice => [0.56, 0.69, 0.86],
        Surface::OffRoad => p.shoulder,
    }
}

pub(crate) const LINE: Rgb = [0.93, 0.93, 0.90];

/// Integer hash (lowbias32), for deterministic patchwork and per-object phases.
pub(crate) fn hash(mut x: u32) -> u32 {
    x ^= x >> 16;
    x = x.wrapping_mul(0x7feb_352d);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846c_a68b);
    x ^= x >> 16;
    x
}

//! Rally stages: loaded from TOML files (docs/stages.md), validated, sampled every metre into
//! the road the physics drives on and the renderer draws.

mod build;
mod file;
pub mod generate;
mod set;

pub use set::{TrackPart, TrackSpec, TrackSpecError, DEFAULT_GENERATED_POOL};

use crate::math::{Vec2, Vec3};
use crate::world::{Barrier, RoadSample, Scene, SideObject, Surface, Theme};
use std::path::Path;

/// Spacing of road samples, m.
pub const SAMPLE_SPACING_M: f64 = 1.0;
/// Distance between checkpoints, m.
pub const CHECKPOINT_SPACING_M: f64 = 100.0;

/// A stage that cannot be loaded: names the file, the field and what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    #[error(
        "no stage {name:?}: not a built-in stage (one of {builtins}), not generated:SEED and not a readable file: {source}"
    )]
    NotFound {
        name: String,
        builtins: String,
        source: std::io::Error,
    },
    /// Not valid TOML, or a field of the wrong type, missing or unknown.
    #[error("{file}: {message}")]
    Parse { file: String, message: String },
    /// Well-formed, but a value (or the geometry it makes) is not acceptable.
    #[error("{file}: {field}: {problem}")]
    Invalid {
        file: String,
        field: String,
        problem: String,
    },
    /// A name starting with `generated:` that does not name a generated stage.
    #[error(
        "bad generated stage name {name:?}: {problem}; write generated:SEED or generated:SEED:THEME"
    )]
    BadName { name: String, problem: String },
}

/// The built-in stages, shipped in sim/stages/.
const BUILT_IN: [(&str, &str); 5] = [
    ("coast", include_str!("../../stages/coast.toml")),
    ("mountain", include_str!("../../stages/mountain.toml")),
    ("snow", include_str!("../../stages/snow.toml")),
    ("desert", include_str!("../../stages/desert.toml")),
    ("forest", include_str!("../../stages/forest.toml")),
];

/// A loaded, validated stage.
#[derive(Debug)]
pub struct Stage {
    pub(crate) name: String,
    pub(crate) description: String,
    pub(crate) theme: Theme,
    pub(crate) road: Vec<RoadSample>,
    /// Grade (rise over run) at each sample.
    pub(crate) grade: Vec<f64>,
    /// AASHTO design speed at each sample, km/h.
    pub(crate) design_speed_kmh: Vec<f64>,
    pub(crate) barriers: Vec<Barrier>,
    pub(crate) objects: Vec<SideObject>,
    pub(crate) checkpoints: Vec<f64>,
}

/// Where a position is relative to the road.
#[derive(Clone, Copy, Debug)]
pub struct RoadPoint {
    /// Index of the nearest road sample.
    pub index: usize,
    /// Distance along the stage of the position's projection on the centre line, m.
    pub s: f64,
    /// Signed distance from the centre line in the ground plane, m, positive left.
    pub lateral_m: f64,
}

impl Stage {
    /// The training stages (the paper's three).
    pub const TRAINING: [&'static str; 3] = ["coast", "mountain", "snow"];
    /// Stages never used by training defaults, for generalization: other layouts and looks.
    pub const HELD_OUT: [&'static str; 2] = ["desert", "forest"];

    /// Loads a built-in stage by name, a generated one (`generated:SEED`, `generated:SEED:THEME`;
    /// see [`generate`]), or a stage file by path.
    pub fn load(name_or_path: &str) -> Result<Stage, StageError> {
        if let Some((name, text)) = BUILT_IN.iter().find(|(name, _)| *name == name_or_path) {
            return Self::from_toml_str(text, &format!("built-in stage {name}"));
        }
        if generate::is_generated(name_or_path) {
            let name = generate::GeneratedName::parse(name_or_path)?;
            return generate::generate(name.seed, name.theme);
        }
        let path = Path::new(name_or_path);
        match std::fs::read_to_string(path) {
            Ok(text) => Self::from_toml_str(&text, &path.display().to_string()),
            Err(source) => Err(StageError::NotFound {
                name: name_or_path.to_string(),
                builtins: Self::built_in_names().join(", "),
                source,
            }),
        }
    }

    /// Every built-in stage name, training ones first.
    pub fn built_in_names() -> Vec<&'static str> {
        BUILT_IN.iter().map(|(name, _)| *name).collect()
    }

    /// Parses and validates a stage from TOML text; `file` names it in errors.
    pub fn from_toml_str(text: &str, file: &str) -> Result<Stage, StageError> {
        let parsed: file::StageFile = toml::from_str(text).map_err(|err| StageError::Parse {
            file: file.to_string(),
            message: err.to_string().trim_end().to_string(),
        })?;
        build::build(parsed, file)
    }

    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn description(&self) -> &str {
        &self.description
    }
    pub fn theme(&self) -> Theme {
        self.theme
    }
    /// Length of the centre line from start to finish, m.
    pub fn length_m(&self) -> f64 {
        self.road.last().map_or(0.0, |last| last.s)
    }
    /// Distance along the stage of each checkpoint, ascending; index 0 is the start.
    pub fn checkpoints_m(&self) -> &[f64] {
        &self.checkpoints
    }
    /// Road samples, every [`SAMPLE_SPACING_M`], ascending s.
    pub fn road(&self) -> &[RoadSample] {
        &self.road
    }
    pub fn barriers(&self) -> &[Barrier] {
        &self.barriers
    }
    /// Side objects sorted by s.
    pub fn objects(&self) -> &[SideObject] {
        &self.objects
    }
    /// Everything the renderer draws.
    pub fn scene(&self) -> Scene<'_> {
        Scene {
            road: &self.road,
            sample_spacing: SAMPLE_SPACING_M,
            barriers: &self.barriers,
            objects: &self.objects,
            theme: self.theme,
        }
    }

    /// Index of the sample nearest to distance `s` along the stage.
    pub fn index_at(&self, s: f64) -> usize {
        let i = (s / SAMPLE_SPACING_M).round();
        (i.max(0.0) as usize).min(self.road.len() - 1)
    }

    /// The road at distance `s`, linearly interpolated between samples (s is clamped).
    pub fn sample_at(&self, s: f64) -> RoadSample {
        let last = self.road.len() - 1;
        let x = (s / SAMPLE_SPACING_M).clamp(0.0, last as f64);
        let i = (x.floor() as usize).min(last.saturating_sub(1));
        let t = x - i as f64;
        let (a, b) = (&self.road[i], &self.road[(i + 1).min(last)]);
        let lerp = |p: f64, q: f64| p + (q - p) * t;
        RoadSample {
            s: lerp(a.s, b.s),
            centre: a.centre + (b.centre - a.centre) * t,
            heading: a.heading + wrap_angle(b.heading - a.heading) * t,
            bank: lerp(a.bank, b.bank),
            half_width: lerp(a.half_width, b.half_width),
            curvature: lerp(a.curvature, b.curvature),
            surface: if t < 0.5 { a.surface } else { b.surface },
        }
    }

    /// Grade (rise over run, along the road) at distance `s`.
    pub fn grade_at(&self, s: f64) -> f64 {
        self.grade[self.index_at(s)]
    }

    /// AASHTO design speed at distance `s`, km/h: sqrt(127 R (e + f)), see [`design_speed_kmh`].
    pub fn design_speed_at(&self, s: f64) -> f64 {
        self.design_speed_kmh[self.index_at(s)]
    }

    /// Finds where `position` is relative to the road. With `hint_s` (where the position was a
    /// moment ago) the search stays on that part of the road, so the two legs of a hairpin are
    /// never confused; without it every sample is searched.
    pub fn locate(&self, position: Vec2, hint_s: Option<f64>) -> RoadPoint {
        let distance2 = |i: usize| {
            let c = self.road[i].centre;
            let (dx, dy) = (position.x - c.x, position.y - c.y);
            dx * dx + dy * dy
        };
        let last = self.road.len() - 1;
        let index = match hint_s {
            Some(hint) => {
                // Walk downhill in distance from the hint: the nearest sample of this stretch.
                let mut i = self.index_at(hint);
                let mut d = distance2(i);
                loop {
                    let down = (i > 0).then(|| (i - 1, distance2(i - 1)));
                    let up = (i < last).then(|| (i + 1, distance2(i + 1)));
                    let better = [down, up]
                        .into_iter()
                        .flatten()
                        .filter(|&(_, dj)| dj < d)
                        .min_by(|a, b| a.1.total_cmp(&b.1));
                    match better {
                        Some((j, dj)) => {
                            i = j;
                            d = dj;
                        }
                        None => break i,
                    }
                }
            }
            None => (0..=last)
                .min_by(|&a, &b| distance2(a).total_cmp(&distance2(b)))
                .unwrap_or(0),
        };
        let sample = &self.road[index];
        let d = position - sample.centre.xy();
        let tangent = Vec2::from_angle(sample.heading);
        let s = (sample.s + d.dot(tangent)).clamp(0.0, self.length_m());
        RoadPoint {
            index,
            s,
            lateral_m: d.dot(tangent.perp()),
        }
    }

    /// Height of the ground under `position`: the banked road plane across the road, level beyond
    /// its edges.
    pub fn ground_height(&self, point: &RoadPoint) -> f64 {
        let sample = self.sample_at(point.s);
        let lateral = point.lateral_m.clamp(-sample.half_width, sample.half_width);
        sample.centre.z - lateral * sample.bank.sin()
    }

    /// The surface under a point: the road's within its width, off-road beyond.
    pub fn surface_at(&self, point: &RoadPoint) -> Surface {
        let sample = &self.road[point.index];
        if point.lateral_m.abs() <= sample.half_width {
            sample.surface
        } else {
            Surface::OffRoad
        }
    }

    /// Index of the last checkpoint at or before `s`.
    pub fn checkpoint_index(&self, s: f64) -> usize {
        self.checkpoints
            .partition_point(|&c| c <= s)
            .saturating_sub(1)
    }

    /// World position of the centre line at `s`.
    pub fn centre_at(&self, s: f64) -> Vec3 {
        self.sample_at(s).centre
    }
}

/// Side-friction factor f of AASHTO's design speed formula for a surface: 0.15 on dry tarmac (the
/// usual 0.10-0.17), scaled down with the surface's grip on loose or frozen roads.
pub fn side_friction(surface: Surface) -> f64 {
    match surface {
        Surface::Tarmac => 0.15,
        Surface::Gravel => 0.11,
        Surface::Snow => 0.07,
        Surface::Ice => 0.03,
        Surface::OffRoad => 0.05,
    }
}

/// Design speeds are capped here on straights and gentle curves, km/h.
pub const MAX_DESIGN_SPEED_KMH: f64 = 130.0;

/// AASHTO design speed, km/h: V = sqrt(127 R (e + f)), R the radius in m, e the superelevation
/// (into the turn, fraction) and f the side-friction factor; capped at [`MAX_DESIGN_SPEED_KMH`].
pub fn design_speed_kmh(curvature: f64, superelevation: f64, side_friction: f64) -> f64 {
    if curvature.abs() < 1e-9 {
        return MAX_DESIGN_SPEED_KMH;
    }
    let radius = 1.0 / curvature.abs();
    let v = (127.0 * radius * (superelevation + side_friction).max(0.01)).sqrt();
    v.min(MAX_DESIGN_SPEED_KMH)
}

/// Wraps an angle into (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut a = a % two_pi;
    if a > std::f64::consts::PI {
        a -= two_pi;
    } else if a <= -std::f64::consts::PI {
        a += two_pi;
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn design_speed_follows_aashto() {
        // R = 100 m, e = 0.06, f = 0.15: sqrt(127 * 100 * 0.21) = 51.6 km/h.
        let v = design_speed_kmh(0.01, 0.06, 0.15);
        assert!((v - 51.64).abs() < 0.1, "{v}");
        assert_eq!(design_speed_kmh(0.0, 0.0, 0.15), MAX_DESIGN_SPEED_KMH);
    }

    #[test]
    fn wrap_angle_stays_in_range() {
        for a in [-10.0, -3.2, 0.0, 3.2, 10.0] {
            let w = wrap_angle(a);
            assert!(w > -std::f64::consts::PI && w <= std::f64::consts::PI);
            assert!(((a - w) / std::f64::consts::TAU).fract().abs() < 1e-9);
        }
    }
}

//! The stage file format (TOML) as serde types; docs/stages.md describes it for users.

use crate::world::{BarrierKind, ObjectKind, Surface, Theme};
use serde::Deserialize;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageFile {
    pub name: String,
    pub theme: Theme,
    #[serde(default)]
    pub description: String,
    #[serde(default)]
    pub start: StartFile,
    #[serde(default)]
    pub defaults: DefaultsFile,
    #[serde(rename = "section", default)]
    pub sections: Vec<SectionFile>,
}

/// Where the road begins.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartFile {
    #[serde(default)]
    pub x: f64,
    #[serde(default)]
    pub y: f64,
    #[serde(default)]
    pub z: f64,
    /// Direction of travel at the start, degrees counter-clockwise from east.
    #[serde(default)]
    pub heading_deg: f64,
}

impl Default for StartFile {
    fn default() -> Self {
        Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            heading_deg: 90.0,
        }
    }
}

/// Values a section takes when it does not say otherwise.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DefaultsFile {
    /// Road width, m.
    #[serde(default = "default_width")]
    pub width: f64,
    #[serde(default = "default_surface")]
    pub surface: Surface,
    /// Superelevation of arcs, percent, banked into the turn.
    #[serde(default = "default_bank")]
    pub bank: f64,
    #[serde(default)]
    pub left: Option<SideFile>,
    #[serde(default)]
    pub right: Option<SideFile>,
}

fn default_width() -> f64 {
    7.0
}
fn default_surface() -> Surface {
    Surface::Tarmac
}
fn default_bank() -> f64 {
    4.0
}

impl Default for DefaultsFile {
    fn default() -> Self {
        Self {
            width: default_width(),
            surface: default_surface(),
            bank: default_bank(),
            left: None,
            right: None,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SectionKind {
    /// Zero curvature.
    Straight,
    /// Constant curvature 1/radius.
    Arc,
    /// Curvature ramps linearly (a clothoid) from the previous section's end curvature to the
    /// next section's start curvature.
    Transition,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Turn {
    Left,
    Right,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SectionFile {
    pub kind: SectionKind,
    /// Length along the centre line, m. An arc may give `angle_deg` instead.
    pub length: Option<f64>,
    /// Arc radius, m.
    pub radius: Option<f64>,
    /// Arc direction.
    pub turn: Option<Turn>,
    /// How far an arc turns, degrees (instead of `length`).
    pub angle_deg: Option<f64>,
    /// Grade at the end of the section, percent (positive climbs); it changes linearly from the
    /// previous section's end grade. Omitted: the previous grade carries on.
    pub grade: Option<f64>,
    /// A crest (positive, m) or dip (negative) added smoothly over the section.
    pub hump: Option<f64>,
    /// Superelevation, percent, into the turn (arcs; transitions ramp it).
    pub bank: Option<f64>,
    /// Road width, m.
    pub width: Option<f64>,
    pub surface: Option<Surface>,
    pub left: Option<SideFile>,
    pub right: Option<SideFile>,
}

/// What stands along one side of the road in a section.
#[derive(Clone, Copy, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SideFile {
    /// A continuous barrier along the edge.
    pub barrier: Option<BarrierKind>,
    /// Gap between the road edge and the barrier, m.
    pub barrier_offset: Option<f64>,
    /// Single objects placed every `spacing` metres (with some seeded jitter).
    pub objects: Option<ObjectKind>,
    /// m between objects.
    pub spacing: Option<f64>,
    /// Gap between the road edge and the objects, m.
    pub offset: Option<f64>,
}

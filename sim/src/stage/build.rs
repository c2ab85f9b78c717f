//! Turns a parsed stage file into road samples, barriers and objects, validating as it goes.

use super::file::{SectionKind, SideFile, StageFile, Turn};
use super::{
    design_speed_kmh, side_friction, Stage, StageError, CHECKPOINT_SPACING_M, SAMPLE_SPACING_M,
};
use crate::math::{Vec2, Vec3};
use crate::world::{Barrier, BarrierKind, ObjectKind, RoadSample, Side, SideObject, Surface};
use std::collections::HashMap;

/// Limits a stage must respect.
pub const MIN_WIDTH_M: f64 = 3.0;
pub const MAX_WIDTH_M: f64 = 20.0;
pub const MAX_GRADE_PERCENT: f64 = 25.0;
pub const MAX_BANK_PERCENT: f64 = 15.0;
pub const MIN_RADIUS_M: f64 = 8.0;
pub const MIN_STAGE_LENGTH_M: f64 = 200.0;
/// A curvature step between sections larger than this needs a transition, 1/m (R = 20 m).
pub const MAX_CURVATURE_STEP: f64 = 0.05;
/// Road parts this far apart along the stage must not come closer than their half widths plus
/// [`CLEARANCE_M`]: the road does not cross or touch itself.
const SELF_CHECK_MIN_SEPARATION_S: f64 = 40.0;
const CLEARANCE_M: f64 = 2.0;
/// Width and bank are smoothed over this many metres either side of a section boundary.
const SMOOTHING_HALF_WINDOW_M: f64 = 15.0;

/// A section resolved to numbers.
struct Resolved {
    s_start: f64,
    length: f64,
    k_start: f64,
    k_end: f64,
    grade_start: f64,
    grade_end: f64,
    hump: f64,
    /// Superelevation into the turn, fraction, at full curvature.
    bank: f64,
    width: f64,
    surface: Surface,
    left: Option<SideFile>,
    right: Option<SideFile>,
}

fn invalid(file: &str, field: impl Into<String>, problem: impl Into<String>) -> StageError {
    StageError::Invalid {
        file: file.to_string(),
        field: field.into(),
        problem: problem.into(),
    }
}

fn check_range(
    file: &str,
    field: String,
    value: f64,
    min: f64,
    max: f64,
    unit: &str,
) -> Result<f64, StageError> {
    if value.is_finite() && (min..=max).contains(&value) {
        Ok(value)
    } else {
        Err(invalid(
            file,
            field,
            format!("{value} {unit} is out of range [{min}, {max}] {unit}"),
        ))
    }
}

pub fn build(parsed: StageFile, file: &str) -> Result<Stage, StageError> {
    if parsed.name.trim().is_empty() {
        return Err(invalid(file, "name", "must not be empty"));
    }
    if parsed.sections.is_empty() {
        return Err(invalid(
            file,
            "section",
            "a stage needs at least one [[section]]",
        ));
    }
    let defaults = &parsed.defaults;
    check_range(
        file,
        "defaults.width".into(),
        defaults.width,
        MIN_WIDTH_M,
        MAX_WIDTH_M,
        "m",
    )?;
    check_range(
        file,
        "defaults.bank".into(),
        defaults.bank,
        0.0,
        MAX_BANK_PERCENT,
        "%",
    )?;
    for (name, side) in [
        ("defaults.left", &defaults.left),
        ("defaults.right", &defaults.right),
    ] {
        if let Some(side) = side {
            check_side(file, name, side)?;
        }
    }
    for (name, v) in [
        ("start.x", parsed.start.x),
        ("start.y", parsed.start.y),
        ("start.z", parsed.start.z),
        ("start.heading_deg", parsed.start.heading_deg),
    ] {
        if !v.is_finite() {
            return Err(invalid(file, name, "must be a finite number"));
        }
    }

    let resolved = resolve_sections(&parsed, file)?;
    let total = resolved.last().map_or(0.0, |r| r.s_start + r.length);
    if total < MIN_STAGE_LENGTH_M {
        return Err(invalid(
            file,
            "section",
            format!("the stage is {total:.0} m long; at least {MIN_STAGE_LENGTH_M} m needed"),
        ));
    }

    // Sample every metre; the last sample sits at the rounded total length.
    let n = (total / SAMPLE_SPACING_M).round() as usize + 1;
    let scale = total / ((n - 1) as f64 * SAMPLE_SPACING_M);
    let section_of = |s: f64| {
        resolved
            .partition_point(|r| r.s_start <= s)
            .saturating_sub(1)
    };
    let curvature = |s: f64| {
        let r = &resolved[section_of(s)];
        let t = ((s - r.s_start) / r.length).clamp(0.0, 1.0);
        r.k_start + (r.k_end - r.k_start) * t
    };
    let grade = |s: f64| {
        let r = &resolved[section_of(s)];
        let t = ((s - r.s_start) / r.length).clamp(0.0, 1.0);
        let base = r.grade_start + (r.grade_end - r.grade_start) * t;
        // d/ds of hump * sin^2(pi t).
        base + r.hump * std::f64::consts::PI * (2.0 * std::f64::consts::PI * t).sin() / r.length
    };

    let mut road = Vec::with_capacity(n);
    let mut grades = Vec::with_capacity(n);
    let mut sections = Vec::with_capacity(n);
    let mut position = Vec2::new(parsed.start.x, parsed.start.y);
    let mut z = parsed.start.z;
    let mut heading = parsed.start.heading_deg.to_radians();
    for i in 0..n {
        let s = i as f64 * SAMPLE_SPACING_M * scale;
        let k = curvature(s);
        let g = grade(s);
        let section = section_of(s);
        if g.abs() * 100.0 > MAX_GRADE_PERCENT + 1e-9 {
            return Err(invalid(
                file,
                format!("section[{section}].grade"),
                format!(
                    "the road's grade reaches {:.1}% at s = {s:.0} m (grade and hump together); \
                     at most {MAX_GRADE_PERCENT}%",
                    g * 100.0
                ),
            ));
        }
        road.push(RoadSample {
            s,
            centre: position.extend(z),
            heading,
            bank: 0.0,
            half_width: 0.0,
            curvature: k,
            surface: resolved[section].surface,
        });
        grades.push(g);
        sections.push(section);
        // Step one sample on: heading by the mean curvature, position along the mean heading.
        let ds = SAMPLE_SPACING_M * scale;
        let k_next = curvature(s + ds);
        let dheading = 0.5 * (k + k_next) * ds;
        position += Vec2::from_angle(heading + 0.5 * dheading) * ds;
        z += 0.5 * (g + grade(s + ds)) * ds;
        heading += dheading;
    }

    // Width and bank change smoothly across section boundaries.
    let raw_width: Vec<f64> = sections.iter().map(|&j| resolved[j].width).collect();
    let raw_bank: Vec<f64> = road
        .iter()
        .zip(&sections)
        .map(|(sample, &j)| bank_angle(&resolved, j, sample.curvature))
        .collect();
    let half_window = (SMOOTHING_HALF_WINDOW_M / SAMPLE_SPACING_M).round() as usize;
    let width = moving_average(&raw_width, half_window);
    let bank = moving_average(&raw_bank, half_window);
    let mut design_speed = Vec::with_capacity(n);
    for (i, sample) in road.iter_mut().enumerate() {
        sample.half_width = 0.5 * width[i];
        sample.bank = bank[i];
        // Superelevation counts into the turn: positive bank raises the right edge, into a left
        // turn (positive curvature).
        let e = bank[i].tan() * sample.curvature.signum();
        design_speed.push(design_speed_kmh(
            sample.curvature,
            e,
            side_friction(sample.surface),
        ));
    }

    check_self_intersection(&road, &sections, file)?;

    let barriers = build_barriers(&resolved, total);
    let grid = Grid::new(&road);
    let objects = build_objects(&resolved, &parsed, &road, &grid);

    let mut checkpoints = Vec::new();
    let mut c = 0.0;
    let length = road.last().map_or(0.0, |r| r.s);
    while c < length - 0.5 * CHECKPOINT_SPACING_M || checkpoints.is_empty() {
        checkpoints.push(c);
        c += CHECKPOINT_SPACING_M;
    }

    Ok(Stage {
        name: parsed.name,
        description: parsed.description,
        theme: parsed.theme,
        road,
        grade: grades,
        design_speed_kmh: design_speed,
        barriers,
        objects,
        checkpoints,
    })
}

fn check_side(file: &str, field: &str, side: &SideFile) -> Result<(), StageError> {
    if let Some(offset) = side.barrier_offset {
        check_range(
            file,
            format!("{field}.barrier_offset"),
            offset,
            0.0,
            10.0,
            "m",
        )?;
    }
    if let Some(spacing) = side.spacing {
        check_range(file, format!("{field}.spacing"), spacing, 2.0, 1000.0, "m")?;
    }
    if let Some(offset) = side.offset {
        check_range(file, format!("{field}.offset"), offset, 0.0, 50.0, "m")?;
    }
    if side.objects.is_none() && (side.spacing.is_some() || side.offset.is_some()) {
        return Err(invalid(
            file,
            format!("{field}.objects"),
            "spacing or offset given but no objects kind (tree, pole, rock, bush)",
        ));
    }
    if side.barrier.is_none() && side.barrier_offset.is_some() {
        return Err(invalid(
            file,
            format!("{field}.barrier"),
            "barrier_offset given but no barrier kind (guard_rail, rock_wall, snow_bank)",
        ));
    }
    Ok(())
}

fn resolve_sections(parsed: &StageFile, file: &str) -> Result<Vec<Resolved>, StageError> {
    let defaults = &parsed.defaults;
    // First pass: lengths and the curvature of straights and arcs.
    struct Shape {
        length: f64,
        k: Option<f64>,
    }
    let mut shapes = Vec::with_capacity(parsed.sections.len());
    for (i, sec) in parsed.sections.iter().enumerate() {
        let field = |name: &str| format!("section[{i}].{name}");
        let shape = match sec.kind {
            SectionKind::Straight | SectionKind::Transition => {
                for (name, present) in [
                    ("radius", sec.radius.is_some()),
                    ("turn", sec.turn.is_some()),
                    ("angle_deg", sec.angle_deg.is_some()),
                ] {
                    if present {
                        return Err(invalid(
                            file,
                            field(name),
                            format!("only an arc has {name}"),
                        ));
                    }
                }
                let length = sec.length.ok_or_else(|| {
                    invalid(
                        file,
                        field("length"),
                        "missing: a straight or transition needs a length in m",
                    )
                })?;
                let length = check_range(file, field("length"), length, 1.0, 100_000.0, "m")?;
                Shape {
                    length,
                    k: (sec.kind == SectionKind::Straight).then_some(0.0),
                }
            }
            SectionKind::Arc => {
                let radius = sec.radius.ok_or_else(|| {
                    invalid(file, field("radius"), "missing: an arc needs a radius in m")
                })?;
                let radius =
                    check_range(file, field("radius"), radius, MIN_RADIUS_M, 100_000.0, "m")?;
                let turn = sec.turn.ok_or_else(|| {
                    invalid(
                        file,
                        field("turn"),
                        "missing: an arc needs turn = \"left\" or \"right\"",
                    )
                })?;
                let length = match (sec.length, sec.angle_deg) {
                    (Some(_), Some(_)) => {
                        return Err(invalid(
                            file,
                            field("angle_deg"),
                            "give either length or angle_deg, not both",
                        ))
                    }
                    (Some(length), None) => {
                        check_range(file, field("length"), length, 1.0, 100_000.0, "m")?
                    }
                    (None, Some(angle)) => {
                        let angle =
                            check_range(file, field("angle_deg"), angle, 1.0, 330.0, "deg")?;
                        angle.to_radians() * radius
                    }
                    (None, None) => {
                        return Err(invalid(
                            file,
                            field("length"),
                            "missing: an arc needs length (m) or angle_deg",
                        ))
                    }
                };
                let sign = if turn == Turn::Left { 1.0 } else { -1.0 };
                Shape {
                    length,
                    k: Some(sign / radius),
                }
            }
        };
        shapes.push(shape);
    }

    let mut resolved: Vec<Resolved> = Vec::with_capacity(shapes.len());
    let mut s = 0.0;
    let mut grade = 0.0;
    for (i, (sec, shape)) in parsed.sections.iter().zip(&shapes).enumerate() {
        let field = |name: &str| format!("section[{i}].{name}");
        let prev_k = resolved.last().map_or(0.0, |r| r.k_end);
        let (k_start, k_end) = match shape.k {
            Some(k) => (k, k),
            // A transition ramps to the next section's curvature (0 when another transition or
            // the finish follows).
            None => (prev_k, shapes.get(i + 1).and_then(|n| n.k).unwrap_or(0.0)),
        };
        if (k_start - prev_k).abs() > MAX_CURVATURE_STEP + 1e-12 {
            return Err(invalid(
                file,
                format!("section[{i}]"),
                format!(
                    "curvature jumps from {prev_k:.4} to {k_start:.4} 1/m at s = {s:.0} m; \
                     put a transition section before it"
                ),
            ));
        }
        let grade_end = match sec.grade {
            Some(g) => {
                check_range(
                    file,
                    field("grade"),
                    g,
                    -MAX_GRADE_PERCENT,
                    MAX_GRADE_PERCENT,
                    "%",
                )? / 100.0
            }
            None => grade,
        };
        let hump = match sec.hump {
            Some(h) => check_range(file, field("hump"), h, -20.0, 20.0, "m")?,
            None => 0.0,
        };
        let bank = match sec.bank {
            Some(b) => check_range(
                file,
                field("bank"),
                b,
                -MAX_BANK_PERCENT,
                MAX_BANK_PERCENT,
                "%",
            )?,
            None if sec.kind == SectionKind::Straight => 0.0,
            None => defaults.bank,
        } / 100.0;
        let width = match sec.width {
            Some(w) => check_range(file, field("width"), w, MIN_WIDTH_M, MAX_WIDTH_M, "m")?,
            None => defaults.width,
        };
        for (name, side) in [("left", &sec.left), ("right", &sec.right)] {
            if let Some(side) = side {
                check_side(file, &field(name), side)?;
            }
        }
        resolved.push(Resolved {
            s_start: s,
            length: shape.length,
            k_start,
            k_end,
            grade_start: grade,
            grade_end,
            hump,
            bank,
            width,
            surface: sec.surface.unwrap_or(defaults.surface),
            left: sec.left.or(defaults.left),
            right: sec.right.or(defaults.right),
        });
        s += shape.length;
        grade = grade_end;
    }
    Ok(resolved)
}

/// World bank angle of a sample (positive raises the right edge) before smoothing.
fn bank_angle(resolved: &[Resolved], section: usize, curvature: f64) -> f64 {
    let r = &resolved[section];
    let k_full = r.k_start.abs().max(r.k_end.abs());
    if r.k_start == r.k_end && r.k_start == 0.0 {
        // A straight: its bank is a plain cross-fall, positive raising the right edge.
        return r.bank.atan();
    }
    if k_full == 0.0 {
        return 0.0;
    }
    // Into the turn, in proportion to the curvature (so transitions ramp it).
    let e = r.bank * curvature.abs() / k_full;
    e.atan() * curvature.signum()
}

fn moving_average(values: &[f64], half_window: usize) -> Vec<f64> {
    let mut prefix = Vec::with_capacity(values.len() + 1);
    prefix.push(0.0);
    for v in values {
        prefix.push(prefix.last().copied().unwrap_or(0.0) + v);
    }
    (0..values.len())
        .map(|i| {
            let lo = i.saturating_sub(half_window);
            let hi = (i + half_window + 1).min(values.len());
            (prefix[hi] - prefix[lo]) / (hi - lo) as f64
        })
        .collect()
}

/// Road samples bucketed into square cells for neighbourhood queries.
struct Grid {
    cell: f64,
    cells: HashMap<(i64, i64), Vec<usize>>,
}

impl Grid {
    fn new(road: &[RoadSample]) -> Self {
        let cell = 25.0;
        let mut cells: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
        for (i, sample) in road.iter().enumerate() {
            cells
                .entry(Self::key(cell, sample.centre.xy()))
                .or_default()
                .push(i);
        }
        Self { cell, cells }
    }
    fn key(cell: f64, p: Vec2) -> (i64, i64) {
        ((p.x / cell).floor() as i64, (p.y / cell).floor() as i64)
    }
    /// Samples in the 3x3 cells around `p` (covers everything within one cell size).
    fn near(&self, p: Vec2) -> impl Iterator<Item = usize> + '_ {
        let (cx, cy) = Self::key(self.cell, p);
        (-1..=1)
            .flat_map(move |dx| (-1..=1).map(move |dy| (cx + dx, cy + dy)))
            .filter_map(|k| self.cells.get(&k))
            .flatten()
            .copied()
    }
}

fn check_self_intersection(
    road: &[RoadSample],
    sections: &[usize],
    file: &str,
) -> Result<(), StageError> {
    let grid = Grid::new(road);
    // Widths are at most 20 m, so every clash lies within one 25 m cell of the grid.
    for (i, a) in road.iter().enumerate() {
        for j in grid.near(a.centre.xy()) {
            let b = &road[j];
            if b.s - a.s < SELF_CHECK_MIN_SEPARATION_S {
                continue;
            }
            let gap = (a.centre.xy() - b.centre.xy()).length();
            let needed = a.half_width + b.half_width + CLEARANCE_M;
            if gap < needed {
                return Err(invalid(
                    file,
                    format!("section[{}]", sections[j]),
                    format!(
                        "the road crosses or touches itself: at s = {:.0} m its centre is {gap:.1} m \
                         from the centre at s = {:.0} m (section[{}]); at least {needed:.1} m needed",
                        b.s, a.s, sections[i]
                    ),
                ));
            }
        }
    }
    Ok(())
}

fn barrier_height(kind: BarrierKind) -> f64 {
    match kind {
        BarrierKind::GuardRail => 0.8,
        BarrierKind::RockWall => 3.5,
        BarrierKind::SnowBank => 1.3,
    }
}

fn default_barrier_offset(kind: BarrierKind) -> f64 {
    match kind {
        BarrierKind::GuardRail => 0.5,
        BarrierKind::RockWall => 1.0,
        BarrierKind::SnowBank => 0.3,
    }
}

fn build_barriers(resolved: &[Resolved], total: f64) -> Vec<Barrier> {
    let mut barriers: Vec<Barrier> = Vec::new();
    for side in [Side::Left, Side::Right] {
        for r in resolved {
            let spec = match side {
                Side::Left => r.left,
                Side::Right => r.right,
            };
            let Some(kind) = spec.and_then(|s| s.barrier) else {
                continue;
            };
            let offset = spec
                .and_then(|s| s.barrier_offset)
                .unwrap_or(default_barrier_offset(kind));
            let (s_start, s_end) = (r.s_start, (r.s_start + r.length).min(total));
            // Extend the previous barrier when this section continues it.
            if let Some(last) = barriers.last_mut() {
                if last.kind == kind
                    && last.side == side
                    && last.offset == offset
                    && (last.s_end - s_start).abs() < 1e-6
                {
                    last.s_end = s_end;
                    continue;
                }
            }
            barriers.push(Barrier {
                kind,
                side,
                s_start,
                s_end,
                offset,
                height: barrier_height(kind),
            });
        }
    }
    barriers.sort_by(|a, b| a.s_start.total_cmp(&b.s_start));
    barriers
}

/// A small deterministic hash to jitter objects: the same file always gives the same stage.
fn jitter(seed: u64, index: u64) -> f64 {
    let mut z = seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

fn object_size(kind: ObjectKind, u: f64) -> (f64, f64) {
    // (radius, height)
    match kind {
        ObjectKind::Tree => (0.9 + 0.5 * u, 6.0 + 5.0 * u),
        ObjectKind::Pole => (0.15, 3.0 + 2.0 * u),
        ObjectKind::Rock => (0.6 + 0.8 * u, 0.8 + 1.0 * u),
        ObjectKind::Bush => (0.6 + 0.5 * u, 0.8 + 0.6 * u),
    }
}

fn build_objects(
    resolved: &[Resolved],
    parsed: &StageFile,
    road: &[RoadSample],
    grid: &Grid,
) -> Vec<SideObject> {
    let seed = parsed.name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    });
    let mut objects = Vec::new();
    let mut counter = 0u64;
    let last = road.len() - 1;
    for r in resolved {
        for side in [Side::Left, Side::Right] {
            let spec = match side {
                Side::Left => r.left,
                Side::Right => r.right,
            };
            let Some(spec) = spec else { continue };
            let Some(kind) = spec.objects else { continue };
            let spacing = spec.spacing.unwrap_or(15.0);
            let offset = spec.offset.unwrap_or(2.0);
            let mut s = r.s_start + spacing * 0.5 * jitter(seed, counter);
            while s < r.s_start + r.length {
                counter += 1;
                let (u1, u2, u3) = (
                    jitter(seed, 3 * counter),
                    jitter(seed, 3 * counter + 1),
                    jitter(seed, 3 * counter + 2),
                );
                let index = ((s / SAMPLE_SPACING_M).round() as usize).min(last);
                let sample = &road[index];
                let (radius, height) = object_size(kind, u1);
                let lateral = side.sign() * (sample.half_width + offset + radius + 2.0 * u2);
                let ground = sample.centre + sample.left() * lateral;
                let edge_z = sample.lateral_point(side.sign() * sample.half_width).z;
                let position = Vec3::new(ground.x, ground.y, edge_z);
                // Decoration only: drop an object that would stand on another part of the road.
                let on_road = grid.near(position.xy()).any(|j| {
                    let other = &road[j];
                    (other.centre.xy() - position.xy()).length() < other.half_width + radius + 0.5
                });
                if !on_road {
                    objects.push(SideObject {
                        kind,
                        s: sample.s,
                        position,
                        radius,
                        height,
                    });
                }
                s += spacing * (0.7 + 0.6 * u3);
            }
        }
    }
    objects.sort_by(|a, b| a.s.total_cmp(&b.s));
    objects
}

//! Top-down maps of a stage (`rally track show`): the road coloured by surface, barriers, side
//! objects, checkpoints, start and finish, and the stage's figures the map goes with.

use std::collections::BTreeMap;
use std::path::Path;

use image::{Rgb, RgbImage};
use rally_sim::world::{BarrierKind, Surface, Theme};
use rally_sim::Stage;

use crate::PlotError;

fn surface_colour(surface: Surface) -> Rgb<u8> {
    match surface {
        Surface::Tarmac => Rgb([60, 60, 66]),
        Surface::Gravel => Rgb([176, 138, 92]),
        Surface::Snow => Rgb([235, 240, 250]),
        Surface::Ice => Rgb([120, 200, 235]),
        Surface::OffRoad => Rgb([120, 100, 60]),
    }
}

fn background(theme: Theme) -> Rgb<u8> {
    match theme {
        Theme::Coast => Rgb([196, 214, 160]),
        Theme::Mountain => Rgb([130, 150, 110]),
        Theme::Snow => Rgb([170, 180, 195]),
        Theme::Desert => Rgb([200, 140, 100]),
        Theme::Forest => Rgb([70, 105, 70]),
    }
}

fn barrier_colour(kind: BarrierKind) -> Rgb<u8> {
    match kind {
        BarrierKind::GuardRail => Rgb([230, 230, 230]),
        BarrierKind::RockWall => Rgb([100, 90, 85]),
        BarrierKind::SnowBank => Rgb([250, 250, 255]),
    }
}

/// Maps world x/y (m) to pixels.
struct View {
    min_x: f64,
    max_y: f64,
    scale: f64,
    margin: f64,
}

impl View {
    fn pixel(&self, x: f64, y: f64) -> (f64, f64) {
        (
            self.margin + (x - self.min_x) * self.scale,
            self.margin + (self.max_y - y) * self.scale,
        )
    }
}

fn disc(img: &mut RgbImage, cx: f64, cy: f64, radius: f64, colour: Rgb<u8>) {
    let r = radius.max(0.7);
    let (w, h) = (img.width() as i64, img.height() as i64);
    let (x0, x1) = ((cx - r).floor() as i64, (cx + r).ceil() as i64);
    let (y0, y1) = ((cy - r).floor() as i64, (cy + r).ceil() as i64);
    for y in y0.max(0)..=y1.min(h - 1) {
        for x in x0.max(0)..=x1.min(w - 1) {
            let (dx, dy) = (x as f64 + 0.5 - cx, y as f64 + 0.5 - cy);
            if dx * dx + dy * dy <= r * r {
                img.put_pixel(x as u32, y as u32, colour);
            }
        }
    }
}

/// Draws the map of `stage` with its longest side about `size` pixels into the PNG at `path`;
/// returns its width and height.
pub fn stage_map(stage: &Stage, size: u32, path: &Path) -> Result<(u32, u32), PlotError> {
    let road = stage.road();
    let (mut min_x, mut max_x, mut min_y, mut max_y) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for r in road {
        min_x = min_x.min(r.centre.x);
        max_x = max_x.max(r.centre.x);
        min_y = min_y.min(r.centre.y);
        max_y = max_y.max(r.centre.y);
    }
    let margin = 30.0;
    let span = (max_x - min_x).max(max_y - min_y).max(1.0);
    let scale = (size.max(100) as f64 - 2.0 * margin) / span;
    let view = View {
        min_x,
        max_y,
        scale,
        margin,
    };
    let width = ((max_x - min_x) * scale + 2.0 * margin).ceil() as u32;
    let height = ((max_y - min_y) * scale + 2.0 * margin).ceil() as u32;
    let mut img = RgbImage::from_pixel(width, height, background(stage.theme()));

    // Objects under the road, then barriers, then the road itself on top.
    for object in stage.objects() {
        let (x, y) = view.pixel(object.position.x, object.position.y);
        disc(&mut img, x, y, object.radius * scale, Rgb([40, 70, 40]));
    }
    for barrier in stage.barriers() {
        let mut s = barrier.s_start;
        while s <= barrier.s_end {
            let sample = stage.sample_at(s);
            let lateral = barrier.side.sign() * (sample.half_width + barrier.offset);
            let p = sample.centre + sample.left() * lateral;
            let (x, y) = view.pixel(p.x, p.y);
            disc(&mut img, x, y, 0.6 * scale, barrier_colour(barrier.kind));
            s += 0.5;
        }
    }
    for r in road {
        let (x, y) = view.pixel(r.centre.x, r.centre.y);
        disc(
            &mut img,
            x,
            y,
            r.half_width * scale,
            surface_colour(r.surface),
        );
    }
    for (i, &c) in stage.checkpoints_m().iter().enumerate() {
        let p = stage.sample_at(c).centre;
        let (x, y) = view.pixel(p.x, p.y);
        let radius = if i % 10 == 0 { 4.0 } else { 2.0 };
        disc(&mut img, x, y, radius, Rgb([220, 30, 30]));
    }
    let start = road[0].centre;
    let finish = road[road.len() - 1].centre;
    let (sx, sy) = view.pixel(start.x, start.y);
    disc(&mut img, sx, sy, 7.0, Rgb([20, 200, 40]));
    let (fx, fy) = view.pixel(finish.x, finish.y);
    disc(&mut img, fx, fy, 7.0, Rgb([10, 10, 10]));
    img.save(path).map_err(|err| PlotError::Draw {
        path: path.to_path_buf(),
        message: err.to_string(),
    })?;
    Ok((width, height))
}

/// What a stage's map shows in numbers.
#[derive(Clone, Debug, PartialEq)]
pub struct StageFacts {
    /// Total of the climbs along the road, m.
    pub climb_m: f64,
    /// Radius of the tightest bend, m.
    pub tightest_radius_m: f64,
    /// Road length per surface (its `Debug` name), km.
    pub surface_km: BTreeMap<String, f64>,
}

/// The stage's climb, tightest bend and surfaces (the road is sampled every metre).
pub fn stage_facts(stage: &Stage) -> StageFacts {
    let road = stage.road();
    let mut samples = BTreeMap::new();
    for r in road {
        *samples.entry(format!("{:?}", r.surface)).or_insert(0usize) += 1;
    }
    let surface_km = samples
        .into_iter()
        .map(|(surface, metres)| (surface, metres as f64 / 1000.0))
        .collect();
    StageFacts {
        climb_m: road
            .windows(2)
            .map(|w| (w[1].centre.z - w[0].centre.z).max(0.0))
            .sum(),
        tightest_radius_m: road
            .iter()
            .map(|r| r.curvature.abs())
            .fold(0.0, f64::max)
            .recip(),
        surface_km,
    }
}

//! Top-down crash maps: the stage's centre line in grey, one dot per 5 m segment with crashes,
//! coloured black to yellow by count (the paper's Fig. 1 and 5), a colour bar and a legend.

use std::path::Path;

use plotters::prelude::*;

use crate::canvas::{draw_err, png, text, Area};
use crate::charts::{axis_number, legend, title as draw_title, LegendEntry, TITLE_HEIGHT};
use crate::{colour, PlotError};

const SIZE: (u32, u32) = (1200, 900);
const PANEL_WIDTH: u32 = 270;
const MARGIN: u32 = 16;
const X_LABELS: u32 = 50;
const Y_LABELS: u32 = 86;
const ROAD: RGBColor = RGBColor(185, 185, 185);
const START: RGBColor = RGBColor(20, 170, 50);
const FINISH: RGBColor = RGBColor(30, 60, 200);

/// Draws a crash map: `road` is the centre line (x, y in m, 5 m apart or finer, start first),
/// `crashes` the (x, y, count) of each segment with crashes. Equal aspect, axes in metres.
pub fn crash_map(
    path: &Path,
    title: &str,
    road: &[(f64, f64)],
    crashes: &[(f64, f64, u32)],
) -> Result<(), PlotError> {
    let finite = |x: f64, y: f64| x.is_finite() && y.is_finite();
    if road.len() < 2 || road.iter().any(|&(x, y)| !finite(x, y)) {
        return Err(PlotError::Data {
            path: path.to_path_buf(),
            message: format!(
                "{title:?}: the centre line needs at least 2 finite points, got {}",
                road.len()
            ),
        });
    }
    if let Some(bad) = crashes.iter().find(|&&(x, y, _)| !finite(x, y)) {
        return Err(PlotError::Data {
            path: path.to_path_buf(),
            message: format!("{title:?}: crash at a non-finite position {bad:?}"),
        });
    }
    let max_count = crashes.iter().map(|c| c.2).max().unwrap_or(0);
    let total: u64 = crashes.iter().map(|c| u64::from(c.2)).sum();
    let (x_range, y_range) = equal_aspect_ranges(road, crashes);
    png(path, SIZE, |root| {
        let err = draw_err(path);
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let body = draw_title(path, root, title)?;
        let (map_area, panel) = body.split_horizontally(SIZE.0 - PANEL_WIDTH);
        let mut ctx = ChartBuilder::on(&map_area)
            .margin(MARGIN)
            .x_label_area_size(X_LABELS)
            .y_label_area_size(Y_LABELS)
            .build_cartesian_2d(x_range.clone(), y_range.clone())
            .map_err(|e| err(&e))?;
        ctx.configure_mesh()
            .x_desc("x (m)")
            .y_desc("y (m)")
            .label_style(text(15.0))
            .axis_desc_style(text(18.0))
            .light_line_style(RGBColor(240, 240, 240))
            .bold_line_style(RGBColor(215, 215, 215))
            .x_label_formatter(&|v| axis_number(*v))
            .y_label_formatter(&|v| axis_number(*v))
            .draw()
            .map_err(|e| err(&e))?;
        ctx.draw_series(LineSeries::new(road.iter().copied(), ROAD.stroke_width(5)))
            .map_err(|e| err(&e))?;
        let (start, finish) = (road[0], road[road.len() - 1]);
        for (p, c) in [(start, START), (finish, FINISH)] {
            ctx.draw_series(std::iter::once(
                EmptyElement::at(p) + Rectangle::new([(-7, -7), (7, 7)], c.filled()),
            ))
            .map_err(|e| err(&e))?;
        }
        let mut sorted: Vec<_> = crashes.iter().filter(|c| c.2 > 0).copied().collect();
        sorted.sort_by_key(|c| c.2);
        ctx.draw_series(sorted.iter().map(|&(x, y, n)| {
            let t = f64::from(n) / f64::from(max_count.max(1));
            Circle::new((x, y), 6, colour::heat(t).filled())
        }))
        .map_err(|e| err(&e))?;
        let (bar_area, legend_area) = panel.split_vertically(SIZE.1 - TITLE_HEIGHT - 330);
        colour_bar(path, &bar_area, max_count)?;
        let entries = [
            LegendEntry {
                label: "stage centre line".into(),
                colour: ROAD,
                band: false,
                bar: false,
            },
            LegendEntry {
                label: "start".into(),
                colour: START,
                band: false,
                bar: true,
            },
            LegendEntry {
                label: "finish".into(),
                colour: FINISH,
                band: false,
                bar: true,
            },
            LegendEntry {
                label: format!(
                    "5 m segment with crashes, coloured by count ({total} crashes in {} segments)",
                    sorted.len()
                ),
                colour: colour::heat(0.7),
                band: false,
                bar: true,
            },
        ];
        legend(path, &legend_area, &entries)
    })
}

/// The vertical colour bar: black (few crashes) to yellow (`max_count` crashes per segment).
fn colour_bar(path: &Path, area: &Area, max_count: u32) -> Result<(), PlotError> {
    let err = draw_err(path);
    let top = f64::from(max_count.max(1));
    let mut ctx = ChartBuilder::on(area)
        .margin_top(30)
        .margin_bottom(10)
        .margin_left(10)
        .margin_right(150)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..1.0, 0.0..top)
        .map_err(|e| err(&e))?;
    let ticks = (max_count.max(1) as usize + 1).min(11);
    ctx.configure_mesh()
        .disable_x_mesh()
        .disable_y_mesh()
        .x_labels(0)
        .y_labels(ticks)
        .y_desc("crashes per 5 m segment")
        .label_style(text(15.0))
        .axis_desc_style(text(16.0))
        .y_label_formatter(&|v| {
            if (v - v.round()).abs() < 1e-6 {
                format!("{v:.0}")
            } else {
                String::new()
            }
        })
        .draw()
        .map_err(|e| err(&e))?;
    let steps = 120;
    ctx.draw_series((0..steps).map(|i| {
        let (a, b) = (i as f64 / steps as f64, (i + 1) as f64 / steps as f64);
        Rectangle::new([(0.0, a * top), (1.0, b * top)], colour::heat(b).filled())
    }))
    .map_err(|e| err(&e))?;
    if max_count == 0 {
        area.draw(&Text::new("no crashes", (20, 8), text(15.0)))
            .map_err(|e| err(&e))?;
    }
    Ok(())
}

/// Ranges around every point (4% padding) widened so that one metre is as long on both axes
/// of the plotting area.
fn equal_aspect_ranges(
    road: &[(f64, f64)],
    crashes: &[(f64, f64, u32)],
) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let points = road
        .iter()
        .copied()
        .chain(crashes.iter().map(|c| (c.0, c.1)));
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in points {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    let pad = 0.04 * (x1 - x0).max(y1 - y0).max(10.0);
    let (x0, x1, y0, y1) = (x0 - pad, x1 + pad, y0 - pad, y1 + pad);
    let px_w = f64::from(SIZE.0 - PANEL_WIDTH - 2 * MARGIN - Y_LABELS);
    let px_h = f64::from(SIZE.1 - TITLE_HEIGHT - 2 * MARGIN - X_LABELS);
    let metres_per_px = ((x1 - x0) / px_w).max((y1 - y0) / px_h);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let (hw, hh) = (metres_per_px * px_w / 2.0, metres_per_px * px_h / 2.0);
    ((cx - hw)..(cx + hw), (cy - hh)..(cy + hh))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_have_equal_metres_per_pixel() {
        let road = [(0.0, 0.0), (1000.0, 100.0)];
        let (x, y) = equal_aspect_ranges(&road, &[(500.0, 400.0, 2)]);
        let px_w = f64::from(SIZE.0 - PANEL_WIDTH - 2 * MARGIN - Y_LABELS);
        let px_h = f64::from(SIZE.1 - TITLE_HEIGHT - 2 * MARGIN - X_LABELS);
        let (mx, my) = ((x.end - x.start) / px_w, (y.end - y.start) / px_h);
        assert!((mx - my).abs() < 1e-9 * mx);
        assert!(x.start < 0.0 && x.end > 1000.0 && y.start < 0.0 && y.end > 400.0);
    }
}

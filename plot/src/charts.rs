//! Line charts (with translucent bands), grids of them as panels of one picture, and bar charts,
//! each with a legend panel on the right.

use std::ops::Range;
use std::path::Path;

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::canvas::{draw_err, png, text, Area};
use crate::grouped_bars::grouped_bar_chart;
use crate::{colour, Chart, PlotError, Series};

pub(crate) const CHART_SIZE: (u32, u32) = (1200, 700);
/// One panel of a [`panel_chart`]: about half a chart each way, so a grid of them stays a
/// picture one can read on a screen.
const PANEL_SIZE: (u32, u32) = (640, 440);

/// The width of a chart's legend and the characters of a legend line, which must fit in it.
#[derive(Clone, Copy)]
pub(crate) struct LegendSize {
    pub(crate) width: u32,
    chars: usize,
}

pub(crate) const CHART_LEGEND: LegendSize = LegendSize {
    width: 290,
    chars: 28,
};
/// Panels have short labels ("mean", "max"); a narrow legend leaves the room to the lines.
const PANEL_LEGEND: LegendSize = LegendSize {
    width: 190,
    chars: 14,
};

/// The x and y ranges a chart is drawn over.
type Extent = (Range<f64>, Range<f64>);

fn finite(&(x, y): &(f64, f64)) -> bool {
    x.is_finite() && y.is_finite()
}

fn finite_band(&(x, lo, hi): &(f64, f64, f64)) -> bool {
    x.is_finite() && lo.is_finite() && hi.is_finite()
}

/// The ranges around every finite point and band of `chart`; None when it has none.
fn extent(chart: &Chart) -> Option<Extent> {
    let mut xs = Vec::new();
    let mut ys = Vec::new();
    for s in &chart.series {
        for &(x, y) in s.points.iter().filter(|p| finite(p)) {
            xs.push(x);
            ys.push(y);
        }
        for &(x, lo, hi) in s.band.iter().flatten().filter(|b| finite_band(b)) {
            xs.extend([x, x]);
            ys.extend([lo, hi]);
        }
    }
    if xs.is_empty() {
        return None;
    }
    Some((padded(&xs, 0.0, false), padded(&ys, 0.05, true)))
}

/// Draws `chart` as a 1200x700 PNG: the lines over their bands, a grid, the legend on the right.
pub fn line_chart(path: &Path, chart: &Chart) -> Result<(), PlotError> {
    let extent = extent(chart).ok_or_else(|| PlotError::Data {
        path: path.to_path_buf(),
        message: format!("{:?}: no finite points to draw", chart.title),
    })?;
    png(path, CHART_SIZE, |root| {
        root.fill(&WHITE).map_err(|e| draw_err(path)(&e))?;
        draw_chart(path, root, chart, extent, CHART_LEGEND)
    })
}

/// Draws `charts` as panels of one PNG under `title`, `columns` a row, in order left to right
/// and top to bottom, each panel 640x440. A chart without a finite point gets its title and a
/// note in its panel, so the grid keeps its places.
pub fn panel_chart(
    path: &Path,
    title: &str,
    charts: &[Chart],
    columns: usize,
) -> Result<(), PlotError> {
    if charts.is_empty() || columns == 0 {
        return Err(PlotError::Data {
            path: path.to_path_buf(),
            message: format!("{title:?}: needs at least one chart and one column"),
        });
    }
    let columns = columns.min(charts.len());
    let rows = charts.len().div_ceil(columns);
    let size = (
        columns as u32 * PANEL_SIZE.0,
        rows as u32 * PANEL_SIZE.1 + TITLE_HEIGHT,
    );
    png(path, size, |root| {
        let err = draw_err(path);
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let body = self::title(path, root, title)?;
        for (panel, chart) in body.split_evenly((rows, columns)).iter().zip(charts) {
            match extent(chart) {
                Some(extent) => draw_chart(path, panel, chart, extent, PANEL_LEGEND)?,
                None => {
                    let below = self::title(path, panel, &chart.title)?;
                    let (w, h) = below.dim_in_pixel();
                    let centred = text(16.0).pos(Pos::new(HPos::Center, VPos::Center));
                    below
                        .draw_text("no data to draw", &centred, (w as i32 / 2, h as i32 / 2))
                        .map_err(|e| err(&e))?;
                }
            }
        }
        Ok(())
    })
}

/// Draws `chart` into `area` over `extent`: its title on top, the lines over their bands on a
/// grid, the legend on the right; non-finite points are left out.
fn draw_chart(
    path: &Path,
    area: &Area,
    chart: &Chart,
    (x_range, y_range): Extent,
    legend_size: LegendSize,
) -> Result<(), PlotError> {
    let err = draw_err(path);
    let body = title(path, area, &chart.title)?;
    let width = body.dim_in_pixel().0;
    let (plot_area, legend_area) = body.split_horizontally(width - legend_size.width);
    let mut ctx = ChartBuilder::on(&plot_area)
        .margin(16)
        .x_label_area_size(56)
        .y_label_area_size(86)
        .build_cartesian_2d(x_range, y_range)
        .map_err(|e| err(&e))?;
    ctx.configure_mesh()
        .x_desc(&chart.x_label)
        .y_desc(&chart.y_label)
        .label_style(text(15.0))
        .axis_desc_style(text(18.0))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(200, 200, 200))
        .x_label_formatter(&|v| axis_number(*v))
        .y_label_formatter(&|v| axis_number(*v))
        .draw()
        .map_err(|e| err(&e))?;
    for (i, s) in chart.series.iter().enumerate() {
        let c = colour::series(i);
        if let Some(band) = &s.band {
            let band: Vec<_> = band.iter().copied().filter(finite_band).collect();
            if band.len() >= 2 {
                let mut outline: Vec<(f64, f64)> = band.iter().map(|&(x, _, hi)| (x, hi)).collect();
                outline.extend(band.iter().rev().map(|&(x, lo, _)| (x, lo)));
                ctx.draw_series(std::iter::once(Polygon::new(outline, c.mix(0.18).filled())))
                    .map_err(|e| err(&e))?;
            }
        }
    }
    // Where banded (noisy, short-window) series share a chart with plain ones (the trend, a
    // mean over many runs), the plain ones are drawn last and thicker: the trend a reader
    // looks for must not disappear under the noise.
    let banded = |s: &Series| s.band.as_ref().is_some_and(|b| b.len() >= 2);
    let mixed = chart.series.iter().any(banded) && !chart.series.iter().all(banded);
    let mut order: Vec<usize> = (0..chart.series.len()).collect();
    order.sort_by_key(|&i| !banded(&chart.series[i]));
    for i in order {
        let s = &chart.series[i];
        let c = colour::series(i);
        let points: Vec<_> = s.points.iter().copied().filter(finite).collect();
        if points.len() == 1 {
            ctx.draw_series(std::iter::once(Circle::new(points[0], 4, c.filled())))
                .map_err(|e| err(&e))?;
        } else {
            // Thick lines join with mitres: on a series zigzagging every few pixels (hundreds
            // of noisy points in a panel) the mitres' spikes reach far outside the plot. A
            // trend over noise is smooth enough for 3 px; the noise under it is lighter.
            let width = match (mixed && !banded(s), points.len() > 200) {
                (true, _) => 3,
                (false, true) => 1,
                (false, false) => 2,
            };
            let c = if mixed && banded(s) {
                c.mix(0.55)
            } else {
                c.into()
            };
            ctx.draw_series(LineSeries::new(points, c.stroke_width(width)))
                .map_err(|e| err(&e))?;
        }
    }
    let entries: Vec<LegendEntry> = chart
        .series
        .iter()
        .enumerate()
        .map(|(i, s)| LegendEntry {
            label: s.label.clone(),
            colour: colour::series(i),
            band: s.band.as_ref().is_some_and(|b| b.len() >= 2),
            bar: false,
        })
        .collect();
    legend_wrapped(path, &legend_area, &entries, legend_size.chars)
}

/// Draws one bar per `(name, value)` with its value written above it, 1200x700: a
/// [`grouped_bar_chart`] of one series, named by `y_label` in the legend.
pub fn bar_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    bars: &[(String, f64)],
) -> Result<(), PlotError> {
    let names: Vec<String> = bars.iter().map(|(name, _)| name.clone()).collect();
    let values = bars.iter().map(|(_, v)| *v).collect();
    grouped_bar_chart(
        path,
        title,
        x_label,
        y_label,
        &names,
        &[(y_label.to_string(), values)],
    )
}

/// Height of the title band of every picture.
pub(crate) const TITLE_HEIGHT: u32 = 50;

/// Writes `title` left-aligned in the top band of `root` (smaller when it would not fit) and
/// returns the area below it.
pub(crate) fn title<'a>(path: &Path, root: &Area<'a>, title: &str) -> Result<Area<'a>, PlotError> {
    let width = f64::from(root.dim_in_pixel().0) - 32.0;
    // DejaVu Sans averages about 0.58 em per character.
    let size = (width / (0.58 * title.chars().count().max(1) as f64)).clamp(14.0, 26.0);
    root.draw_text(title, &text(size), (16, 14))
        .map_err(|e| draw_err(path)(&e))?;
    Ok(root.split_vertically(TITLE_HEIGHT).1)
}

/// `lo..hi` around `values`, `pad` of the span on each side; from 0 when `from_zero` and every
/// value is non-negative and the smallest under half the largest.
pub(crate) fn padded(values: &[f64], pad: f64, from_zero: bool) -> std::ops::Range<f64> {
    let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let lo = if from_zero && lo >= 0.0 && lo <= 0.5 * hi {
        0.0
    } else {
        lo
    };
    let span = hi - lo;
    if span <= 1e-12 * hi.abs().max(1.0) {
        if from_zero && hi > 0.0 {
            // A flat positive line (a share that stays 1): from 0, just above it.
            return 0.0..hi * (1.0 + pad);
        }
        let half = (hi.abs() * 0.1).max(1.0);
        return (lo - half)..(hi + half);
    }
    let lo_pad = if lo == 0.0 && from_zero {
        0.0
    } else {
        span * pad
    };
    (lo - lo_pad)..(hi + span * pad)
}

/// Tick labels: no trailing zeros, thousands as k and millions as M.
pub(crate) fn axis_number(v: f64) -> String {
    let a = v.abs();
    let trim = |s: String| {
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    };
    if a >= 1e6 {
        format!("{}M", trim(format!("{:.2}", v / 1e6)))
    } else if a >= 1e4 {
        format!("{}k", trim(format!("{:.1}", v / 1e3)))
    } else if a >= 100.0 || a == 0.0 {
        format!("{v:.0}")
    } else {
        let s = trim(format!("{v:.3}"));
        if s == "-0" {
            "0".to_string()
        } else {
            s
        }
    }
}

pub(crate) fn value_label(v: f64) -> String {
    if v.abs() >= 100.0 {
        format!("{v:.0}")
    } else {
        format!("{v:.2}")
    }
}

pub(crate) struct LegendEntry {
    pub label: String,
    pub colour: RGBColor,
    /// Draw a translucent band swatch behind the line sample.
    pub band: bool,
    /// Draw a filled box instead of a line.
    pub bar: bool,
}

/// The legend panel of a single picture (labels wrapped to fit its 290 px or so).
pub(crate) fn legend(path: &Path, area: &Area, entries: &[LegendEntry]) -> Result<(), PlotError> {
    legend_wrapped(path, area, entries, CHART_LEGEND.chars)
}

/// A framed box of entries, each a colour sample and its label in lines of at most `chars`.
fn legend_wrapped(
    path: &Path,
    area: &Area,
    entries: &[LegendEntry],
    chars: usize,
) -> Result<(), PlotError> {
    let err = draw_err(path);
    let style = text(15.0);
    let line_h = 19;
    let (x0, mut y) = (8, 70);
    let width = area.dim_in_pixel().0 as i32 - 20;
    let mut rows = Vec::new();
    for entry in entries {
        rows.push(wrap(&entry.label, chars));
    }
    let height: i32 = 40
        + rows
            .iter()
            .map(|r| r.len() as i32 * line_h + 10)
            .sum::<i32>();
    area.draw(&Rectangle::new(
        [(x0, y - 10), (x0 + width, y - 10 + height)],
        RGBColor(120, 120, 120).stroke_width(1),
    ))
    .map_err(|e| err(&e))?;
    area.draw(&Text::new("Legend", (x0 + 10, y), text(16.0)))
        .map_err(|e| err(&e))?;
    y += 28;
    for (entry, lines) in entries.iter().zip(&rows) {
        let mid = y + 8;
        if entry.band || entry.bar {
            let fill = if entry.bar {
                entry.colour.filled()
            } else {
                entry.colour.mix(0.18).filled()
            };
            area.draw(&Rectangle::new(
                [(x0 + 10, mid - 7), (x0 + 44, mid + 7)],
                fill,
            ))
            .map_err(|e| err(&e))?;
        }
        if !entry.bar {
            area.draw(&PathElement::new(
                vec![(x0 + 10, mid), (x0 + 44, mid)],
                entry.colour.stroke_width(3),
            ))
            .map_err(|e| err(&e))?;
        }
        for (k, line) in lines.iter().enumerate() {
            area.draw(&Text::new(
                line.clone(),
                (x0 + 52, y + k as i32 * line_h),
                style.clone(),
            ))
            .map_err(|e| err(&e))?;
        }
        y += lines.len() as i32 * line_h + 10;
    }
    Ok(())
}

/// Splits `s` into lines of at most `width` characters at spaces (longer words stay whole).
pub(crate) fn wrap(s: &str, width: usize) -> Vec<String> {
    let mut lines = Vec::new();
    let mut line = String::new();
    for word in s.split_whitespace() {
        if !line.is_empty() && line.chars().count() + 1 + word.chars().count() > width {
            lines.push(std::mem::take(&mut line));
        }
        if !line.is_empty() {
            line.push(' ');
        }
        line.push_str(word);
    }
    if !line.is_empty() || lines.is_empty() {
        lines.push(line);
    }
    lines
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Series;

    #[test]
    fn ranges_pad_and_start_at_zero_when_sensible() {
        let r = padded(&[10.0, 100.0], 0.05, true);
        assert_eq!(r.start, 0.0);
        assert!((r.end - 105.0).abs() < 1e-9);
        let r = padded(&[90.0, 100.0], 0.05, true);
        assert!((r.start - 89.5).abs() < 1e-9);
        let flat = padded(&[3.0, 3.0], 0.05, false);
        assert!(flat.start < 3.0 && flat.end > 3.0);
        let share = padded(&[1.0, 1.0], 0.05, true);
        assert_eq!((share.start, share.end), (0.0, 1.05));
    }

    #[test]
    fn a_trend_is_drawn_over_the_noisy_series_it_summarises() {
        let dir = tempfile::tempdir().unwrap();
        // The trend (no band, series 0) flat at 50; the noise (banded, series 1) crossing it
        // at every point.
        let trend = Series {
            label: "mean of the last 50 runs".into(),
            points: (0..300).map(|i| (f64::from(i), 50.0)).collect(),
            band: None,
        };
        let noisy: Vec<(f64, f64)> = (0..300)
            .map(|i| (f64::from(i), if i % 2 == 0 { 0.0 } else { 100.0 }))
            .collect();
        let noise = Series {
            label: "runs of the last 1000 env steps".into(),
            band: Some(noisy.iter().map(|&(x, y)| (x, y - 5.0, y + 5.0)).collect()),
            points: noisy,
        };
        let chart = Chart {
            title: "trend".into(),
            x_label: "env steps".into(),
            y_label: "m".into(),
            series: vec![trend, noise],
        };
        let path = dir.path().join("trend.png");
        line_chart(&path, &chart).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        let blue = colour::series(0);
        let is_trend = |x: u32, y: u32| img.get_pixel(x, y).0 == [blue.0, blue.1, blue.2];
        // The trend's row: the one with the most of its colour.
        let (row, count) = (0..img.height())
            .map(|y| (y, (0..img.width()).filter(|&x| is_trend(x, y)).count()))
            .max_by_key(|&(_, n)| n)
            .unwrap();
        let first = (0..img.width()).find(|&x| is_trend(x, row)).unwrap();
        let last = (0..img.width()).rev().find(|&x| is_trend(x, row)).unwrap();
        let span = (last - first + 1) as usize;
        assert!(
            count * 100 >= span * 98,
            "the trend is covered: {count} of {span} pixels"
        );
    }

    #[test]
    fn panels_fill_a_grid_and_keep_a_place_for_an_empty_chart() {
        let dir = tempfile::tempdir().unwrap();
        let line = |label: &str, points: Vec<(f64, f64)>| Series {
            label: label.into(),
            points,
            band: None,
        };
        let chart = |title: &str, series: Vec<Series>| Chart {
            title: title.into(),
            x_label: "env steps".into(),
            y_label: "y".into(),
            series,
        };
        let charts = [
            chart("rising", vec![line("a", vec![(0.0, 1.0), (10.0, 2.0)])]),
            chart(
                "one point",
                vec![line("b", vec![(5.0, f64::NAN), (6.0, 3.0)])],
            ),
            chart(
                "nothing finite",
                vec![line("c", vec![(f64::INFINITY, 1.0)])],
            ),
        ];
        let path = dir.path().join("panels.png");
        panel_chart(&path, "Panels", &charts, 2).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        assert_eq!(
            img.dimensions(),
            (2 * PANEL_SIZE.0, 2 * PANEL_SIZE.1 + TITLE_HEIGHT)
        );
        // The empty chart's note stands in the middle of its panel (bottom left).
        let (cx, cy) = (PANEL_SIZE.0 / 2, TITLE_HEIGHT + PANEL_SIZE.1 * 3 / 2 + 25);
        let dark = (cx - 100..cx + 100)
            .flat_map(|x| (cy - 15..cy + 15).map(move |y| (x, y)))
            .filter(|&(x, y)| img.get_pixel(x, y).0.iter().all(|&c| c < 100))
            .count();
        assert!(dark > 50, "no note in the empty panel");

        let msg = panel_chart(&path, "None", &[], 2).unwrap_err().to_string();
        assert!(msg.contains("at least one chart"), "{msg}");
    }

    #[test]
    fn numbers_and_wrapping() {
        assert_eq!(axis_number(2_500_000.0), "2.5M");
        assert_eq!(axis_number(15_000.0), "15k");
        assert_eq!(axis_number(250.0), "250");
        assert_eq!(axis_number(0.25), "0.25");
        assert_eq!(axis_number(0.0), "0");
        assert_eq!(axis_number(-1e-17), "0");
        assert_eq!(wrap("a bb ccc dddd", 6), vec!["a bb", "ccc", "dddd"]);
        assert_eq!(wrap("", 6), vec![""]);
    }
}

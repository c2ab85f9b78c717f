//! Grouped bar charts: one group of bars per category (a stage, say), one bar per series in
//! each group (a trained variant), coloured by series and named in the legend, each bar's
//! value written above it when it fits.

use std::path::Path;

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::canvas::{draw_err, png, text};
use crate::charts::{
    axis_number, legend, padded, title, value_label, LegendEntry, CHART_LEGEND, CHART_SIZE,
};
use crate::{colour, PlotError};

/// The share of a group's width its bars fill; the rest separates the groups.
const GROUP_WIDTH: f64 = 0.8;
/// The share of a bar's slot it fills; the rest separates the bars of a group.
const BAR_FILL: f64 = 0.92;
/// Value labels shrink to fit their bar down to this size, and are left out below it.
const SMALLEST_LABEL: f64 = 8.0;

/// Draws `groups.len()` groups of `series.len()` bars, 1200x700: series `s`'s value for group
/// `g` is `series[s].1[g]`. Every series needs a finite value for every group.
pub fn grouped_bar_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    groups: &[String],
    series: &[(String, Vec<f64>)],
) -> Result<(), PlotError> {
    let complete = series
        .iter()
        .all(|(_, values)| values.len() == groups.len() && values.iter().all(|v| v.is_finite()));
    if groups.is_empty() || series.is_empty() || !complete {
        return Err(PlotError::Data {
            path: path.to_path_buf(),
            message: format!(
                "{title:?}: needs at least one group and one series, and a finite value for each \
                 of the {} groups in every series",
                groups.len()
            ),
        });
    }
    let values: Vec<f64> = series
        .iter()
        .flat_map(|(_, values)| values.iter().copied())
        .chain([0.0])
        .collect();
    let y_range = padded(&values, 0.12, true);
    // Group g is centred on x = g; its bars share GROUP_WIDTH of the unit around it.
    let x_range = -0.5..(groups.len() as f64 - 0.5);
    let slot = GROUP_WIDTH / series.len() as f64;
    let left = |group: usize, s: usize| group as f64 - GROUP_WIDTH / 2.0 + s as f64 * slot;
    let margin = slot * (1.0 - BAR_FILL) / 2.0;
    png(path, CHART_SIZE, |root| {
        let err = draw_err(path);
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let body = self::title(path, root, title)?;
        let (plot_area, legend_area) = body.split_horizontally(CHART_SIZE.0 - CHART_LEGEND.width);
        let mut ctx = ChartBuilder::on(&plot_area)
            .margin(16)
            .x_label_area_size(56)
            .y_label_area_size(86)
            .build_cartesian_2d(x_range.clone(), y_range.clone())
            .map_err(|e| err(&e))?;
        ctx.configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            .x_desc(x_label)
            .y_desc(y_label)
            .label_style(text(15.0))
            .axis_desc_style(text(18.0))
            .bold_line_style(RGBColor(200, 200, 200))
            .light_line_style(RGBColor(235, 235, 235))
            .y_label_formatter(&|v| axis_number(*v))
            .draw()
            .map_err(|e| err(&e))?;
        for (s, (_, values)) in series.iter().enumerate() {
            let c = colour::series(s);
            ctx.draw_series(values.iter().enumerate().map(|(g, v)| {
                let x = left(g, s);
                Rectangle::new([(x + margin, 0.0), (x + slot - margin, *v)], c.filled())
            }))
            .map_err(|e| err(&e))?;
        }
        let x_pixels = |x: f64| ctx.backend_coord(&(x, y_range.start)).0;
        let bar_px = f64::from(x_pixels(slot) - x_pixels(0.0));
        let widest = values
            .iter()
            .map(|v| value_label(*v).len())
            .max()
            .unwrap_or(1);
        // DejaVu Sans averages about 0.58 em per character.
        let label_size = (bar_px / (0.58 * widest as f64)).min(15.0);
        if label_size >= SMALLEST_LABEL {
            let above = text(label_size).pos(Pos::new(HPos::Center, VPos::Bottom));
            for (s, (_, values)) in series.iter().enumerate() {
                ctx.draw_series(values.iter().enumerate().map(|(g, v)| {
                    let centre = left(g, s) + slot / 2.0;
                    Text::new(value_label(*v), (centre, v.max(0.0)), above.clone())
                }))
                .map_err(|e| err(&e))?;
            }
        }
        let under = text(15.0).pos(Pos::new(HPos::Center, VPos::Top));
        for (g, name) in groups.iter().enumerate() {
            let (px, py) = ctx.backend_coord(&(g as f64, y_range.start));
            root.draw_text(name, &under, (px, py + 8))
                .map_err(|e| err(&e))?;
        }
        let entries: Vec<LegendEntry> = series
            .iter()
            .enumerate()
            .map(|(s, (label, _))| LegendEntry {
                label: label.clone(),
                colour: colour::series(s),
                band: false,
                bar: true,
            })
            .collect();
        legend(path, &legend_area, &entries)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grouped_bars_write_a_png_with_every_series_colour() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("grouped.png");
        let groups: Vec<String> = ["coast", "mountain", "desert"].map(String::from).to_vec();
        let series = vec![
            ("coast".to_string(), vec![420.0, 80.5, 30.0]),
            ("training".to_string(), vec![380.0, 300.0, 120.0]),
            ("expert".to_string(), vec![2500.0, 2100.0, 1900.0]),
        ];
        grouped_bar_chart(&path, "Distance per run", "stage", "m", &groups, &series).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), CHART_SIZE);
        for s in 0..series.len() {
            let RGBColor(r, g, b) = colour::series(s);
            let drawn = img.pixels().filter(|p| p.0 == [r, g, b]).count();
            assert!(drawn > 500, "series {s}: {drawn} pixels of its colour");
        }

        let short = vec![("a".to_string(), vec![1.0, 2.0])];
        let err = grouped_bar_chart(&path, "t", "x", "y", &groups, &short).unwrap_err();
        assert!(err.to_string().contains("3 groups"), "{err}");
        let nan = vec![("a".to_string(), vec![1.0, f64::NAN, 2.0])];
        assert!(grouped_bar_chart(&path, "t", "x", "y", &groups, &nan).is_err());
        assert!(grouped_bar_chart(&path, "t", "x", "y", &[], &[]).is_err());
    }
}

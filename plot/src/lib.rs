//! Draws rally's pictures with plotters and an embedded font: training curves with bands, crash
//! maps, exploration, reward shapes, comparisons, saliency panels and contact sheets.
//!
//! Every picture is a PNG with a title, axes with units and a legend. Text uses DejaVu Sans,
//! compiled in ([`font`]), so nothing depends on the fonts of the machine. [`run`] reads a run
//! folder's `metrics.csv` and `runs.csv`, [`summary`] an evaluation's `summary.json`, and
//! [`segments`] cuts a stage into the 5 m segments crash maps and exploration count in.

mod canvas;
mod charts;
mod colour;
mod crash_map;
pub mod font;
mod frames;
pub mod run;
pub mod segments;
pub mod summary;

use std::path::PathBuf;

pub use charts::{bar_chart, line_chart};
pub use crash_map::crash_map;
pub use frames::{contact_sheet, saliency_picture, RgbFrame, SheetCell};

/// What can go wrong reading a run's files or drawing a picture.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A CSV file without a column the picture needs.
    #[error("{path}: no column {column:?} in the header")]
    MissingColumn { path: PathBuf, column: String },
    /// A CSV line that does not parse; `line` counts from 1 (the header).
    #[error("{path}, line {line}: {message}")]
    Csv {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{path}: {message}")]
    Json { path: PathBuf, message: String },
    /// Nothing to draw, or data a picture cannot show (named in the message).
    #[error("{path}: {message}")]
    Data { path: PathBuf, message: String },
    /// plotters failed to draw or the PNG could not be encoded.
    #[error("drawing {path}: {message}")]
    Draw { path: PathBuf, message: String },
}

/// One line of a [`Chart`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    /// (x, low, high) band drawn translucent behind the line.
    pub band: Option<Vec<(f64, f64, f64)>>,
}

/// A line chart: its title, axis names (with units) and lines.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Chart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
}

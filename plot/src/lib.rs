//! Draws rally's pictures with plotters and an embedded font: training curves with bands, crash
//! maps, exploration, reward shapes, comparisons, saliency panels and contact sheets.
//!
//! Every picture is a PNG with a title, axes with units and a legend. Text uses DejaVu Sans,
//! compiled in ([`font`]), so nothing depends on the fonts of the machine. [`run_folder`]
//! draws a run folder's pictures from its records (read with `rally_records`), [`stage_map`] the
//! top-down map of a stage.

mod canvas;
mod charts;
mod colour;
mod crash_map;
pub mod font;
mod frames;
mod grouped_bars;
pub mod run_folder;
mod stage_curves;
pub mod stage_map;

use std::path::PathBuf;

pub use charts::{bar_chart, line_chart, panel_chart};
pub use crash_map::crash_map;
pub use frames::{contact_sheet, saliency_picture, RgbFrame, SheetCell};
pub use grouped_bars::grouped_bar_chart;
pub use run_folder::{draw_run_folder, Drawn};
pub use stage_curves::stage_curves;
pub use stage_map::{stage_facts, stage_map, StageFacts};

/// What can go wrong reading a run's files or drawing a picture.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A record of the run folder that cannot be read.
    #[error(transparent)]
    Records(#[from] rally_records::RecordsError),
    /// A stage the records name that cannot be loaded.
    #[error("cannot load stage {name:?}: {message}")]
    Stage { name: String, message: String },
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

//! The learner's figures, one table: [`METRICS`] lists every figure once, with its name (its
//! `metrics.csv` column), unit, precision, TensorBoard tag, where the status JSON has it and
//! how the status lines show it. `metrics.csv`'s columns, the learner's TensorBoard scalars,
//! `rally train`'s progress line and `rally monitor`'s lines are all made by walking it.
//!
//! It lives here, beside [`Status`], because its figures are the status's: the learner writes
//! its run folder from the status it publishes, and `rally monitor` formats the status it
//! receives. A new figure is a field of the status (where the learner computes it) and one
//! entry in [`METRICS`]; the tests check that the table and the status JSON agree.
//!
//! Not in the table: the breakdowns whose names are data (by stage, by worker, by drop reason:
//! `stages.csv`, TensorBoard's `stages/*`, `workers/*`, `exploration/<stage>`), listed in
//! [`NOT_METRICS`].

mod line;
mod table;
#[cfg(test)]
mod tests;

pub use line::{
    dropped_words, stages_part, status_line, status_lines, Line, Shown, StatusLegend, STATUS_LEGEND,
};
pub use rally_records::{Precision, Rolling};
pub use table::{METRICS, NOT_METRICS};

use crate::{DrivingFigures, LearningFigures, Status};

/// One figure and every way it is written.
#[derive(Clone, Copy)]
pub struct Metric {
    /// Its `metrics.csv` column and its name everywhere else; unique.
    pub name: &'static str,
    /// Its unit (`m`, `km/h`, `1/s`, `share` for 0 to 1, `count`, ...).
    pub unit: &'static str,
    /// How `metrics.csv` writes it.
    pub precision: Precision,
    /// Its TensorBoard scalar tag; none for counters and clocks that only grow.
    pub tensorboard: Option<&'static str>,
    /// Where the status JSON has it, as a dotted path (`learning.entropy`); a map or a list
    /// whose total or length is the figure is named whole (`dropped`). None: the figure comes
    /// from the learner's run folder, not its status.
    pub status: Option<&'static str>,
    /// How the status lines show it; none: not shown there.
    pub shown: Option<Shown>,
    /// `metrics.csv` writes 0 for an absent figure rather than leaving the cell empty: the
    /// columns readers of the oldest files need, and those that have always been written so.
    pub zero_when_absent: bool,
    /// The figure of a snapshot; None where there is none (no run finished, no gradient with
    /// learning stats applied in the interval, ...).
    pub value: fn(&Snapshot) -> Option<f64>,
}

impl Metric {
    /// A figure written to `metrics.csv` only; the other ways are added with the methods below.
    pub const fn new(
        name: &'static str,
        unit: &'static str,
        precision: Precision,
        value: fn(&Snapshot) -> Option<f64>,
    ) -> Metric {
        Metric {
            name,
            unit,
            precision,
            tensorboard: None,
            status: None,
            shown: None,
            zero_when_absent: false,
            value,
        }
    }

    pub const fn tensorboard(mut self, tag: &'static str) -> Metric {
        self.tensorboard = Some(tag);
        self
    }

    pub const fn status(mut self, path: &'static str) -> Metric {
        self.status = Some(path);
        self
    }

    pub const fn shown(mut self, shown: Shown) -> Metric {
        self.shown = Some(shown);
        self
    }

    pub const fn zero_when_absent(mut self) -> Metric {
        self.zero_when_absent = true;
        self
    }

    /// Its `metrics.csv` cell.
    pub fn cell(&self, snapshot: &Snapshot) -> String {
        match (self.value)(snapshot) {
            Some(value) => self.precision.format(value),
            None if self.zero_when_absent => self.precision.format(0.0),
            None => String::new(),
        }
    }
}

/// What the figures are read from: the learner's status, and the two figures only its run
/// folder knows (the runs it recorded).
#[derive(Debug, Clone, Copy)]
pub struct Snapshot<'a> {
    pub status: &'a Status,
    /// Over the runs of the last env steps (`rally_learner`'s runs.csv window).
    pub rolling: Option<Rolling>,
    /// The share of the stages driven so far, mean over the stages.
    pub exploration: Option<f64>,
}

impl<'a> Snapshot<'a> {
    /// A status as `rally monitor` receives it: no run-folder figures.
    pub fn of_status(status: &'a Status) -> Snapshot<'a> {
        Snapshot {
            status,
            rolling: None,
            exploration: None,
        }
    }

    /// A figure of the recent runs, where some finished.
    fn driving(&self, figure: fn(&DrivingFigures) -> f64) -> Option<f64> {
        let recent = &self.status.recent;
        (recent.runs > 0).then(|| figure(recent))
    }

    /// A rolling figure, where the window holds runs.
    fn rolling(&self, figure: fn(&Rolling) -> f64) -> Option<f64> {
        self.rolling.filter(|r| r.runs > 0).map(|r| figure(&r))
    }

    /// A learning diagnostic, where the interval's gradients carried them.
    fn learning(&self, figure: fn(&LearningFigures) -> Option<f64>) -> Option<f64> {
        self.status.learning.as_ref().and_then(figure)
    }

    /// A figure of the updates applied, where the interval applied some.
    fn applying(&self, figure: fn(&Status) -> f64) -> Option<f64> {
        (self.status.updates_per_s > 0.0).then(|| figure(self.status))
    }
}

/// `metrics.csv`'s header: the table's names in order.
pub fn csv_header(table: &[Metric]) -> Vec<&'static str> {
    table.iter().map(|m| m.name).collect()
}

/// One `metrics.csv` row: a cell per entry of the table.
pub fn csv_cells(table: &[Metric], snapshot: &Snapshot) -> Vec<String> {
    table.iter().map(|m| m.cell(snapshot)).collect()
}

/// The TensorBoard scalars of a snapshot: each figure with a tag that has a value.
pub fn tensorboard_scalars(table: &[Metric], snapshot: &Snapshot) -> Vec<(&'static str, f64)> {
    table
        .iter()
        .filter_map(|m| Some((m.tensorboard?, (m.value)(snapshot)?)))
        .collect()
}

//! The status lines, made from the table: `rally train`'s progress line and train.log's
//! ([`status_line`]), `rally monitor`'s lines ([`status_lines`]) and what their abbreviations
//! mean ([`STATUS_LEGEND`]). A figure is shown by giving its table entry a [`Shown`].

use super::{Metric, Precision, Snapshot, METRICS};
use crate::Status;
use std::collections::BTreeMap;
use std::fmt;

/// The lines may be no wider than a terminal's 80 columns.
pub const WIDTH: usize = 80;

/// Which status line shows a figure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Line {
    /// The one line: version, speed of training, the recent runs' figures.
    First,
    /// `rally monitor`'s second line: the learning diagnostics, rate, staleness, actors.
    Second,
}

/// How a status line shows a figure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shown {
    pub line: Line,
    /// Its place in the line (figures are written in this order, not the table's).
    pub order: u8,
    /// The text, `{}` where the value goes, with the separator before it (` | ` begins a
    /// group; a line's leading separator is dropped).
    pub text: &'static str,
    /// The text when the value is 1 (`1 run`), where it differs.
    pub one: Option<&'static str>,
    /// Fewer digits than `metrics.csv` writes: the line is read at a glance.
    pub precision: Precision,
    /// Shown as a percentage of a 0..1 share.
    pub percent: bool,
    /// What its abbreviation means, for [`STATUS_LEGEND`]; none for plain words.
    pub legend: Option<&'static str>,
}

impl Shown {
    pub const fn new(line: Line, order: u8, text: &'static str, precision: Precision) -> Shown {
        Shown {
            line,
            order,
            text,
            one: None,
            precision,
            percent: false,
            legend: None,
        }
    }

    pub const fn one(mut self, text: &'static str) -> Shown {
        self.one = Some(text);
        self
    }

    pub const fn percent(mut self) -> Shown {
        self.percent = true;
        self
    }

    pub const fn legend(mut self, legend: &'static str) -> Shown {
        self.legend = Some(legend);
        self
    }

    /// The figure's part of the line.
    fn write(&self, value: f64) -> String {
        let text = match self.one {
            Some(one) if value == 1.0 => one,
            _ => self.text,
        };
        let formatted = match self.percent {
            true => format!("{}%", self.precision.format(100.0 * value)),
            false => self.precision.format(value),
        };
        text.replacen("{}", &formatted, 1)
    }
}

/// The figures of `table` that `line` shows, in their order, with their parts written; an
/// absent figure (no run finished yet, no learning stats) is left out.
pub(super) fn line_of(table: &[Metric], line: Line, snapshot: &Snapshot) -> String {
    let mut parts: Vec<(u8, String)> = table
        .iter()
        .filter_map(|m| {
            let shown = m.shown.filter(|s| s.line == line)?;
            Some((shown.order, shown.write((m.value)(snapshot)?)))
        })
        .collect();
    parts.sort_by_key(|(order, _)| *order);
    let joined: String = parts.into_iter().map(|(_, part)| part).collect();
    joined.trim_start_matches(" | ").trim_start().to_string()
}

/// A status in one line of at most 80 columns (the progress bar's message, train.log's and
/// `rally monitor`'s first line): version, speed of training, the recent runs' figures.
pub fn status_line(status: &Status) -> String {
    line_of(METRICS, Line::First, &Snapshot::of_status(status))
}

/// The status as `rally monitor` prints it: [`status_line`], then (indented) the learning
/// diagnostics with the rate, staleness, actors and dropped gradients, and the figures by
/// stage where the runs drive several.
pub fn status_lines(status: &Status) -> Vec<String> {
    let second = line_of(METRICS, Line::Second, &Snapshot::of_status(status));
    let mut lines = vec![
        status_line(status),
        format!("  {second} | {}", dropped_words(&status.dropped)),
    ];
    let stages = stages_part(status);
    if !stages.is_empty() {
        lines.push(format!("  by stage: {stages}"));
    }
    lines
}

/// `coast 120 m 31 km/h, snow 60 m 20 km/h` where the runs drive several stages; empty else.
pub fn stages_part(status: &Status) -> String {
    if status.by_stage.len() < 2 {
        return String::new();
    }
    let stages: Vec<String> = status
        .by_stage
        .iter()
        .map(|(stage, f)| {
            format!(
                "{stage} {:.0} m {:.0} km/h",
                f.mean_distance_m, f.mean_speed_kmh
            )
        })
        .collect();
    stages.join(", ")
}

/// Dropped gradients in words: `no gradient dropped`, `3 gradients dropped (stale 2,
/// malformed 1)`.
pub fn dropped_words(dropped: &BTreeMap<String, u64>) -> String {
    let total: u64 = dropped.values().sum();
    let counted = match total {
        0 => return "no gradient dropped".into(),
        1 => "1 gradient dropped".to_string(),
        n => format!("{n} gradients dropped"),
    };
    let reasons: Vec<String> = dropped
        .iter()
        .filter(|(_, &n)| n > 0)
        .map(|(reason, n)| format!("{reason} {n}"))
        .collect();
    format!("{counted} ({})", reasons.join(", "))
}

/// The abbreviations of `table`'s shown figures, in the lines' order, joined by `; ` and
/// wrapped to 80 columns (the continuation lines indented by two).
pub(super) fn legend_of(table: &[Metric]) -> String {
    let mut shown: Vec<Shown> = table.iter().filter_map(|m| m.shown).collect();
    shown.sort_by_key(|s| (s.line, s.order));
    // An abbreviation stays on one line with its " = ": the spaces there do not break.
    const KEEP: char = '\u{a0}';
    let said: Vec<String> = shown
        .iter()
        .filter_map(|s| s.legend)
        .map(|l| l.replacen(" = ", &format!("{KEEP}={KEEP}"), 1))
        .collect();
    let mut lines = vec![String::new()];
    for word in said.join("; ").split(' ') {
        let line = lines.last_mut().expect("one line at least");
        if !line.trim().is_empty() && line.len() + 1 + word.len() > WIDTH {
            lines.push(format!("  {word}"));
        } else {
            if !line.is_empty() {
                line.push(' ');
            }
            line.push_str(word);
        }
    }
    lines.join("\n").replace(KEEP, " ")
}

/// What the status lines' abbreviations mean, said once (`rally monitor` and `rally train`
/// print it first): made from the table when printed (`{STATUS_LEGEND}`, `.to_string()`).
pub const STATUS_LEGEND: StatusLegend = StatusLegend;

/// [`STATUS_LEGEND`]'s type: the legend of [`METRICS`] as text.
#[derive(Debug, Clone, Copy)]
pub struct StatusLegend;

impl fmt::Display for StatusLegend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&legend_of(METRICS))
    }
}

//! `rally train`'s progress: a bar over the budget with the newest status line, the start and
//! evaluation lines printed above it.

use crate::say;
use indicatif::{ProgressBar, ProgressStyle};
use rally_bus::Status;
use rally_cluster::local::{status_line, Started, TrainObserver, STATUS_LEGEND};
use rally_cluster::TrainLimits;
use rally_evaluator::EvalStatus;
use std::time::{Duration, Instant};

/// The progress bar (or, hidden, a status line every 10 s): over the time budget when there
/// is one (with the time left), else over the step budget, else a spinner.
pub struct Progress {
    pub bar: ProgressBar,
    budget: Budget,
    last_line: Instant,
    /// The last evaluation's status (its best checkpoint is reported at the end).
    pub last_eval: Option<EvalStatus>,
}

/// What the bar counts.
enum Budget {
    /// Seconds of training (the status's `uptime_s`, the run's sessions together).
    Seconds(f64),
    Steps,
    None,
}

impl Progress {
    pub fn new(limits: &TrainLimits, earlier_s: f64, hidden: bool) -> Progress {
        let budget = match (limits.minutes, limits.steps) {
            (Some(minutes), _) => Budget::Seconds(minutes * 60.0),
            (None, Some(_)) => Budget::Steps,
            (None, None) => Budget::None,
        };
        let bar = if hidden {
            ProgressBar::hidden()
        } else {
            let (bar, template) = match (&budget, limits.steps) {
                (Budget::Seconds(total), _) => (
                    ProgressBar::new(total.round() as u64),
                    "[{elapsed_precise}] {bar:20} {prefix} | {wide_msg}",
                ),
                (_, Some(steps)) => (
                    ProgressBar::new(steps),
                    "[{elapsed_precise}] {bar:20} {human_pos}/{human_len} steps | {wide_msg}",
                ),
                _ => (
                    ProgressBar::new_spinner(),
                    "[{elapsed_precise}] {spinner} {human_pos} steps | {wide_msg}",
                ),
            };
            if let Ok(style) = ProgressStyle::with_template(template) {
                bar.set_style(style);
            }
            if let Budget::Seconds(total) = budget {
                bar.set_position(earlier_s as u64);
                bar.set_prefix(time_left(total - earlier_s));
            }
            bar.enable_steady_tick(Duration::from_millis(250));
            bar.set_message("waiting for the first status...");
            bar
        };
        Progress {
            bar,
            budget,
            last_line: Instant::now(),
            last_eval: None,
        }
    }
}

/// `12:34 left` (minutes and seconds; hours when there are any).
fn time_left(seconds: f64) -> String {
    let s = seconds.max(0.0).round() as u64;
    match s / 3600 {
        0 => format!("{}:{:02} left", s / 60, s % 60),
        h => format!("{h}:{:02}:{:02} left", s / 60 % 60, s % 60),
    }
}

impl TrainObserver for Progress {
    fn started(&mut self, started: &Started) {
        // Above the bar, which is already drawn.
        self.bar.suspend(|| {
            say!("training; run folder {}", started.run_dir.display());
            say!(
                "bus: learner at {0}; watch it with `rally monitor --run {1} --connect {0}`",
                started.learner_endpoint,
                started.run
            );
            // The status line's abbreviations, once.
            say!("{STATUS_LEGEND}");
        });
    }

    fn evaluated(&mut self, status: &EvalStatus) {
        self.bar.suspend(|| say!("{}", status.line()));
        self.last_eval = Some(status.clone());
    }

    fn final_evaluation(&mut self, stages: &str) {
        self.bar.suspend(|| {
            say!("budget spent; evaluating the last checkpoint on {stages} (Ctrl-C to skip)")
        });
    }

    fn status(&mut self, status: &Status) {
        match self.budget {
            Budget::Seconds(total) => {
                self.bar.set_position(status.uptime_s as u64);
                self.bar.set_prefix(time_left(total - status.uptime_s));
            }
            Budget::Steps | Budget::None => self.bar.set_position(status.env_steps),
        }
        self.bar.set_message(status_line(status));
        if self.bar.is_hidden() && self.last_line.elapsed() >= Duration::from_secs(10) {
            eprintln!("{} steps | {}", status.env_steps, status_line(status));
            self.last_line = Instant::now();
        }
    }
}

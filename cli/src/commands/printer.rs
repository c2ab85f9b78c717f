//! The console of `rally eval` and `rally experiment`: a study's lines on stdout and a progress
//! bar over each evaluation's runs.

use crate::say;
use indicatif::{ProgressBar, ProgressStyle};
use rally_records::EvalRun;
use rally_studies::experiment::Console;

/// Prints a study's lines and draws a progress bar over each evaluation's runs.
#[derive(Default)]
pub struct Printer {
    bar: Option<ProgressBar>,
    total_m: f64,
}

impl Console for Printer {
    fn line(&mut self, text: &str) {
        match &self.bar {
            Some(bar) => bar.suspend(|| say!("{text}")),
            None => say!("{text}"),
        }
    }

    fn eval_started(&mut self, runs: usize) {
        let bar = ProgressBar::new(runs as u64);
        if let Ok(style) =
            ProgressStyle::with_template("[{elapsed_precise}] {bar:25} {pos}/{len} runs | {msg}")
        {
            bar.set_style(style);
        }
        // A run can take minutes of wall time: the clock keeps moving between runs.
        bar.enable_steady_tick(std::time::Duration::from_millis(500));
        bar.set_message("driving the first run");
        self.bar = Some(bar);
        self.total_m = 0.0;
    }

    fn eval_run(&mut self, run: &EvalRun) {
        self.total_m += run.distance_m;
        if let Some(bar) = &self.bar {
            bar.inc(1);
            bar.set_message(format!(
                "last: {:.0} m, {:.1} km/h, {} ({:.2} km in all)",
                run.distance_m,
                run.avg_speed_kmh,
                run.end_reason,
                self.total_m / 1000.0
            ));
        }
    }

    fn eval_finished(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
    }
}

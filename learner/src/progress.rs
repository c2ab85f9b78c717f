//! What the learner counts for its status: this process's totals, the last interval's figures
//! (throughput, staleness, the learning diagnostics) and the recent finished runs.

use crate::gradients::Applied;
use crate::trainer::Trainer;
use rally_bus::{DrivingFigures, LearningFigures, LearningSums, RunStats, WorkerLearning};
use rally_records::stage_group;
use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

/// The last finished runs reported on the bus, all together and by stage.
pub struct RecentRuns {
    runs: VecDeque<RunStats>,
    /// Runs not yet written to runs.csv.
    pending: Vec<RunStats>,
    capacity: usize,
    total: u64,
    /// The last `capacity` runs of each stage (generated ones as one family), with the count.
    by_stage: BTreeMap<String, (VecDeque<RunStats>, u64)>,
}

impl RecentRuns {
    pub fn new(capacity: usize) -> RecentRuns {
        RecentRuns {
            runs: VecDeque::with_capacity(capacity),
            pending: Vec::new(),
            capacity,
            total: 0,
            by_stage: BTreeMap::new(),
        }
    }

    pub fn push(&mut self, run: RunStats) {
        if self.runs.len() == self.capacity {
            self.runs.pop_front();
        }
        let (stage, total) = self
            .by_stage
            .entry(stage_group(&run.stage).to_string())
            .or_default();
        if stage.len() == self.capacity {
            stage.pop_front();
        }
        stage.push_back(run.clone());
        *total += 1;
        self.runs.push_back(run.clone());
        self.pending.push(run);
        self.total += 1;
    }

    /// The runs that arrived since the last call.
    pub fn take_pending(&mut self) -> Vec<RunStats> {
        std::mem::take(&mut self.pending)
    }

    pub fn figures(&self) -> DrivingFigures {
        DrivingFigures::from_runs(&self.runs, self.total)
    }

    /// The figures of each stage's last runs.
    pub fn figures_by_stage(&self) -> BTreeMap<String, DrivingFigures> {
        self.by_stage
            .iter()
            .map(|(stage, (runs, total))| (stage.clone(), DrivingFigures::from_runs(runs, *total)))
            .collect()
    }
}

/// This learner process's totals.
#[derive(Debug, Default)]
pub struct Totals {
    pub updates_applied: u64,
    pub gradients_received: u64,
    pub applied_by_worker: BTreeMap<String, u64>,
}

/// Counters over one status interval.
pub struct Window {
    started: Instant,
    version: u64,
    pub applied: u64,
    pub bytes: u64,
    /// The staleness of each applied gradient (for the mean, the max and TensorBoard's
    /// histogram).
    pub stalenesses: Vec<u64>,
    learning: LearningSums,
    by_worker: BTreeMap<String, WorkerWindow>,
    /// The applied updates' parameter steps: sum and max of their norms, how many capped.
    step_norm_sum: f64,
    step_norm_max: f64,
    steps_capped: u64,
}

#[derive(Default)]
struct WorkerWindow {
    learning: LearningSums,
    applied: u64,
    staleness_sum: u64,
}

/// How far back the status's env steps a second look.
pub const STEP_RATE_SPAN: Duration = Duration::from_secs(30);

/// Env steps a second over the last [`STEP_RATE_SPAN`] of status samples. The learner counts a
/// message's env steps when it applies it, and with one update per several seconds (hosts'
/// own steps, sums of many messages) a rate over one status interval reads 0 in most of them.
pub struct StepRate {
    /// (when, env steps then), oldest first; the first is the newest at least a span old.
    samples: VecDeque<(Instant, u64)>,
    rate: f64,
}

impl StepRate {
    pub fn new(now: Instant, env_steps: u64) -> StepRate {
        StepRate {
            samples: VecDeque::from([(now, env_steps)]),
            rate: 0.0,
        }
    }

    /// Records the env steps at `now` and returns the rate since the oldest sample kept.
    pub fn sample(&mut self, now: Instant, env_steps: u64) -> f64 {
        self.samples.push_back((now, env_steps));
        while self.samples.len() > 2
            && now.saturating_duration_since(self.samples[1].0) >= STEP_RATE_SPAN
        {
            self.samples.pop_front();
        }
        let (then, steps_then) = self.samples[0];
        let seconds = now.saturating_duration_since(then).as_secs_f64();
        self.rate = if seconds > 0.0 {
            env_steps.saturating_sub(steps_then) as f64 / seconds
        } else {
            0.0
        };
        self.rate
    }

    /// The rate at the last sample.
    pub fn per_second(&self) -> f64 {
        self.rate
    }
}

/// The interval's rates.
pub struct Rates {
    pub updates_per_s: f64,
    pub bytes_per_update: f64,
    pub mean_staleness: f64,
    pub max_staleness: u64,
    pub update_norm_mean: f64,
    pub update_norm_max: f64,
    pub update_capped_share: f64,
}

impl Window {
    pub fn new(trainer: &Trainer) -> Window {
        Window {
            started: Instant::now(),
            version: trainer.version(),
            applied: 0,
            bytes: 0,
            stalenesses: Vec::new(),
            learning: LearningSums::default(),
            by_worker: BTreeMap::new(),
            step_norm_sum: 0.0,
            step_norm_max: 0.0,
            steps_capped: 0,
        }
    }

    /// One applied gradient of `worker` (`<actor>/<worker>`).
    pub fn applied(&mut self, worker: &str, applied: &Applied) {
        self.applied += 1;
        self.stalenesses.push(applied.staleness);
        self.learning.add(&applied.message);
        self.step_norm_sum += applied.step.norm;
        self.step_norm_max = self.step_norm_max.max(applied.step.norm);
        self.steps_capped += u64::from(applied.step.capped());
        let mine = self.by_worker.entry(worker.to_string()).or_default();
        mine.applied += 1;
        mine.staleness_sum += applied.staleness;
        mine.learning.add(&applied.message);
    }

    pub fn rates(&self, trainer: &Trainer) -> Rates {
        let seconds = self.started.elapsed().as_secs_f64().max(1e-9);
        let per_update = |total: u64| {
            if self.applied == 0 {
                0.0
            } else {
                total as f64 / self.applied as f64
            }
        };
        Rates {
            updates_per_s: trainer.version().saturating_sub(self.version) as f64 / seconds,
            bytes_per_update: per_update(self.bytes),
            mean_staleness: per_update(self.stalenesses.iter().sum()),
            max_staleness: self.stalenesses.iter().copied().max().unwrap_or(0),
            update_norm_mean: self.step_norm_sum / self.applied.max(1) as f64,
            update_norm_max: self.step_norm_max,
            update_capped_share: self.steps_capped as f64 / self.applied.max(1) as f64,
        }
    }

    /// The learning diagnostics of the interval (`classes`: see [`LearningSums::figures`]).
    pub fn learning(&self, classes: Option<usize>) -> Option<LearningFigures> {
        self.learning.figures(classes)
    }

    pub fn by_worker(&self, classes: Option<usize>) -> BTreeMap<String, WorkerLearning> {
        self.by_worker
            .iter()
            .map(|(name, w)| {
                let figures = w.learning.figures(classes);
                let learning = WorkerLearning {
                    updates: w.applied,
                    mean_staleness: w.staleness_sum as f64 / w.applied.max(1) as f64,
                    entropy_rel: figures.as_ref().and_then(|f| f.entropy_rel),
                    grad_norm_mean: figures.map(|f| f.grad_norm_mean),
                };
                (name.clone(), learning)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_figures_by_stage_add_up_to_the_total() {
        let mut recent = RecentRuns::new(2);
        for (stage, distance_m) in [
            ("coast", 10.0),
            ("snow", 30.0),
            ("coast", 20.0),
            ("coast", 40.0),
        ] {
            recent.push(RunStats {
                stage: stage.into(),
                distance_m,
                steps: 10,
                ..Default::default()
            });
        }
        let by_stage = recent.figures_by_stage();
        assert_eq!(
            by_stage["coast"].runs_total + by_stage["snow"].runs_total,
            4
        );
        // Each stage keeps its own last 2 runs, whatever the other stages did.
        assert_eq!(by_stage["coast"].runs, 2);
        assert!((by_stage["coast"].mean_distance_m - 30.0).abs() < 1e-9);
        assert!((by_stage["snow"].mean_distance_m - 30.0).abs() < 1e-9);
    }

    #[test]
    fn the_step_rate_spans_the_seconds_between_sparse_updates() {
        // One update of 1,920 env steps every 10 s, a status every second: the rate over one
        // interval would be 0 nine times in ten.
        let start = Instant::now();
        let mut rate = StepRate::new(start, 0);
        let mut env_steps = 0;
        let mut readings = Vec::new();
        for second in 1..=120u64 {
            if second % 10 == 0 {
                env_steps += 1920;
            }
            readings.push(rate.sample(start + Duration::from_secs(second), env_steps));
        }
        // From the first full span on, every reading is the true 192 a second.
        let span = STEP_RATE_SPAN.as_secs() as usize;
        for (index, reading) in readings.iter().enumerate().skip(span - 1) {
            assert!((reading - 192.0).abs() < 1e-9, "{} s: {reading}", index + 1);
        }
        assert_eq!(rate.per_second(), readings[119]);
    }

    #[test]
    fn a_steady_step_rate_is_read_as_it_is() {
        let start = Instant::now();
        let mut rate = StepRate::new(start, 5_000);
        let mut last = 0.0;
        for second in 1..=90u64 {
            last = rate.sample(start + Duration::from_secs(second), 5_000 + 150 * second);
        }
        assert!((last - 150.0).abs() < 1e-9, "{last}");
        // No env steps for a span: the rate falls to 0.
        for second in 91..=125u64 {
            last = rate.sample(start + Duration::from_secs(second), 5_000 + 150 * 90);
        }
        assert_eq!(last, 0.0);
    }
}

//! One evaluation: the configured runs of every stage with one network, in this thread, resting
//! between runs so that it takes at most its share of a core, and stopping between decisions
//! when told to. The first held-out run's frames can be kept for a video.

use crate::config::{EvaluatorConfig, StageGroup};
use crate::EvaluatorError;
use rally_agent::{ActorCritic, Sampling};
use rally_game_bridge::ResetTo;
use rally_records::{EvalFigures, EvalRun, RunEnd, StageSegments};
use rally_runner::{Episode, RunnerConfig};
use rally_sim::Stage;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio_util::sync::CancellationToken;

/// A stage loaded once for every evaluation of the run.
pub struct EvalStage {
    pub name: String,
    pub group: StageGroup,
    pub stage: Arc<Stage>,
}

impl EvalStage {
    /// Loads every stage, or names the one that does not load.
    pub fn load_all(stages: &[(String, StageGroup)]) -> Result<Vec<EvalStage>, EvaluatorError> {
        stages
            .iter()
            .map(|(name, group)| {
                let stage = Stage::load(name).map_err(|err| {
                    EvaluatorError::Config(format!("evaluator stage {name:?}: {err}"))
                })?;
                Ok(EvalStage {
                    name: name.clone(),
                    group: *group,
                    stage: Arc::new(stage),
                })
            })
            .collect()
    }
}

/// What one stage's runs gave.
#[derive(Debug, Clone)]
pub struct StageResult {
    pub stage: String,
    pub group: StageGroup,
    pub figures: EvalFigures,
    /// Runs per end reason ([`RunEnd`] names).
    pub ends: BTreeMap<String, usize>,
}

impl StageResult {
    /// The share of the runs that ended for `end`.
    pub fn share(&self, end: RunEnd) -> f64 {
        let n = self.ends.get(&end.to_string()).copied().unwrap_or(0);
        n as f64 / self.figures.runs.max(1) as f64
    }
}

/// An RGB8 frame of the recorded run.
pub type Frame = Vec<u8>;

/// What one evaluation gave: every stage's figures, and the recorded frames.
#[derive(Debug, Clone)]
pub struct RoundResult {
    pub stages: Vec<StageResult>,
    pub video: Vec<Frame>,
    /// Game frames per decision (each video frame's).
    pub action_repeat: u32,
    /// Seconds it took, rests included.
    pub seconds: f64,
    /// Seconds it worked (the CPU share's numerator).
    pub busy_seconds: f64,
}

impl RoundResult {
    /// The mean over a group's stages of their mean distance per run (None without any).
    pub fn group_distance_m(&self, group: StageGroup) -> Option<f64> {
        let of_group: Vec<f64> = self
            .stages
            .iter()
            .filter(|s| s.group == group)
            .map(|s| s.figures.mean_distance_m)
            .collect();
        (!of_group.is_empty()).then(|| of_group.iter().sum::<f64>() / of_group.len() as f64)
    }

    /// What the best checkpoint is chosen by: the held-out mean, else the training mean.
    pub fn score_m(&self) -> f64 {
        self.group_distance_m(StageGroup::HeldOut)
            .or_else(|| self.group_distance_m(StageGroup::Training))
            .unwrap_or(0.0)
    }
}

/// Keeps busy time under a share of the wall time by resting after each piece of work.
struct Throttle {
    share: f64,
    started: Instant,
    busy: Duration,
    since: Instant,
}

impl Throttle {
    fn new(share: f64) -> Throttle {
        let now = Instant::now();
        Throttle {
            share,
            started: now,
            busy: Duration::ZERO,
            since: now,
        }
    }

    /// Counts the work since the last rest, then rests (in short naps, to hear `stop`) until
    /// busy time is `share` of the time since the start.
    fn rest(&mut self, stop: &CancellationToken) {
        self.busy += self.since.elapsed();
        let due = self.busy.div_f64(self.share);
        while !stop.is_cancelled() {
            let spent = self.started.elapsed();
            if spent >= due {
                break;
            }
            std::thread::sleep((due - spent).min(Duration::from_millis(100)));
        }
        self.since = Instant::now();
    }
}

/// Drives the evaluation of `model` on `stages`; `None` when `stop` was cancelled first.
pub fn evaluate(
    model: &ActorCritic,
    stages: &[EvalStage],
    config: &EvaluatorConfig,
    action_repeat: u32,
    stop: &CancellationToken,
) -> Result<Option<RoundResult>, EvaluatorError> {
    let started = Instant::now();
    let mut throttle = Throttle::new(config.cpu_share);
    let mut video = Vec::new();
    let mut results = Vec::with_capacity(stages.len());
    let sampling = if config.greedy {
        Sampling::Greedy
    } else {
        Sampling::Sample
    };
    for (i, stage) in stages.iter().enumerate() {
        let record = i == 0 && stage.group == StageGroup::HeldOut;
        let game = rally_eval::local_game(model, stage.stage.clone(), config.seed)?;
        let runner = RunnerConfig {
            action_repeat,
            reward: None,
            max_frames_per_run: config.max_frames,
            ..RunnerConfig::default()
        };
        let at = ResetTo::RandomCheckpoint;
        let mut episode = Episode::start(game, runner, model, at)?;
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let mut runs: Vec<EvalRun> = Vec::with_capacity(config.runs);
        let mut segments = StageSegments::new(stage.stage.length_m());
        for run in 0..config.runs {
            if run > 0 {
                episode.reset(at)?;
            }
            let finished = loop {
                if stop.is_cancelled() {
                    return Ok(None);
                }
                let decision = episode.decide(model, sampling, &mut rng)?;
                if record && run == 0 && video.len() < config.video_decisions {
                    video.push(episode.frame().image.clone());
                }
                if let Some(finished) = decision.finished {
                    break finished;
                }
            };
            let record = finished.to_eval_run(run);
            segments.add_span(record.start_m, record.end_m);
            if record.crashed {
                segments.add_crash(record.end_m);
            }
            runs.push(record);
            throttle.rest(stop);
        }
        let mut ends = BTreeMap::new();
        for run in &runs {
            *ends.entry(run.end_reason.clone()).or_insert(0) += 1;
        }
        results.push(StageResult {
            stage: stage.name.clone(),
            group: stage.group,
            figures: EvalFigures::from_runs(&runs, &segments),
            ends,
        });
    }
    Ok(Some(RoundResult {
        stages: results,
        video,
        action_repeat,
        seconds: started.elapsed().as_secs_f64(),
        busy_seconds: throttle.busy.as_secs_f64(),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_throttle_rests_so_busy_time_is_its_share() {
        let stop = CancellationToken::new();
        let mut throttle = Throttle::new(0.5);
        let work = Instant::now();
        while work.elapsed() < Duration::from_millis(40) {}
        throttle.rest(&stop);
        let total = throttle.started.elapsed();
        // 40 ms of work at half a core: at least 80 ms in all.
        assert!(total >= Duration::from_millis(80), "{total:?}");
    }
}

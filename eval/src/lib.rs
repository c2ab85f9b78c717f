//! Evaluates a driving policy on a stage: runs of the game in-process, then the paper's figures
//! (speed, distance per run, hits per km), crashes per 5 m segment and stage exploration.
//!
//! [`evaluate`] drives [`EvalConfig::runs`] runs of one stage with one network; its
//! [`EvalReport`] (the records crate's summary) holds every run and the figures, and writes
//! them as CSV and JSON. [`evaluate_expert`] drives the same runs with the expert driver
//! instead: the ceiling a policy's figures are read against. [`evaluate_on_game`] drives the
//! runs on a game server instead (`rally eval --game`), any game of the protocol.

mod expert;
mod remote;

pub use expert::{evaluate_expert, EXPERT_MODEL};
pub use remote::{evaluate_on_game, GameEval};

use rally_agent::{ActorCritic, AgentError, Sampling};
use rally_game_bridge::{Environment, LocalGame, LocalOptions, ResetTo};
use rally_records::{EvalFigures, EvalRun, EvalSummary, StageSegments};
use rally_runner::{Episode, RunnerConfig, RunnerError};
use rally_sim::controls::Controls;
use rally_sim::{SimError, Stage, Telemetry};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

/// What stops an evaluation.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("policy: {0}")]
    Agent(#[from] AgentError),
    #[error("game: {0}")]
    Sim(#[from] SimError),
    #[error(transparent)]
    Runner(#[from] RunnerError),
    #[error("evaluation config: {0}")]
    Config(String),
    /// A game server that could not be reached or driven.
    #[error("game server {addr}: {source}")]
    GameServer {
        addr: String,
        #[source]
        source: RunnerError,
    },
}

/// A cap on the car's speed, applied to the policy's controls (the paper's Fig. 7a study).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SpeedLimit {
    #[default]
    None,
    /// One cap for the whole stage, km/h.
    Kmh(f32),
    /// Each section's design speed (AASHTO, from curvature, banking and grip).
    Design,
}

/// Above the cap the gas is cut; this far above it the brakes come on too (downhill).
const LIMIT_BRAKE_MARGIN_KMH: f32 = 5.0;

impl SpeedLimit {
    /// The cap at this point of the stage, km/h, if any.
    pub fn cap_kmh(self, telemetry: &Telemetry) -> Option<f32> {
        match self {
            SpeedLimit::None => None,
            SpeedLimit::Kmh(kmh) => Some(kmh),
            SpeedLimit::Design => Some(telemetry.design_speed_kmh),
        }
    }

    /// The controls the car gets: the policy's, with gas cut (and brakes on) over the cap.
    pub fn apply(self, controls: Controls, telemetry: &Telemetry) -> Controls {
        let Some(cap) = self.cap_kmh(telemetry) else {
            return controls;
        };
        let kmh = telemetry.speed_mps * 3.6;
        let mut limited = controls;
        if kmh > cap {
            limited.gas = 0.0;
        }
        if kmh > cap + LIMIT_BRAKE_MARGIN_KMH {
            limited.brake = 1.0;
        }
        limited
    }
}

impl FromStr for SpeedLimit {
    type Err = EvalError;

    /// `none`, `design`, or a speed in km/h.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "none" => Ok(SpeedLimit::None),
            "design" => Ok(SpeedLimit::Design),
            _ => match s.parse::<f32>() {
                Ok(kmh) if kmh.is_finite() && kmh > 0.0 => Ok(SpeedLimit::Kmh(kmh)),
                _ => Err(EvalError::Config(format!(
                    "speed limit {s:?}: expected `none`, `design` or a positive number of km/h"
                ))),
            },
        }
    }
}

impl fmt::Display for SpeedLimit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SpeedLimit::None => f.write_str("none"),
            SpeedLimit::Kmh(kmh) => write!(f, "{kmh}"),
            SpeedLimit::Design => f.write_str("design"),
        }
    }
}

/// Where each evaluation run starts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EvalStart {
    /// The start line: the figures of a whole stage, as a driver would run it.
    #[default]
    Start,
    /// A random checkpoint (seeded): covers the whole stage in fewer steps.
    Random,
}

/// How to evaluate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalConfig {
    pub runs: usize,
    pub start: EvalStart,
    /// Seeds the game (random starts) and the policy's sampling.
    pub seed: u64,
    pub speed_limit: SpeedLimit,
    pub sampling: Sampling,
    /// A run stops (`step_limit`, not a crash) after this many game frames; 0: only the game's
    /// own time limit. Summaries written before the rename say `max_steps_per_run`.
    #[serde(alias = "max_steps_per_run")]
    pub max_frames_per_run: u32,
    /// Game frames each action is held for: the value the policy was trained with.
    pub action_repeat: u32,
}

impl Default for EvalConfig {
    /// The protocol of every figure in the docs: 20 runs from seeded random checkpoints (the
    /// whole stage, not only its first km), at most 3000 frames (100 s) each, seed 1.
    fn default() -> Self {
        EvalConfig {
            runs: 20,
            start: EvalStart::Random,
            seed: 1,
            speed_limit: SpeedLimit::None,
            // As in training: A3C's policy is stochastic, and an argmax policy can lock into
            // one class (an untrained one does).
            sampling: Sampling::Sample,
            max_frames_per_run: 3000,
            action_repeat: 4,
        }
    }
}

impl EvalConfig {
    /// The protocol in words, for an evaluation's header: runs, starts, frame cap, seed,
    /// sampling, speed limit.
    pub fn protocol(&self) -> String {
        let start = match self.start {
            EvalStart::Start => "from the start line",
            EvalStart::Random => "from random checkpoints",
        };
        let cap = match self.max_frames_per_run {
            0 => "no frame cap (the game's 20-minute limit)".to_string(),
            frames => format!("at most {frames} frames each"),
        };
        let sampling = match self.sampling {
            Sampling::Sample => "actions sampled from the policy",
            Sampling::Greedy => "greedy actions",
        };
        let runs = match self.runs {
            1 => "1 run".to_string(),
            n => format!("{n} runs"),
        };
        let limit = match self.speed_limit {
            SpeedLimit::None => String::new(),
            limit => format!(", speed limit {limit}"),
        };
        format!(
            "{runs} {start}, {cap}, seed {}, {sampling}{limit}",
            self.seed
        )
    }
}

/// Everything an evaluation found: `summary.json` with this crate's configuration.
pub type EvalReport = EvalSummary<EvalConfig>;

/// Drives `config.runs` runs of `stage` with `model`; `on_run` sees each run as it ends.
pub fn evaluate(
    model: &ActorCritic,
    stage: Arc<Stage>,
    config: &EvalConfig,
    mut on_run: impl FnMut(&EvalRun),
) -> Result<EvalReport, EvalError> {
    check(config)?;
    let mut game = local_game(model, stage.clone(), config.seed)?;
    let limit = config.speed_limit;
    if limit != SpeedLimit::None {
        // The limiter acts on every frame, on the speed of that frame.
        game = game.with_control_filter(Box::new(move |controls, telemetry| {
            limit.apply(controls, telemetry)
        }));
    }
    let runner = RunnerConfig {
        action_repeat: config.action_repeat,
        reward: None,
        max_frames_per_run: config.max_frames_per_run,
        ..RunnerConfig::default()
    };
    let at = match config.start {
        EvalStart::Start => ResetTo::Start,
        EvalStart::Random => ResetTo::RandomCheckpoint,
    };
    let mut episode = Episode::start(game, runner, model, at)?;
    let mut log = RunLog::new(stage.length_m(), config.runs);
    log.drive(&mut episode, model, config, at, false, &mut on_run)?;
    Ok(log.into_report(stage.name(), model.id(), config))
}

/// Rally's game of `stage` in this process, rendering at `model`'s image size, seeded.
pub fn local_game(
    model: &ActorCritic,
    stage: Arc<Stage>,
    seed: u64,
) -> Result<LocalGame, RunnerError> {
    let model_cfg = model.config();
    let options = LocalOptions {
        image_width: model_cfg.image_width as u32,
        image_height: model_cfg.image_height as u32,
        seed,
        ..LocalOptions::default()
    };
    LocalGame::new(stage, &options).map_err(RunnerError::from)
}

/// Checks what every evaluation needs of its configuration.
fn check(config: &EvalConfig) -> Result<(), EvalError> {
    if config.runs == 0 {
        return Err(EvalError::Config("runs must be at least 1".into()));
    }
    if config.action_repeat == 0 {
        return Err(EvalError::Config("action_repeat must be at least 1".into()));
    }
    Ok(())
}

/// An evaluation's runs as they end and the stage's 5 m segments they drove and crashed in:
/// one bookkeeping for a policy's evaluation and the expert's, so both report alike.
struct RunLog {
    runs: Vec<EvalRun>,
    segments: StageSegments,
}

impl RunLog {
    /// The log of `runs` runs on a stage `length_m` long (0 where it is not known).
    fn new(length_m: f64, runs: usize) -> Self {
        RunLog {
            runs: Vec::with_capacity(runs),
            segments: StageSegments::new(length_m),
        }
    }

    /// Drives `config.runs` runs of `episode` (started; each later run reset to `at`) with
    /// `model` and records each as it ends, with its return when `returns`: the evaluation's
    /// one loop, whatever the game.
    fn drive<E: Environment>(
        &mut self,
        episode: &mut Episode<E>,
        model: &ActorCritic,
        config: &EvalConfig,
        at: ResetTo,
        returns: bool,
        on_run: &mut impl FnMut(&EvalRun),
    ) -> Result<(), RunnerError> {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        for run in 0..config.runs {
            if run > 0 {
                episode.reset(at)?;
            }
            let finished = loop {
                if let Some(finished) = episode.decide(model, config.sampling, &mut rng)?.finished {
                    break finished;
                }
            };
            let mut record = finished.to_eval_run(run);
            if returns {
                record.total_reward = Some(finished.total_reward);
            }
            self.add(record, on_run);
        }
        Ok(())
    }

    /// Records a run that ended; `on_run` sees it.
    fn add(&mut self, record: EvalRun, on_run: &mut impl FnMut(&EvalRun)) {
        self.segments.add_span(record.start_m, record.end_m);
        if record.crashed {
            self.segments.add_crash(record.end_m);
        }
        on_run(&record);
        self.runs.push(record);
    }

    /// The report of the runs of `model` (a name) on `stage` under `config`.
    fn into_report(self, stage: &str, model: String, config: &EvalConfig) -> EvalReport {
        EvalReport {
            stage: stage.to_string(),
            model,
            config: config.clone(),
            figures: EvalFigures::from_runs(&self.runs, &self.segments),
            runs: self.runs,
            segments: self.segments,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn telemetry(speed_kmh: f32, design_kmh: f32) -> Telemetry {
        Telemetry {
            speed_mps: speed_kmh / 3.6,
            heading_error_rad: 0.0,
            lateral_offset_m: 0.0,
            road_width_m: 8.0,
            distance_m: 0.0,
            hits: 0,
            hit_this_frame: false,
            surface: rally_sim::world::Surface::Tarmac,
            position: Default::default(),
            heading_rad: 0.0,
            on_road: true,
            checkpoint: 0,
            curvature_per_m: 0.0,
            design_speed_kmh: design_kmh,
            slip_angle_rad: 0.0,
            gear: 1,
            engine_rpm: 0.0,
            time_s: 0.0,
        }
    }

    #[test]
    fn speed_limit_cuts_gas_over_the_cap_and_brakes_well_over_it() {
        let full = Controls::new(0.3, 1.0, 0.0, 0.0);
        let limit = SpeedLimit::Kmh(50.0);
        assert_eq!(limit.apply(full, &telemetry(40.0, 0.0)), full);
        let over = limit.apply(full, &telemetry(52.0, 0.0));
        assert_eq!((over.gas, over.brake, over.steering), (0.0, 0.0, 0.3));
        let well_over = limit.apply(full, &telemetry(60.0, 0.0));
        assert_eq!((well_over.gas, well_over.brake), (0.0, 1.0));
        let design = SpeedLimit::Design.apply(full, &telemetry(60.0, 80.0));
        assert_eq!(design, full, "under the section's design speed");
        assert_eq!(SpeedLimit::None.apply(full, &telemetry(300.0, 1.0)), full);
    }

    #[test]
    fn the_default_protocol_is_the_docs_one_and_says_so() {
        let config = EvalConfig::default();
        assert_eq!(
            (
                config.runs,
                config.start,
                config.seed,
                config.max_frames_per_run
            ),
            (20, EvalStart::Random, 1, 3000)
        );
        assert_eq!(
            config.protocol(),
            "20 runs from random checkpoints, at most 3000 frames each, seed 1, actions sampled from the policy"
        );
        let old: EvalConfig = serde_json::from_str(
            r#"{"runs":1,"start":"start","seed":0,"speed_limit":"none","sampling":"greedy","max_steps_per_run":0,"action_repeat":4}"#,
        )
        .unwrap();
        assert_eq!(old.max_frames_per_run, 0);
        assert!(old
            .protocol()
            .starts_with("1 run from the start line, no frame cap"));
    }

    #[test]
    fn speed_limit_parses_and_names_bad_input() {
        assert_eq!("none".parse::<SpeedLimit>().unwrap(), SpeedLimit::None);
        assert_eq!("design".parse::<SpeedLimit>().unwrap(), SpeedLimit::Design);
        assert_eq!("60".parse::<SpeedLimit>().unwrap(), SpeedLimit::Kmh(60.0));
        for bad in ["-5", "0", "fast", "NaN"] {
            let err = bad.parse::<SpeedLimit>().unwrap_err().to_string();
            assert!(err.contains(bad), "{err}");
        }
    }
}

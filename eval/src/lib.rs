//! Evaluates a driving policy on a stage: runs of the game in-process, then the paper's figures
//! (speed, distance per run, hits per km), crashes per 5 m segment and stage exploration.
//!
//! [`evaluate`] drives [`EvalConfig::runs`] runs of one stage with one network; [`EvalReport`]
//! holds every run and the figures, and writes them as CSV and JSON.

pub mod segments;

pub use segments::{StageSegments, SEGMENT_M};

use rally_agent::{Action, ActorCritic, AgentError, PolicyInput, Sampling};
use rally_sim::controls::{control_class, Controls};
use rally_sim::{EndReason, Game, GameConfig, ResetPosition, SimError, Stage, Telemetry};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;
use std::str::FromStr;
use std::sync::Arc;

/// What stops an evaluation.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("policy: {0}")]
    Agent(#[from] AgentError),
    #[error("game: {0}")]
    Sim(#[from] SimError),
    #[error("evaluation config: {0}")]
    Config(String),
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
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
    /// A run stops (not a crash) after this many game frames; 0: only the game's own time limit.
    pub max_steps_per_run: u32,
    /// Game frames each action is held for: the value the policy was trained with.
    pub action_repeat: u32,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            runs: 10,
            start: EvalStart::Start,
            seed: 0,
            speed_limit: SpeedLimit::None,
            // As in training: A3C's policy is stochastic, and an argmax policy can lock into
            // one class (an untrained one does).
            sampling: Sampling::Sample,
            max_steps_per_run: 0,
            action_repeat: 4,
        }
    }
}

/// One evaluation run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    pub run: usize,
    pub start_m: f64,
    pub end_m: f64,
    /// Progress along the stage, m (0 for a car that went backwards).
    pub distance_m: f64,
    /// Game frames (30 per second).
    pub steps: u32,
    pub time_s: f64,
    /// Time average of the speed, km/h.
    pub avg_speed_kmh: f64,
    pub max_speed_kmh: f64,
    pub hits: u32,
    /// `finished`, `stuck`, `wrong_way`, `off_road`, `time_limit` or `step_limit`.
    pub end_reason: String,
    /// Whether the car ended the run (stuck, wrong way, off road) rather than the finish or a clock.
    pub crashed: bool,
    pub end_x_m: f64,
    pub end_y_m: f64,
}

/// The paper's figures over a set of runs.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Figures {
    pub runs: usize,
    pub total_km: f64,
    pub mean_distance_m: f64,
    pub std_distance_m: f64,
    /// Time average of the speed over all steps of all runs, km/h.
    pub mean_speed_kmh: f64,
    pub hits: u64,
    /// Hits per km driven; `None` when nothing was driven.
    pub hits_per_km: Option<f64>,
    pub crashes: u64,
    pub finished: usize,
    /// Share of the stage driven by at least one run, 0 to 1.
    pub exploration: f64,
}

impl Figures {
    pub fn from_runs(runs: &[RunRecord], segments: &StageSegments) -> Figures {
        let n = runs.len();
        let total_m: f64 = runs.iter().map(|r| r.distance_m).sum();
        let mean = if n == 0 { 0.0 } else { total_m / n as f64 };
        let var = if n == 0 {
            0.0
        } else {
            runs.iter()
                .map(|r| (r.distance_m - mean).powi(2))
                .sum::<f64>()
                / n as f64
        };
        let steps: u64 = runs.iter().map(|r| u64::from(r.steps)).sum();
        let speed_steps: f64 = runs
            .iter()
            .map(|r| r.avg_speed_kmh * f64::from(r.steps))
            .sum();
        let hits: u64 = runs.iter().map(|r| u64::from(r.hits)).sum();
        Figures {
            runs: n,
            total_km: total_m / 1000.0,
            mean_distance_m: mean,
            std_distance_m: var.sqrt(),
            mean_speed_kmh: if steps == 0 {
                0.0
            } else {
                speed_steps / steps as f64
            },
            hits,
            hits_per_km: (total_m > 0.0).then(|| hits as f64 / (total_m / 1000.0)),
            crashes: runs.iter().filter(|r| r.crashed).count() as u64,
            finished: runs.iter().filter(|r| r.end_reason == "finished").count(),
            exploration: segments.exploration(),
        }
    }
}

/// Everything an evaluation found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    pub stage: String,
    pub model: String,
    pub config: EvalConfig,
    pub figures: Figures,
    pub runs: Vec<RunRecord>,
    pub segments: StageSegments,
}

impl EvalReport {
    /// One line per run, with a header.
    pub fn runs_csv(&self) -> String {
        let mut out = String::from(
            "run,start_m,end_m,distance_m,steps,time_s,avg_speed_kmh,max_speed_kmh,hits,end_reason,crashed,end_x_m,end_y_m\n",
        );
        for r in &self.runs {
            out.push_str(&format!(
                "{},{:.2},{:.2},{:.2},{},{:.2},{:.2},{:.2},{},{},{},{:.2},{:.2}\n",
                r.run,
                r.start_m,
                r.end_m,
                r.distance_m,
                r.steps,
                r.time_s,
                r.avg_speed_kmh,
                r.max_speed_kmh,
                r.hits,
                r.end_reason,
                r.crashed,
                r.end_x_m,
                r.end_y_m
            ));
        }
        out
    }

    /// The figures as a small aligned table for a terminal or a markdown file.
    pub fn table(&self) -> String {
        let f = &self.figures;
        let hits_per_km = f
            .hits_per_km
            .map_or_else(|| "n/a".to_string(), |h| format!("{h:.2}"));
        format!(
            "| stage | runs | mean distance/run (m) | std (m) | mean speed (km/h) | hits/km | crashes | finished | exploration |\n\
             | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n\
             | {} | {} | {:.1} | {:.1} | {:.1} | {} | {} | {} | {:.1}% |\n",
            self.stage,
            f.runs,
            f.mean_distance_m,
            f.std_distance_m,
            f.mean_speed_kmh,
            hits_per_km,
            f.crashes,
            f.finished,
            f.exploration * 100.0
        )
    }

    /// Writes `summary.json` (everything) and `runs.csv` into `dir`.
    pub fn write(&self, dir: &Path) -> Result<(), EvalError> {
        let io = |path: &Path| {
            let path = path.display().to_string();
            move |source| EvalError::Io { path, source }
        };
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let json = serde_json::to_string_pretty(self).map_err(|err| EvalError::Io {
            path: dir.display().to_string(),
            source: err.into(),
        })?;
        let summary = dir.join("summary.json");
        std::fs::write(&summary, json).map_err(io(&summary))?;
        let runs = dir.join("runs.csv");
        std::fs::write(&runs, self.runs_csv()).map_err(io(&runs))?;
        Ok(())
    }
}

/// The controls an action stands for.
pub fn action_controls(action: Action) -> Controls {
    match action {
        Action::Class(class) => control_class(class).unwrap_or_default(),
        Action::Continuous(controls) => controls,
    }
}

/// Drives `config.runs` runs of `stage` with `model`; `on_run` sees each run as it ends.
pub fn evaluate(
    model: &ActorCritic,
    stage: Arc<Stage>,
    config: &EvalConfig,
    mut on_run: impl FnMut(&RunRecord),
) -> Result<EvalReport, EvalError> {
    if config.runs == 0 {
        return Err(EvalError::Config("runs must be at least 1".into()));
    }
    if config.action_repeat == 0 {
        return Err(EvalError::Config("action_repeat must be at least 1".into()));
    }
    let model_cfg = model.config();
    let game_config = GameConfig {
        image_width: model_cfg.image_width as u32,
        image_height: model_cfg.image_height as u32,
        seed: config.seed,
        ..GameConfig::default()
    };
    let mut game = Game::new(stage.clone(), game_config)?;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut segments = StageSegments::new(stage.length_m());
    let mut runs = Vec::with_capacity(config.runs);
    for run in 0..config.runs {
        let record = drive_one(model, &mut game, config, run, &mut rng)?;
        segments.add_span(record.start_m, record.end_m);
        if record.crashed {
            segments.add_crash(record.end_m);
        }
        on_run(&record);
        runs.push(record);
    }
    Ok(EvalReport {
        stage: stage.name().to_string(),
        model: model.id(),
        config: config.clone(),
        figures: Figures::from_runs(&runs, &segments),
        runs,
        segments,
    })
}

fn drive_one(
    model: &ActorCritic,
    game: &mut Game,
    config: &EvalConfig,
    run: usize,
    rng: &mut ChaCha8Rng,
) -> Result<RunRecord, EvalError> {
    let at = match config.start {
        EvalStart::Start => ResetPosition::Start,
        EvalStart::Random => ResetPosition::RandomCheckpoint,
    };
    let mut frame = game.reset(at)?;
    let start_m = frame.telemetry.distance_m;
    let mut state = model.initial_state();
    let mut prev_action = None;
    let (mut steps, mut speed_sum, mut max_speed) = (0u32, 0.0f64, 0.0f64);
    let end_reason = loop {
        let observation = PolicyInput {
            image: std::mem::take(&mut frame.image),
            speed_mps: frame.telemetry.speed_mps,
            prev_action,
        };
        let (action, _value, next) = model.act(&observation, &state, config.sampling, rng)?;
        state = next;
        prev_action = Some(action);
        let mut ended = None;
        for _ in 0..config.action_repeat {
            // The limiter acts on every frame, on the speed of that frame.
            let controls = config
                .speed_limit
                .apply(action_controls(action), &frame.telemetry);
            frame = game.step(controls)?;
            steps += 1;
            let kmh = f64::from(frame.telemetry.speed_mps.abs()) * 3.6;
            speed_sum += kmh;
            max_speed = max_speed.max(kmh);
            if let Some(end) = frame.end {
                ended = Some(end.as_str());
                break;
            }
            if config.max_steps_per_run > 0 && steps >= config.max_steps_per_run {
                ended = Some("step_limit");
                break;
            }
        }
        if let Some(reason) = ended {
            break reason;
        }
    };
    let t = &frame.telemetry;
    let crashed = matches!(
        frame.end,
        Some(EndReason::Stuck | EndReason::WrongWay | EndReason::OffRoad)
    );
    Ok(RunRecord {
        run,
        start_m,
        end_m: t.distance_m,
        distance_m: (t.distance_m - start_m).max(0.0),
        steps,
        time_s: f64::from(steps) / f64::from(rally_sim::FRAME_RATE_HZ),
        avg_speed_kmh: speed_sum / f64::from(steps.max(1)),
        max_speed_kmh: max_speed,
        hits: t.hits,
        end_reason: end_reason.to_string(),
        crashed,
        end_x_m: t.position.x,
        end_y_m: t.position.y,
    })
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
    fn speed_limit_parses_and_names_bad_input() {
        assert_eq!("none".parse::<SpeedLimit>().unwrap(), SpeedLimit::None);
        assert_eq!("design".parse::<SpeedLimit>().unwrap(), SpeedLimit::Design);
        assert_eq!("60".parse::<SpeedLimit>().unwrap(), SpeedLimit::Kmh(60.0));
        for bad in ["-5", "0", "fast", "NaN"] {
            let err = bad.parse::<SpeedLimit>().unwrap_err().to_string();
            assert!(err.contains(bad), "{err}");
        }
    }

    fn record(distance_m: f64, steps: u32, speed: f64, hits: u32, crashed: bool) -> RunRecord {
        RunRecord {
            run: 0,
            start_m: 0.0,
            end_m: distance_m,
            distance_m,
            steps,
            time_s: 0.0,
            avg_speed_kmh: speed,
            max_speed_kmh: speed,
            hits,
            end_reason: if crashed { "stuck" } else { "finished" }.into(),
            crashed,
            end_x_m: 0.0,
            end_y_m: 0.0,
        }
    }

    #[test]
    fn figures_weight_speed_by_time_and_hits_by_distance() {
        let runs = [
            record(1000.0, 100, 60.0, 2, true),
            record(3000.0, 300, 20.0, 1, false),
        ];
        let f = Figures::from_runs(&runs, &StageSegments::new(4000.0));
        assert_eq!(f.runs, 2);
        assert!((f.mean_distance_m - 2000.0).abs() < 1e-9);
        assert!((f.std_distance_m - 1000.0).abs() < 1e-9);
        assert!((f.mean_speed_kmh - 30.0).abs() < 1e-9);
        assert_eq!(f.hits_per_km, Some(0.75));
        assert_eq!((f.crashes, f.finished), (1, 1));
        let nothing =
            Figures::from_runs(&[record(0.0, 10, 0.0, 1, true)], &StageSegments::new(10.0));
        assert_eq!(nothing.hits_per_km, None);
    }
}

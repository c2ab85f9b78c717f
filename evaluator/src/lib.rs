//! The evaluator service: every few minutes it asks the learner for its newest weights and
//! drives them, under a fixed protocol, on stages the run never trains on and on its own.
//!
//! Each evaluation ([`round`]) drives [`EvaluatorConfig::runs`] runs per stage from seeded
//! random checkpoints, each cut at [`EvaluatorConfig::max_frames`], sampling the policy, in one
//! thread that rests between runs to stay within [`EvaluatorConfig::cpu_share`] of a core. It
//! only queries the learner's weights (a zenoh query the learner's network threads answer), so
//! a slow or dead evaluator never holds the learner up. [`outputs`] writes what it found into
//! the run folder: `eval.csv`, TensorBoard `eval/<stage>/...`, `checkpoints/best.safetensors`
//! (the best held-out mean so far) and a GIF per evaluation; [`EvalStatus`] goes on the bus
//! under `rally/<run>/evaluation` for `rally monitor` and any zenoh client.

mod config;
mod outputs;
mod round;
mod status;

pub use config::{EvaluatorConfig, StageGroup, POOL_SAMPLE};
pub use outputs::{Best, Outputs, BEST_CHECKPOINT, BEST_JSON, VIDEOS};
pub use round::{evaluate, EvalStage, RoundResult, StageResult};
pub use status::{evaluation_key, EvalStatus, StageLine};

use rally_actor::guard::{Held, Source, Verdict, WeightsGuard};
use rally_agent::{codec, ActorCritic, ModelConfig};
use rally_bus::{query_latest_weights, Incarnation, Keys, Session};
use std::path::Path;
use std::time::{Duration, Instant};
use tokio_util::sync::CancellationToken;

/// What stops an evaluator.
#[derive(Debug, thiserror::Error)]
pub enum EvaluatorError {
    #[error("evaluator config: {0}")]
    Config(String),
    #[error(transparent)]
    Agent(#[from] rally_agent::AgentError),
    #[error("the evaluation's game: {0}")]
    Runner(#[from] rally_runner::RunnerError),
    #[error(transparent)]
    Bus(#[from] rally_bus::BusError),
    #[error("{what} {path}: {err}")]
    Io {
        what: String,
        path: String,
        #[source]
        err: std::io::Error,
    },
    #[error("eval.csv: {0}")]
    Records(String),
    #[error("the evaluation video: {0}")]
    Video(String),
}

/// Everything an evaluator drives with: the run's network, stages and folder.
pub struct Evaluator {
    config: EvaluatorConfig,
    stages: Vec<EvalStage>,
    action_repeat: u32,
    model: ActorCritic,
    outputs: Outputs,
}

/// One evaluation's outcome, as the status and `rally train`'s line tell it.
pub struct Evaluated {
    pub status: EvalStatus,
    pub round: RoundResult,
}

impl Evaluator {
    /// Loads the stages (`config.stages(track)`: held-out, then the run's training stages
    /// `track`) and opens the run folder's records.
    pub fn new(
        model_cfg: &ModelConfig,
        config: &EvaluatorConfig,
        track: &str,
        action_repeat: u32,
        run_dir: &Path,
    ) -> Result<Evaluator, EvaluatorError> {
        let stages = EvalStage::load_all(&config.stages(track)?)?;
        Ok(Evaluator {
            config: config.clone(),
            stages,
            action_repeat: action_repeat.max(1),
            model: ActorCritic::try_new(model_cfg, tch::Device::Cpu)?,
            outputs: Outputs::open(run_dir)?,
        })
    }

    /// The stages in the order they are driven.
    pub fn stage_names(&self) -> Vec<String> {
        self.stages.iter().map(|s| s.name.clone()).collect()
    }

    /// Evaluates the network as it is now (weights `version`, trained `env_steps`) and records
    /// it; `None` when `stop` came first.
    pub fn evaluate_now(
        &mut self,
        version: u64,
        env_steps: u64,
        stop: &CancellationToken,
    ) -> Result<Option<Evaluated>, EvaluatorError> {
        let Some(round) = evaluate(
            &self.model,
            &self.stages,
            &self.config,
            self.action_repeat,
            stop,
        )?
        else {
            return Ok(None);
        };
        let became_best = self
            .outputs
            .record(&self.model, version, env_steps, &round)?;
        let status = EvalStatus::of(version, env_steps, &round, self.outputs.best(), became_best);
        Ok(Some(Evaluated { status, round }))
    }

    /// Loads a checkpoint's weights (the learner's last, when its budget is spent) and
    /// evaluates them at full speed: training is over, there is nothing to leave the CPU to.
    pub fn evaluate_checkpoint(
        &mut self,
        path: &Path,
        stop: &CancellationToken,
    ) -> Result<Option<Evaluated>, EvaluatorError> {
        let counters = rally_agent::checkpoint::load(path, &mut self.model, None)?;
        let share = std::mem::replace(&mut self.config.cpu_share, 1.0);
        let result = self.evaluate_now(counters.version, counters.env_steps, stop);
        self.config.cpu_share = share;
        result
    }
}

/// How the service ended.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EvaluatorReport {
    pub evaluations: u64,
    /// Weights refused by the guard (forged, broken, another learner's).
    pub refused: u64,
    pub best: Option<Best>,
}

/// Runs the evaluator on the bus until `shutdown`: every `every_minutes` it queries the
/// learner's newest weights, checks them as an actor would, and evaluates them when their
/// version is new; `on_evaluated` sees each evaluation (and the status is published).
pub fn run(
    session: &Session,
    keys: &Keys,
    evaluator: &mut Evaluator,
    shutdown: &CancellationToken,
    mut on_evaluated: impl FnMut(&Evaluated),
) -> Result<EvaluatorReport, EvaluatorError> {
    // A guard of its own: the evaluator follows the run's learner as an actor does.
    let mut guard = WeightsGuard::new(evaluator.model.config())?;
    let every = Duration::from_secs_f64(evaluator.config.every_minutes * 60.0);
    let mut next = Instant::now() + every;
    let mut held: Option<Held> = None;
    let mut report = EvaluatorReport::default();
    tracing::info!(
        "evaluating every {} min on {}",
        evaluator.config.every_minutes,
        evaluator.stage_names().join(", ")
    );
    while !shutdown.is_cancelled() {
        if Instant::now() < next {
            std::thread::sleep(Duration::from_millis(200));
            continue;
        }
        next += every;
        let bytes = match query_latest_weights(session, keys, Duration::from_secs(5)) {
            Ok(Some(bytes)) => bytes,
            Ok(None) => {
                tracing::info!("no weights from the learner yet: evaluating at the next interval");
                continue;
            }
            Err(err) => {
                tracing::warn!("weights query failed: {err}");
                continue;
            }
        };
        // The guard follows only learners whose liveliness token is alive: ask which are.
        let alive = match rally_bus::LiveLearners::query(session, keys, Duration::from_secs(2)) {
            Ok(alive) => alive,
            Err(err) => {
                tracing::warn!("learner liveliness query failed: {err}");
                continue;
            }
        };
        let weights = match guard.check(&bytes, held, Source::Query, &alive) {
            Ok(Verdict::Adopt(weights)) => weights,
            Ok(Verdict::Keep) => {
                tracing::info!("the learner's weights have not changed since the last evaluation");
                continue;
            }
            Err(refused) => {
                report.refused += 1;
                tracing::warn!("weights refused: {refused}");
                continue;
            }
        };
        if let Some(incarnation) = Incarnation::of_weights(&weights) {
            held = Some(Held {
                incarnation,
                version: weights.version,
            });
        }
        // The guard loaded them into its own network already; this one is checked alike.
        if let Err(err) = codec::load_weights(&mut evaluator.model, &weights) {
            tracing::warn!("weights version {}: {err}", weights.version);
            continue;
        }
        let Some(evaluated) =
            evaluator.evaluate_now(weights.version, weights.env_steps, shutdown)?
        else {
            break;
        };
        report.evaluations += 1;
        let json = evaluated.status.to_json();
        if let Err(err) = rally_bus::put_lossy(session, &evaluation_key(keys), json) {
            tracing::warn!("cannot publish the evaluation: {err}");
        }
        on_evaluated(&evaluated);
        // An evaluation that took longer than the interval is followed by the next at once,
        // not by a burst of the ones it missed.
        next = next.max(Instant::now());
    }
    report.best = evaluator.outputs.best().cloned();
    Ok(report)
}

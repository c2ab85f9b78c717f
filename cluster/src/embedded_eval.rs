//! The evaluator inside `rally train`: a thread with a zenoh session of its own that queries
//! the learner's weights like a remote `rally evaluator`, and hands each evaluation's status to
//! the command line. Whatever happens to it, training goes on: its errors are logged, never
//! passed on, and it only ever queries the learner.

use crate::{ClusterError, RunConfig};
use rally_bus::{BusConfig, Keys, Session};
use rally_evaluator::{EvalStatus, Evaluator};
use std::path::Path;
use std::sync::mpsc::{channel, Receiver};
use std::thread::JoinHandle;
use tokio_util::sync::CancellationToken;

/// Whether `rally train` evaluates this run: when the config says so and the games are rally's
/// own (a foreign game server's stages are not rally's held-out stages).
pub fn evaluating(config: &RunConfig, given_games: bool) -> bool {
    config.evaluator.enabled && !given_games
}

/// Checks, before a run folder is made, that every stage of the evaluation loads and that no
/// held-out stage is a training stage.
pub fn check_stages(config: &RunConfig) -> Result<(), ClusterError> {
    let stages = config
        .evaluator
        .stages(&config.actor.stage)
        .map_err(|err| ClusterError::Config(err.to_string()))?;
    rally_evaluator::EvalStage::load_all(&stages)
        .map(|_| ())
        .map_err(|err| ClusterError::Config(err.to_string()))
}

/// The running evaluator thread.
pub struct EmbeddedEvaluator {
    thread: JoinHandle<()>,
    session: Session,
    evaluated: Receiver<EvalStatus>,
}

impl EmbeddedEvaluator {
    /// Opens a session to the learner at `learner_endpoint` and starts the thread.
    pub fn spawn(
        config: &RunConfig,
        keys: &Keys,
        learner_endpoint: &str,
        run_dir: &Path,
        shutdown: &CancellationToken,
    ) -> Result<EmbeddedEvaluator, ClusterError> {
        let bus = BusConfig {
            listen: vec!["tcp/127.0.0.1:0".into()],
            connect: vec![learner_endpoint.to_string()],
            ..config.bus.clone()
        };
        let session = bus.open()?;
        let (tx, evaluated) = channel();
        let (config, keys, run_dir, shutdown) = (
            config.clone(),
            keys.clone(),
            run_dir.to_path_buf(),
            shutdown.clone(),
        );
        let thread_session = session.clone();
        let thread = std::thread::Builder::new()
            .name("evaluator".into())
            .spawn(move || {
                let result = Evaluator::new(
                    &config.model,
                    &config.evaluator,
                    &config.actor.stage,
                    config.actor.action_repeat,
                    &run_dir,
                )
                .and_then(|mut evaluator| {
                    rally_evaluator::run(&thread_session, &keys, &mut evaluator, &shutdown, |e| {
                        let _ = tx.send(e.status.clone());
                    })
                });
                if let Err(err) = result {
                    tracing::warn!("the evaluator stopped (training goes on): {err}");
                }
            })
            .map_err(|err| ClusterError::Process(format!("cannot start a thread: {err}")))?;
        Ok(EmbeddedEvaluator {
            thread,
            session,
            evaluated,
        })
    }

    /// The evaluations finished since the last call.
    pub fn evaluated(&self) -> Vec<EvalStatus> {
        self.evaluated.try_iter().collect()
    }

    /// Waits for the thread (it stops at the shutdown token) and closes its session.
    pub fn finish(self) -> Vec<EvalStatus> {
        if self.thread.join().is_err() {
            tracing::warn!("the evaluator thread panicked");
        }
        if let Err(err) = rally_bus::zenoh::Wait::wait(self.session.close()) {
            tracing::warn!("closing the evaluator's zenoh session: {err}");
        }
        self.evaluated.try_iter().collect()
    }
}

/// The evaluation of the learner's last checkpoint once the budget is spent, at full speed.
pub fn final_evaluation(
    config: &RunConfig,
    run_dir: &Path,
    checkpoint: &Path,
) -> Result<Option<EvalStatus>, ClusterError> {
    let fail = |err: rally_evaluator::EvaluatorError| {
        ClusterError::Process(format!("the final evaluation: {err}"))
    };
    let mut evaluator = Evaluator::new(
        &config.model,
        &config.evaluator,
        &config.actor.stage,
        config.actor.action_repeat,
        run_dir,
    )
    .map_err(fail)?;
    // Never cancelled: a second Ctrl-C exits the process (signals.rs).
    let stop = CancellationToken::new();
    Ok(evaluator
        .evaluate_checkpoint(checkpoint, &stop)
        .map_err(fail)?
        .map(|evaluated| evaluated.status))
}

//! The actor process: checks its settings, starts the weights receiver and the workers,
//! declares its liveliness token, and joins them all on shutdown.

use crate::config::ActorConfig;
use crate::counters::{ActorCounters, ActorReport};
use crate::credit::{self, Receipts};
use crate::drain::{self, Drained};
use crate::local_steps::HostSteps;
use crate::reducer::HostReducer;
use crate::sender::GradientSender;
use crate::validate::check_to_run;
use crate::weights::LatestWeights;
use crate::worker::{HostOutlet, Worker};
use crate::{receiver, ActorError};
use rally_agent::{A3cConfig, ModelConfig};
use rally_bus::zenoh::Wait;
use rally_bus::{zenoh_error, Keys, Session};
use rally_sim::TrackPart;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use tokio_util::sync::CancellationToken;

/// Runs the actor until `shutdown` is cancelled. `counters` lets a caller watch progress.
pub fn run(
    session: &Session,
    keys: &Keys,
    model_cfg: &ModelConfig,
    a3c: &A3cConfig,
    config: &ActorConfig,
    counters: Arc<ActorCounters>,
    shutdown: &CancellationToken,
) -> Result<ActorReport, ActorError> {
    check_to_run(config)?;
    // Each worker is one intra-op thread: the workers are the parallelism (process-wide in tch).
    tch::set_num_threads(1);
    // Stops everything of this actor: the caller's shutdown, or a worker that ended early (a
    // setting its games cannot serve, e.g. `--reward game` on a game without rewards).
    let shutdown = &shutdown.child_token();

    // Declared before any worker sends, so that no receipt is missed.
    let receipts = Arc::new(Receipts::default());
    let _receipts_subscriber = credit::subscribe(session, keys, &config.name, receipts.clone())?;
    let latest = Arc::new(LatestWeights::default());
    let weights_receiver = receiver::spawn(
        session,
        keys,
        model_cfg,
        latest.clone(),
        counters.clone(),
        receipts.clone(),
        shutdown,
    )?;
    let alive_key = keys.alive_actor(&config.name);
    let _token = session
        .liveliness()
        .declare_token(&alive_key)
        .wait()
        .map_err(|err| zenoh_error("declare liveliness token", &alive_key, err))?;

    let device = config
        .device
        .resolve()
        .map_err(|err| ActorError::Config(err.to_string()))?;
    let track = config
        .track()
        .map_err(|err| ActorError::Config(err.to_string()))?;
    // With a reducer or the host's own steps, one sender thread puts on worker 0's key.
    let sender = GradientSender {
        actor: config.name.clone(),
        worker: 0,
        session: session.clone(),
        keys: keys.clone(),
        gradients_in_flight: config.gradients_in_flight,
        counters: counters.clone(),
        receipts: receipts.clone(),
        latest: latest.clone(),
        window: None,
        shutdown: shutdown.clone(),
    };
    let host = start_host(config, model_cfg, sender, &latest, &receipts)?;
    // The workers act with the host's weights when it takes its own steps.
    let acting = match &host {
        Some(Host {
            acting: Some(acting),
            ..
        }) => acting.clone(),
        _ => latest.clone(),
    };
    let mut handles = Vec::with_capacity(config.workers);
    for index in 0..config.workers {
        let worker = Worker {
            index: index as u32,
            game_addrs: (0..config.envs_per_worker)
                .map(|env| config.game_addr(index, env).to_string())
                .collect(),
            // Worker i's game k is the actor's game i * E + k: the parts spread over all games.
            tracks: (0..config.envs_per_worker)
                .map(|env| match &track {
                    Some(spec) => spec
                        .part_of_game(index * config.envs_per_worker + env)
                        .clone(),
                    None => TrackPart::Stage(String::new()),
                })
                .collect(),
            device,
            session: session.clone(),
            keys: keys.clone(),
            model_cfg: model_cfg.clone(),
            a3c: a3c.clone(),
            config: config.clone(),
            latest: acting.clone(),
            counters: counters.clone(),
            receipts: receipts.clone(),
            host: host.as_ref().map(|host| host.outlet.clone()),
            shutdown: shutdown.clone(),
        };
        let handle = std::thread::Builder::new()
            .name(format!("worker-{index}"))
            .spawn(move || worker.run())
            .map_err(|err| ActorError::Worker {
                worker: index,
                reason: format!("cannot start its thread: {err}"),
            })?;
        handles.push(handle);
    }
    tracing::info!(
        actor = config.name,
        workers = config.workers,
        envs_per_worker = config.envs_per_worker,
        reduce_parts = config.reduce_parts,
        local_steps = config.local_steps,
        device = ?device,
        model = model_cfg.id(),
        "actor started"
    );
    let link_patience = Duration::from_secs_f64(config.link_patience_s);
    let mut stuck = None;
    while !shutdown.is_cancelled() {
        if handles.iter().any(|handle| handle.is_finished()) {
            tracing::error!(actor = config.name, "a worker ended; stopping the actor");
            shutdown.cancel();
            break;
        }
        if let Some(silent) = receipts.link.stuck(link_patience, Instant::now()) {
            let err = ActorError::LinkStuck {
                silent_s: silent.as_secs_f64(),
            };
            tracing::error!(actor = config.name, "{err}");
            stuck = Some(err);
            shutdown.cancel();
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }

    let mut first_error = None;
    for (index, handle) in handles.into_iter().enumerate() {
        let outcome = match handle.join() {
            Ok(Ok(())) => continue,
            Ok(Err(err)) => err.to_string(),
            Err(_) => "panicked".to_string(),
        };
        tracing::error!(worker = index, "worker ended: {outcome}");
        first_error.get_or_insert(ActorError::Worker {
            worker: index,
            reason: outcome,
        });
    }
    if let Some(host) = host {
        // The workers are gone: the last sum or change goes out before the drain counts it.
        if let Err(err) = host.finish(&config.name) {
            first_error.get_or_insert(err);
        }
    }
    if let Some(stuck) = stuck {
        // Nothing drains through a stuck session; the caller opens a fresh one.
        join_receiver(weights_receiver)?;
        return Err(first_error.unwrap_or(stuck));
    }
    // The gradients put last may still be queued on the way: leaving now would drop them.
    let drained = drain::wait_until_counted(
        session,
        keys,
        &config.name,
        &counters.last_sent(),
        Duration::from_secs_f64(config.drain_s),
    )
    .unwrap_or_else(|err| {
        tracing::warn!("cannot wait for the learner to count the last gradients: {err}");
        Drained::TimedOut {
            behind: counters.last_sent().values().sum(),
            heard_learner: false,
        }
    });
    if drained != Drained::Skipped {
        tracing::info!(actor = config.name, "last gradients: {drained}");
    }
    let malformed = receipts
        .malformed
        .load(std::sync::atomic::Ordering::Relaxed);
    if malformed > 0 {
        tracing::warn!(
            actor = config.name,
            "{malformed} receipts on {} were not GradientsAck messages; ignored",
            keys.acks_of_actor(&config.name)
        );
    }
    if let Err(err) = join_receiver(weights_receiver) {
        first_error.get_or_insert(err);
    }
    if let Some(err) = first_error {
        return Err(err);
    }
    Ok(counters.report(drained))
}

fn join_receiver(receiver: JoinHandle<Result<(), ActorError>>) -> Result<(), ActorError> {
    receiver
        .join()
        .unwrap_or_else(|_| Err(ActorError::Weights("the receiver panicked".into())))
}

/// The host's part between the workers and the bus: a reducer or the host's own steps, with
/// its sender thread.
struct Host {
    outlet: HostOutlet,
    /// The host's weights, which the workers act with (own steps only).
    acting: Option<Arc<LatestWeights>>,
    thread: JoinHandle<()>,
}

/// Starts the reducer (`reduce_parts` > 1) or the host's steps (`local_steps` > 1), if any.
fn start_host(
    config: &ActorConfig,
    model_cfg: &ModelConfig,
    sender: GradientSender,
    latest: &Arc<LatestWeights>,
    receipts: &Arc<Receipts>,
) -> Result<Option<Host>, ActorError> {
    let dtype = config.grad_dtype.to_proto();
    let spawn = |body: Box<dyn FnOnce() + Send>| {
        std::thread::Builder::new()
            .name("host-sender".into())
            .spawn(body)
            .map_err(|err| ActorError::Worker {
                worker: 0,
                reason: format!("cannot start the host's sender thread: {err}"),
            })
    };
    if config.local_steps > 1 {
        let acting = Arc::new(LatestWeights::default());
        let steps = HostSteps::new(
            config.local_steps,
            dtype,
            model_cfg,
            latest.clone(),
            acting.clone(),
        )
        .map_err(|err| ActorError::Config(format!("the host's network: {err}")))?;
        let steps = Arc::new(steps);
        let thread = {
            let (steps, receipts) = (steps.clone(), receipts.clone());
            spawn(Box::new(move || steps.send_changes(sender, receipts)))?
        };
        return Ok(Some(Host {
            outlet: HostOutlet::Steps(steps),
            acting: Some(acting),
            thread,
        }));
    }
    if config.reduce_parts > 1 {
        let reducer = Arc::new(HostReducer::new(config.reduce_parts, dtype, latest.clone()));
        let thread = {
            let reducer = reducer.clone();
            spawn(Box::new(move || reducer.send_sums(sender)))?
        };
        return Ok(Some(Host {
            outlet: HostOutlet::Reducer(reducer),
            acting: None,
            thread,
        }));
    }
    Ok(None)
}

impl Host {
    /// Closes the host's part once the workers have ended, waits for its last message and
    /// logs what it did.
    fn finish(self, actor: &str) -> Result<(), ActorError> {
        match &self.outlet {
            HostOutlet::Reducer(reducer) => reducer.close(),
            HostOutlet::Steps(steps) => steps.close(),
        }
        let joined = self.thread.join();
        match &self.outlet {
            HostOutlet::Reducer(reducer) => {
                let report = reducer.report();
                tracing::info!(
                    actor,
                    "reducer: {} worker messages summed into {} messages; {} for a learner no \
                     longer followed thrown away",
                    report.parts,
                    report.sums,
                    report.discarded
                );
            }
            HostOutlet::Steps(steps) => {
                let report = steps.report();
                tracing::info!(
                    actor,
                    "host steps: {} worker messages stepped with, sent as {} weights changes; \
                     {} rebases on the learner's weights; {} steps lost to a learner restart; \
                     {} messages refused",
                    report.steps,
                    report.changes,
                    report.rebases,
                    report.dropped_steps,
                    report.refused
                );
            }
        }
        joined.map_err(|_| ActorError::Worker {
            worker: 0,
            reason: "the host's sender panicked".into(),
        })
    }
}

//! The actor process: checks its settings, starts the weights receiver and the workers,
//! declares its liveliness token, and joins them all on shutdown.

use crate::config::ActorConfig;
use crate::counters::{ActorCounters, ActorReport};
use crate::credit::{self, Receipts};
use crate::drain::{self, Drained};
use crate::reducer::HostReducer;
use crate::sender::GradientSender;
use crate::validate::check_to_run;
use crate::weights::LatestWeights;
use crate::worker::Worker;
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
    // With a reducer the workers' sums go out on worker 0's key, from one sender thread.
    let reducer = (config.reduce_parts > 1).then(|| {
        let reducer = Arc::new(HostReducer::new(
            config.reduce_parts,
            config.grad_dtype.to_proto(),
            latest.clone(),
        ));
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
        let thread = {
            let reducer = reducer.clone();
            std::thread::Builder::new()
                .name("reducer".into())
                .spawn(move || reducer.send_sums(sender))
        };
        thread.map(|thread| (reducer, thread))
    });
    let reducer = match reducer.transpose() {
        Ok(reducer) => reducer,
        Err(err) => {
            return Err(ActorError::Worker {
                worker: 0,
                reason: format!("cannot start the reducer's thread: {err}"),
            })
        }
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
            latest: latest.clone(),
            counters: counters.clone(),
            receipts: receipts.clone(),
            reducer: reducer.as_ref().map(|(reducer, _)| reducer.clone()),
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
    if let Some((reducer, thread)) = reducer {
        // The workers are gone: the last partial sum goes out before the drain counts it.
        reducer.close();
        if thread.join().is_err() {
            first_error.get_or_insert(ActorError::Worker {
                worker: 0,
                reason: "the reducer's sender panicked".into(),
            });
        }
        let report = reducer.report();
        tracing::info!(
            actor = config.name,
            "reducer: {} worker messages summed into {} messages; {} for a learner no longer \
             followed thrown away",
            report.parts,
            report.sums,
            report.discarded
        );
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

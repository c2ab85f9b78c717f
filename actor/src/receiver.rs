//! The actor's weights receiver: one thread that takes weights from the subscription (and
//! queries for them when none came yet, a learner appeared, or the pushes stopped while the
//! learner's receipts say it moved on), passes them through the guard and stores the accepted
//! ones for the workers. One writer, so the decisions never race.

use crate::counters::ActorCounters;
use crate::credit::Receipts;
use crate::guard::{Held, Source, Verdict, WeightsGuard, WeightsRefusal};
use crate::weights::LatestWeights;
use crate::ActorError;
use rally_agent::ModelConfig;
use rally_bus::zenoh::handlers::{RingChannel, RingChannelHandler};
use rally_bus::zenoh::pubsub::Subscriber;
use rally_bus::zenoh::sample::Sample;
use rally_bus::zenoh::Wait;
use rally_bus::{
    query_latest_weights, zenoh_error, DropLog, Incarnation, Keys, LiveLearners, Session,
};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use tokio_util::sync::CancellationToken;

/// Declares the subscriptions here (so weights published from now on are not missed) and
/// starts the receiver thread.
pub fn spawn(
    session: &Session,
    keys: &Keys,
    model_cfg: &ModelConfig,
    latest: Arc<LatestWeights>,
    counters: Arc<ActorCounters>,
    receipts: Arc<Receipts>,
    shutdown: &CancellationToken,
) -> Result<JoinHandle<Result<(), ActorError>>, ActorError> {
    let weights_key = keys.weights();
    // A ring of 1 keeps only the newest sample: decoding never blocks zenoh's network threads.
    let subscriber = session
        .declare_subscriber(&weights_key)
        .with(RingChannel::new(1))
        .wait()
        .map_err(|err| zenoh_error("declare_subscriber", &weights_key, err))?;
    // A learner (re)appearing is asked for its weights at once, instead of waiting for its next
    // put, which it makes only when its version moves. The tokens are also the guard's
    // evidence of which learners are alive, and the link watchdog learns whether one is
    // present (`history`: a token declared before this subscriber counts as appearing).
    let learner_appeared = Arc::new(AtomicBool::new(false));
    let appeared = learner_appeared.clone();
    let watched = receipts.clone();
    let run = keys.prefix().to_string();
    let (learners_alive, learner_watch) = LiveLearners::watch(session, keys, move |change| {
        watched
            .link
            .learner_present(!change.live.is_empty(), Instant::now());
        if change.alive {
            appeared.store(true, Ordering::Relaxed);
        }
        if change.alive && change.live.len() > 1 {
            let live: Vec<String> = change.live.iter().map(|id| format!("{id:016x}")).collect();
            tracing::error!(
                "{} learners are alive under {run} (incarnations {}): one run name, one \
                 learner; this actor keeps the one it follows and refuses the others' weights",
                live.len(),
                live.join(", ")
            );
        }
    })?;
    let receiver = Receiver {
        session: session.clone(),
        keys: keys.clone(),
        model_cfg: model_cfg.clone(),
        latest,
        counters,
        receipts,
        shutdown: shutdown.clone(),
        subscriber,
        _learner_watch: learner_watch,
        learners_alive,
        learner_appeared,
    };
    std::thread::Builder::new()
        .name("weights".into())
        .spawn(move || receiver.run())
        .map_err(|err| ActorError::Config(format!("cannot start a thread: {err}")))
}

/// Pushes are dropped, not queued, for a reader that falls behind (`put_lossy`): after
/// this long without one while the learner's version moved past ours, ask for the newest.
const MISSED_PUSHES: Duration = Duration::from_secs(1);

struct Receiver {
    session: Session,
    keys: Keys,
    model_cfg: ModelConfig,
    latest: Arc<LatestWeights>,
    counters: Arc<ActorCounters>,
    receipts: Arc<Receipts>,
    shutdown: CancellationToken,
    subscriber: Subscriber<RingChannelHandler<Sample>>,
    _learner_watch: Subscriber<()>,
    learners_alive: LiveLearners,
    learner_appeared: Arc<AtomicBool>,
}

impl Receiver {
    fn run(self) -> Result<(), ActorError> {
        // Built on this thread: tch networks do not move between threads.
        let mut guard = WeightsGuard::new(&self.model_cfg).map_err(|err| {
            ActorError::Weights(format!("cannot build the checking network: {err}"))
        })?;
        let mut drops = DropLog::new("weights", Duration::from_secs(5));
        let mut held: Option<Held> = None;
        let mut last_query: Option<Instant> = None;
        let mut last_push = Instant::now();
        let mut missed = 0u64;
        while !self.shutdown.is_cancelled() {
            let waiting =
                held.is_none() && last_query.is_none_or(|at| at.elapsed() > Duration::from_secs(2));
            let behind = held.is_some_and(|h| {
                self.receipts
                    .learner_version(h.incarnation.id)
                    .is_some_and(|version| version > h.version)
            }) && last_push.elapsed() > MISSED_PUSHES
                && last_query.is_none_or(|at| at.elapsed() > MISSED_PUSHES);
            missed += u64::from(behind);
            if waiting || behind || self.learner_appeared.swap(false, Ordering::Relaxed) {
                last_query = Some(Instant::now());
                match query_latest_weights(&self.session, &self.keys, Duration::from_secs(1)) {
                    Ok(Some(bytes)) => {
                        self.take(&bytes, Source::Query, &mut guard, &mut held, &mut drops)
                    }
                    Ok(None) if held.is_none() => {
                        tracing::info!("waiting for the learner's weights")
                    }
                    Ok(None) => {}
                    Err(err) => tracing::warn!("weights query failed: {err}"),
                }
            }
            match self.subscriber.recv_timeout(Duration::from_millis(100)) {
                Ok(Some(sample)) => {
                    last_push = Instant::now();
                    let bytes = sample.payload().to_bytes();
                    self.take(
                        &bytes,
                        Source::Subscription,
                        &mut guard,
                        &mut held,
                        &mut drops,
                    );
                }
                Ok(None) => {}
                Err(_) => break,
            }
        }
        if missed > 0 {
            tracing::info!(
                "asked for the weights {missed} times after no push came for {} s while the \
                 learner moved on (pushes to a reader that falls behind are dropped)",
                MISSED_PUSHES.as_secs()
            );
        }
        let refused = drops.counts();
        if !refused.is_empty() {
            tracing::warn!(?refused, "weights refused while running");
        }
        Ok(())
    }

    /// Checks one weights message and stores it when it is to be followed.
    fn take(
        &self,
        bytes: &[u8],
        source: Source,
        guard: &mut WeightsGuard,
        held: &mut Option<Held>,
        drops: &mut DropLog<WeightsRefusal>,
    ) {
        match guard.check(bytes, *held, source, &self.learners_alive) {
            Ok(Verdict::Adopt(weights)) => {
                let Some(incarnation) = Incarnation::of_weights(&weights) else {
                    return; // the guard refuses these
                };
                if held.is_none_or(|h| h.incarnation != incarnation) {
                    self.counters
                        .learner_incarnations
                        .fetch_add(1, Ordering::Relaxed);
                    tracing::info!(
                        version = weights.version,
                        "following learner incarnation {incarnation}"
                    );
                }
                if source == Source::Subscription {
                    self.counters
                        .record_weights_latency(weights.published_unix_ns);
                }
                *held = Some(Held {
                    incarnation,
                    version: weights.version,
                });
                self.latest.store(weights);
            }
            Ok(Verdict::Keep) => {}
            Err(refused) => {
                let from = match source {
                    Source::Subscription => self.keys.weights(),
                    Source::Query => format!("the reply to a query of {}", self.keys.weights()),
                };
                drops.record(refused.reason, &from, &refused.detail);
                if let Ok(mut counts) = self.counters.weights_refused.lock() {
                    *counts = drops.counts();
                }
            }
        }
    }
}

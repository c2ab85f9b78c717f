//! What the learner declares on the bus: the gradient subscription its model thread reads, and
//! the callbacks that answer weights queries, track live actors and collect run statistics.

use crate::progress::RecentRuns;
use crate::publisher::LatestWeights;
use crate::{LearnerConfig, LearnerError};
use prost::Message;
use rally_bus::zenoh::handlers::{FifoChannel, FifoChannelHandler};
use rally_bus::zenoh::liveliness::LivelinessToken;
use rally_bus::zenoh::pubsub::Subscriber;
use rally_bus::zenoh::query::Queryable;
use rally_bus::zenoh::sample::{Sample, SampleKind};
use rally_bus::zenoh::Wait;
use rally_bus::{zenoh_error, Incarnation, Keys, LiveLearners, RunStats, Session};
use std::collections::BTreeSet;
use std::sync::{Arc, Mutex};

/// Everything declared, undeclared when dropped. Fields drop in order: the liveliness token
/// goes first, so nobody sees the learner alive once it stops answering.
pub struct Listeners {
    /// Declared last: when actors see the learner alive, it already answers and listens.
    _token: LivelinessToken,
    /// Gradient messages, bounded. The actors' receipts (`GradientsAck`) keep what is on its
    /// way below the bound; past it zenoh stops reading from the network and Block congestion
    /// control makes the senders wait (a link that waits 5 s is closed).
    pub grads: Subscriber<FifoChannelHandler<Sample>>,
    pub actors_alive: Arc<Mutex<BTreeSet<String>>>,
    pub recent_runs: Arc<Mutex<RecentRuns>>,
    /// Every learner token of the run, this one's included.
    pub learners_alive: LiveLearners,
    _learners: Subscriber<()>,
    _queryable: Queryable<()>,
    _alive: Subscriber<()>,
    _stats: Subscriber<()>,
}

impl Listeners {
    pub fn declare(
        session: &Session,
        keys: &Keys,
        config: &LearnerConfig,
        incarnation: Incarnation,
        latest: LatestWeights,
    ) -> Result<Listeners, LearnerError> {
        let (learners_alive, learners) = watch_learners(session, keys, incarnation)?;
        let queryable = answer_weights_queries(session, keys, latest)?;
        let actors_alive: Arc<Mutex<BTreeSet<String>>> = Arc::default();
        let alive = track_actors(session, keys, actors_alive.clone())?;
        let recent_runs = Arc::new(Mutex::new(RecentRuns::new(config.stats_window.max(1))));
        let stats = collect_runs(session, keys, recent_runs.clone())?;
        let grads = session
            .declare_subscriber(keys.all_grads())
            .with(FifoChannel::new(config.gradient_queue.max(1)))
            .wait()
            .map_err(|err| zenoh_error("declare_subscriber", &keys.all_grads(), err))?;
        // The token names the incarnation: actors follow weights of an incarnation only while its
        // token is alive (actor/src/guard.rs).
        let token_key = keys.alive_learner(incarnation);
        let token = session
            .liveliness()
            .declare_token(&token_key)
            .wait()
            .map_err(|err| zenoh_error("declare liveliness token", &token_key, err))?;
        Ok(Listeners {
            _token: token,
            grads,
            actors_alive,
            recent_runs,
            learners_alive,
            _learners: learners,
            _queryable: queryable,
            _alive: alive,
            _stats: stats,
        })
    }
}

/// Watches the run's learner tokens and says so, as an error, when another learner than this
/// one is alive: two learners under one run name each drop the gradients of the actors that
/// follow the other.
fn watch_learners(
    session: &Session,
    keys: &Keys,
    me: Incarnation,
) -> Result<(LiveLearners, Subscriber<()>), LearnerError> {
    let run = keys.prefix().to_string();
    Ok(LiveLearners::watch(session, keys, move |change| {
        if change.id == me.id {
            return;
        }
        let other = format!("{:016x}", change.id);
        if change.alive {
            tracing::error!(
                "another learner is alive under {run}: incarnation {other} (this one is {me}); \
                 two learners on one run name each drop the gradients of the actors following \
                 the other: stop one of them"
            );
        } else {
            tracing::info!("the other learner {other} under {run} is gone");
        }
    })?)
}

/// Answers `weights` queries with the newest published bytes.
fn answer_weights_queries(
    session: &Session,
    keys: &Keys,
    latest: LatestWeights,
) -> Result<Queryable<()>, LearnerError> {
    let key = keys.weights();
    let queryable = session
        .declare_queryable(&key)
        .callback(move |query| {
            let payload = latest.lock().map(|w| w.clone()).unwrap_or_default();
            if payload.is_empty() {
                return;
            }
            if let Err(err) = query.reply(query.key_expr().clone(), payload).wait() {
                tracing::warn!("cannot answer a weights query: {err}");
            }
        })
        .wait()
        .map_err(|err| zenoh_error("declare_queryable", &key, err))?;
    Ok(queryable)
}

/// Keeps the set of actors whose liveliness tokens are present (history on: the ones that
/// were there before this learner too).
fn track_actors(
    session: &Session,
    keys: &Keys,
    alive: Arc<Mutex<BTreeSet<String>>>,
) -> Result<Subscriber<()>, LearnerError> {
    let alive_keys = keys.clone();
    let subscriber = session
        .liveliness()
        .declare_subscriber(keys.all_alive_actors())
        .history(true)
        .callback(move |sample| {
            let Some(actor) = alive_keys.actor_of_alive_key(sample.key_expr().as_str()) else {
                return;
            };
            let Ok(mut set) = alive.lock() else {
                return;
            };
            match sample.kind() {
                SampleKind::Put => {
                    if set.insert(actor.clone()) {
                        tracing::info!("actor {actor} joined");
                    }
                }
                SampleKind::Delete => {
                    if set.remove(&actor) {
                        tracing::info!("actor {actor} left");
                    }
                }
            }
        })
        .wait()
        .map_err(|err| {
            zenoh_error(
                "declare liveliness subscriber",
                &keys.all_alive_actors(),
                err,
            )
        })?;
    Ok(subscriber)
}

/// Collects the workers' finished runs.
fn collect_runs(
    session: &Session,
    keys: &Keys,
    runs: Arc<Mutex<RecentRuns>>,
) -> Result<Subscriber<()>, LearnerError> {
    let subscriber = session
        .declare_subscriber(keys.all_stats())
        .callback(move |sample| {
            let bytes = sample.payload().to_bytes();
            match RunStats::decode(bytes.as_ref()) {
                Ok(run) => {
                    if let Ok(mut runs) = runs.lock() {
                        runs.push(run);
                    }
                }
                Err(err) => {
                    tracing::debug!("undecodable run stats on {}: {err}", sample.key_expr())
                }
            }
        })
        .wait()
        .map_err(|err| zenoh_error("declare_subscriber", &keys.all_stats(), err))?;
    Ok(subscriber)
}

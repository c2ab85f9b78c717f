//! The learner's status (JSON on `rally/<run>/status`, once a second) as a test reads it.

use serde_json::Value;
use std::time::{Duration, Instant};
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::Wait;

/// A subscription to a run's status.
pub struct StatusFeed {
    subscriber: Subscriber<FifoChannelHandler<Sample>>,
}

impl StatusFeed {
    pub fn subscribe(session: &zenoh::Session, run: &str) -> StatusFeed {
        let subscriber = session
            .declare_subscriber(format!("rally/{run}/status"))
            .wait()
            .expect("a subscription to the status");
        StatusFeed { subscriber }
    }

    /// The next status within 200 ms, if one came and parsed.
    pub fn next(&self) -> Option<Value> {
        let sample = self
            .subscriber
            .recv_timeout(Duration::from_millis(200))
            .ok()??;
        serde_json::from_slice(&sample.payload().to_bytes()).ok()
    }

    /// The first status that satisfies `done`; panics after `timeout` naming `what` and
    /// showing the last status seen.
    pub fn wait(
        &self,
        what: &str,
        timeout: Duration,
        mut done: impl FnMut(&Value) -> bool,
    ) -> Value {
        let deadline = Instant::now() + timeout;
        let mut last = Value::Null;
        while Instant::now() < deadline {
            if let Some(status) = self.next() {
                if done(&status) {
                    return status;
                }
                last = status;
            }
        }
        panic!("timed out after {timeout:?} waiting for {what}; last status: {last}");
    }

    /// The newest status that arrives within `window` (the last word before a fault).
    pub fn latest(&self, window: Duration) -> Option<Value> {
        let deadline = Instant::now() + window;
        let mut last = None;
        while Instant::now() < deadline {
            if let Some(status) = self.next() {
                last = Some(status);
            }
        }
        last
    }
}

/// Gradients applied by this learner process from `<actor>/<worker>`.
pub fn applied(status: &Value, worker: &str) -> u64 {
    status["applied_by_worker"][worker].as_u64().unwrap_or(0)
}

/// Gradients applied from every worker of `actor` (the `<actor>/<worker>` keys).
pub fn applied_by_actor(status: &Value, actor: &str) -> u64 {
    let prefix = format!("{actor}/");
    status["applied_by_worker"]
        .as_object()
        .map(|workers| {
            workers
                .iter()
                .filter(|(worker, _)| worker.starts_with(&prefix))
                .filter_map(|(_, n)| n.as_u64())
                .sum()
        })
        .unwrap_or(0)
}

/// The weights version.
pub fn version(status: &Value) -> u64 {
    status["version"].as_u64().unwrap_or(0)
}

/// Gradients applied by this learner process.
pub fn updates_applied(status: &Value) -> u64 {
    status["updates_applied"].as_u64().unwrap_or(0)
}

/// Gradients dropped by this learner process for `reason`.
pub fn dropped(status: &Value, reason: &str) -> u64 {
    status["dropped"][reason].as_u64().unwrap_or(0)
}

/// Gradients dropped by this learner process, all reasons.
pub fn dropped_total(status: &Value) -> u64 {
    status["dropped"].as_object().map_or(0, |reasons| {
        reasons.values().filter_map(Value::as_u64).sum()
    })
}

/// Whether the actor `actor`'s liveliness token is present.
pub fn alive(status: &Value, actor: &str) -> bool {
    status["actors_alive"]
        .as_array()
        .is_some_and(|actors| actors.iter().any(|a| a == actor))
}

/// What the learner's `sequences_by_worker` says of the workers of `actor`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ActorSequences {
    /// Workers heard from.
    pub workers: usize,
    /// The lowest first number of them (1: the learner heard from each its very first).
    pub first: u64,
    /// The sum of their last numbers (every worker numbers from 1: the messages received, when
    /// nothing is missing and `first` is 1).
    pub last_sum: u64,
    pub missing: u64,
}

pub fn sequences_of_actor(status: &Value, actor: &str) -> ActorSequences {
    let prefix = format!("{actor}/");
    let mut seen = ActorSequences {
        workers: 0,
        first: u64::MAX,
        last_sum: 0,
        missing: 0,
    };
    if let Some(workers) = status["sequences_by_worker"].as_object() {
        for (_, sequence) in workers.iter().filter(|(w, _)| w.starts_with(&prefix)) {
            seen.workers += 1;
            seen.first = seen.first.min(sequence["first"].as_u64().unwrap_or(0));
            seen.last_sum += sequence["last"].as_u64().unwrap_or(0);
            seen.missing += sequence["missing"].as_u64().unwrap_or(0);
        }
    }
    seen
}

/// The gradients an actor says it sent in its last words (`rally actor` prints "actor
/// stopped: ... N gradients sent (...)"), if its log has them.
pub fn gradients_sent(log: &str) -> Option<u64> {
    log.lines()
        .find_map(|line| line.split("actor stopped:").nth(1))
        .and_then(|rest| rest.split(" gradients sent").next())
        .and_then(|before| before.rsplit(' ').next())
        .and_then(|n| n.parse().ok())
}

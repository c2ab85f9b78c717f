//! Before an actor leaves the bus: it waits, up to a bound, until the learner's status counts
//! the last gradients each worker sent, so that what is still on its way is not dropped with
//! the session (zenoh drops what a closing session has queued).

use crate::ActorError;
use rally_bus::zenoh::handlers::RingChannel;
use rally_bus::zenoh::Wait;
use rally_bus::{zenoh_error, Keys, Session, Status};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// How the wait ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Drained {
    /// Nothing to wait for: no gradients sent, or a bound of 0.
    Skipped,
    /// The learner's status counts every worker's last message.
    Counted,
    /// The bound passed with `behind` messages not counted; `heard_learner`: whether any
    /// status came at all (none: the learner is gone or unreachable).
    TimedOut { behind: u64, heard_learner: bool },
}

impl std::fmt::Display for Drained {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Drained::Skipped => write!(f, "not waited for"),
            Drained::Counted => write!(f, "all counted by the learner"),
            Drained::TimedOut {
                behind,
                heard_learner: true,
            } => write!(f, "{behind} not counted by the learner in time"),
            Drained::TimedOut {
                behind,
                heard_learner: false,
            } => write!(f, "{behind} unconfirmed (no learner status came)"),
        }
    }
}

/// The messages of `last_sent` (worker -> the last sequence number it put) that `status` does
/// not count yet.
pub fn behind(status: &Status, actor: &str, last_sent: &BTreeMap<u32, u64>) -> u64 {
    last_sent
        .iter()
        .map(|(worker, &sent)| {
            let counted = status
                .sequences_by_worker
                .get(&format!("{actor}/{worker}"))
                .map_or(0, |sequence| sequence.last);
            sent.saturating_sub(counted)
        })
        .sum()
}

/// The learner puts its status every second: this long without one, it is gone (stopped with
/// the rest of a cluster, say), and waiting on is pointless.
const LEARNER_SILENCE: Duration = Duration::from_secs(3);

/// Waits up to `bound` for a learner status that counts all of `last_sent`, giving up early
/// when no status comes for [`LEARNER_SILENCE`].
pub fn wait_until_counted(
    session: &Session,
    keys: &Keys,
    actor: &str,
    last_sent: &BTreeMap<u32, u64>,
    bound: Duration,
) -> Result<Drained, ActorError> {
    if last_sent.is_empty() || bound.is_zero() {
        return Ok(Drained::Skipped);
    }
    let key = keys.status();
    let statuses = session
        .declare_subscriber(&key)
        .with(RingChannel::new(1))
        .wait()
        .map_err(|err| zenoh_error("declare_subscriber", &key, err))?;
    let deadline = Instant::now() + bound;
    let mut heard = Instant::now();
    let mut last_behind = None;
    loop {
        let now = Instant::now();
        if now >= deadline || now.duration_since(heard) >= LEARNER_SILENCE {
            break;
        }
        let wait = (deadline - now).min(Duration::from_millis(200));
        match statuses.recv_timeout(wait) {
            Ok(Some(sample)) => {
                let Some(status) = Status::from_json(&sample.payload().to_bytes()) else {
                    continue;
                };
                heard = Instant::now();
                let behind = behind(&status, actor, last_sent);
                if behind == 0 {
                    return Ok(Drained::Counted);
                }
                last_behind = Some(behind);
            }
            Ok(None) => {}
            Err(_) => break,
        }
    }
    Ok(Drained::TimedOut {
        behind: last_behind.unwrap_or_else(|| last_sent.values().sum()),
        heard_learner: last_behind.is_some(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rally_bus::WorkerSequence;

    #[test]
    fn behind_counts_each_workers_uncounted_messages() {
        let mut status = Status::default();
        let seen = |last| WorkerSequence {
            first: 1,
            last,
            missing: 0,
        };
        status.sequences_by_worker.insert("a/0".into(), seen(10));
        status.sequences_by_worker.insert("a/1".into(), seen(3));
        // Another actor's worker of the same number is not ours.
        status.sequences_by_worker.insert("b/2".into(), seen(50));
        let sent = BTreeMap::from([(0, 10), (1, 5), (2, 4)]);
        // Worker 0 counted, worker 1 two behind, worker 2 never heard of.
        assert_eq!(behind(&status, "a", &sent), 2 + 4);
        status.sequences_by_worker.insert("a/1".into(), seen(5));
        status.sequences_by_worker.insert("a/2".into(), seen(4));
        assert_eq!(behind(&status, "a", &sent), 0);
    }
}

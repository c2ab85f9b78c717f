//! A worker's credit to send gradients: at most `gradients_in_flight` of its messages on their
//! way without the learner's receipt ([`GradientsAck`]). A learner that falls behind then makes
//! the workers wait here, in their own loop, instead of in a zenoh queue: zenoh closes a link
//! whose queue stays full for 5 s, and drops everything queued on it (docs/deploy.md).
//!
//! Receipts are cumulative (the highest sequence taken), so a lost one is made good by the
//! next. Only receipts of the learner incarnation a message was computed for count: messages
//! sent to a learner that died are never acknowledged, and a new one starts a fresh window.

use crate::link::LearnerLink;
use crate::ActorError;
use prost::Message;
use rally_bus::zenoh::pubsub::Subscriber;
use rally_bus::zenoh::Wait;
use rally_bus::{zenoh_error, GradientsAck, Keys, Session};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};
use tokio_util::sync::CancellationToken;

/// The newest receipt per worker of this actor.
#[derive(Debug, Default)]
pub struct Receipts {
    newest: Mutex<BTreeMap<u32, Receipt>>,
    arrived: Condvar,
    /// Receipt messages that did not decode (a peer speaking something else on our keys).
    pub malformed: AtomicU64,
    /// What receipts say of the bus session: whether a live learner still answers.
    pub link: LearnerLink,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Receipt {
    incarnation: u64,
    sequence: u64,
    /// The learner's version when it sent this receipt.
    version: u64,
}

/// How a wait for credit ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Credit {
    /// Fewer than the limit are on their way: send.
    Granted,
    /// No receipt came for the patience: the learner is gone or cut off; send anyway (the
    /// message costs nothing if nobody takes it, and a learner that comes back takes it).
    GaveUp,
    /// The actor follows another learner incarnation now (a restart): nobody will acknowledge
    /// this window; send (the learner drops the message, computed on the old weights, as
    /// `other_incarnation`).
    Superseded,
    /// The actor is stopping.
    Shutdown,
}

/// Where a worker's current window begins: its first message computed for `incarnation`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    pub incarnation: u64,
    pub first_sequence: u64,
}

impl Window {
    /// The window of message `sequence` computed for `incarnation`: the same as `previous`
    /// while the incarnation stays, a fresh one from `sequence` when it changes.
    pub fn next(previous: Option<Window>, incarnation: u64, sequence: u64) -> Window {
        match previous {
            Some(window) if window.incarnation == incarnation => window,
            _ => Window {
                incarnation,
                first_sequence: sequence,
            },
        }
    }
}

impl Receipts {
    /// Takes one receipt message for `worker`; a malformed one is counted and ignored.
    pub fn record(&self, worker: u32, payload: &[u8]) {
        let Ok(ack) = GradientsAck::decode(payload) else {
            self.malformed.fetch_add(1, Ordering::Relaxed);
            return;
        };
        self.link.heard();
        let mut newest = self.newest.lock().unwrap_or_else(|p| p.into_inner());
        newest.insert(
            worker,
            Receipt {
                incarnation: ack.incarnation,
                sequence: ack.sequence,
                version: ack.version,
            },
        );
        self.arrived.notify_all();
    }

    /// The newest version learner `incarnation` told any worker of this actor in a receipt:
    /// how far it is, for a weights receiver that wonders whether it missed some.
    pub fn learner_version(&self, incarnation: u64) -> Option<u64> {
        let newest = self.newest.lock().unwrap_or_else(|p| p.into_inner());
        newest
            .values()
            .filter(|r| r.incarnation == incarnation)
            .map(|r| r.version)
            .max()
    }

    /// The learner's version after it took `worker`'s message `sequence` (computed for
    /// `incarnation`), once a receipt says it did.
    pub fn taken_at(&self, worker: u32, incarnation: u64, sequence: u64) -> Option<u64> {
        let newest = self.newest.lock().unwrap_or_else(|p| p.into_inner());
        newest
            .get(&worker)
            .filter(|r| r.incarnation == incarnation && r.sequence >= sequence)
            .map(|r| r.version)
    }

    /// Waits until `worker` may send message `sequence` (of `window`): fewer than `limit` of
    /// its earlier messages lack a receipt. `limit` 0 never waits. Gives up after `patience`
    /// without a receipt for this worker, stops waiting as soon as `superseded` says the actor
    /// follows another learner than the window's, and returns at once on shutdown.
    #[allow(clippy::too_many_arguments)]
    pub fn wait_for_credit(
        &self,
        worker: u32,
        window: Window,
        sequence: u64,
        limit: u64,
        patience: Duration,
        shutdown: &CancellationToken,
        superseded: impl Fn() -> bool,
    ) -> Credit {
        if limit == 0 {
            return Credit::Granted;
        }
        let deadline = Instant::now() + patience;
        let mut newest = self.newest.lock().unwrap_or_else(|p| p.into_inner());
        loop {
            if unacknowledged(newest.get(&worker), window, sequence) < limit {
                return Credit::Granted;
            }
            if shutdown.is_cancelled() {
                return Credit::Shutdown;
            }
            if superseded() {
                return Credit::Superseded;
            }
            let now = Instant::now();
            if now >= deadline {
                return Credit::GaveUp;
            }
            // Short naps: a shutdown is seen within 50 ms even when no receipt comes.
            let nap = (deadline - now).min(Duration::from_millis(50));
            newest = self
                .arrived
                .wait_timeout(newest, nap)
                .map(|(guard, _)| guard)
                .unwrap_or_else(|p| p.into_inner().0);
        }
    }
}

/// Messages of a window before `sequence` without a receipt, given the newest receipt.
fn unacknowledged(newest: Option<&Receipt>, window: Window, sequence: u64) -> u64 {
    let before_window = window.first_sequence.saturating_sub(1);
    let settled = match newest {
        Some(r) if r.incarnation == window.incarnation => r.sequence.max(before_window),
        _ => before_window,
    };
    sequence.saturating_sub(1).saturating_sub(settled)
}

/// Subscribes to the receipts for every worker of actor `actor`, recorded into `receipts`
/// (the callback only decodes and stores: it never blocks zenoh's network threads).
pub fn subscribe(
    session: &Session,
    keys: &Keys,
    actor: &str,
    receipts: std::sync::Arc<Receipts>,
) -> Result<Subscriber<()>, ActorError> {
    let key = keys.acks_of_actor(actor);
    let keys = keys.clone();
    let actor = actor.to_string();
    session
        .declare_subscriber(&key)
        .callback(
            move |sample| match keys.worker_of_ack_key(&actor, sample.key_expr().as_str()) {
                Some(worker) => receipts.record(worker, &sample.payload().to_bytes()),
                None => {
                    receipts.malformed.fetch_add(1, Ordering::Relaxed);
                }
            },
        )
        .wait()
        .map_err(|err| zenoh_error("declare_subscriber", &key, err).into())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    fn ack(incarnation: u64, sequence: u64) -> Vec<u8> {
        GradientsAck {
            sequence,
            incarnation,
            version: 100 + sequence,
        }
        .encode_to_vec()
    }

    const QUICK: Duration = Duration::from_millis(30);

    #[test]
    fn a_worker_waits_once_its_limit_is_on_the_way() {
        let receipts = Receipts::default();
        let never = CancellationToken::new();
        let window = Window::next(None, 7, 1);
        let wait =
            |sequence| receipts.wait_for_credit(0, window, sequence, 2, QUICK, &never, || false);
        // Messages 1 and 2 go at once; 3 waits while neither has a receipt.
        assert_eq!(wait(1), Credit::Granted);
        assert_eq!(wait(2), Credit::Granted);
        assert_eq!(wait(3), Credit::GaveUp);
        receipts.record(0, &ack(7, 1));
        assert_eq!(wait(3), Credit::Granted);
        assert_eq!(wait(4), Credit::GaveUp);
        // Another incarnation's receipts, another worker's, and garbage do not count.
        receipts.record(0, &ack(8, 3));
        receipts.record(1, &ack(7, 3));
        receipts.record(0, b"\xff\xff\xff");
        assert_eq!(receipts.malformed.load(Ordering::Relaxed), 1);
        assert_eq!(wait(4), Credit::GaveUp);
        // The learner's version: the newest of its receipts, whichever worker got it.
        assert_eq!(receipts.learner_version(7), Some(103));
        assert_eq!(receipts.learner_version(8), Some(103));
        assert_eq!(receipts.learner_version(9), None);
        // Cumulative: a receipt for 3 settles 2 as well.
        receipts.record(0, &ack(7, 3));
        assert_eq!(receipts.taken_at(0, 7, 2), Some(103));
        assert_eq!(receipts.taken_at(0, 7, 4), None);
        assert_eq!(receipts.taken_at(0, 8, 3), None);
        assert_eq!(wait(5), Credit::Granted);
        // No limit: never waits.
        assert_eq!(
            receipts.wait_for_credit(0, window, 99, 0, QUICK, &never, || false),
            Credit::Granted
        );
    }

    #[test]
    fn a_new_learner_incarnation_opens_a_fresh_window() {
        let receipts = Receipts::default();
        let never = CancellationToken::new();
        let old = Window::next(None, 7, 1);
        assert_eq!(Window::next(Some(old), 7, 5), old);
        // Messages 1..=4 went to incarnation 7, which died without a receipt.
        let new = Window::next(Some(old), 9, 5);
        assert_eq!(new.first_sequence, 5);
        let wait =
            |sequence| receipts.wait_for_credit(0, new, sequence, 2, QUICK, &never, || false);
        assert_eq!(wait(5), Credit::Granted);
        assert_eq!(wait(6), Credit::Granted);
        assert_eq!(wait(7), Credit::GaveUp);
        // A worker still on the old window when the actor takes the new learner's weights
        // stops waiting at once instead of for the whole patience.
        let long = Duration::from_secs(30);
        let started = Instant::now();
        assert_eq!(
            receipts.wait_for_credit(0, old, 3, 2, long, &never, || true),
            Credit::Superseded
        );
        assert!(started.elapsed() < long);
    }

    #[test]
    fn a_receipt_or_a_shutdown_ends_the_wait() {
        let receipts = Arc::new(Receipts::default());
        let shutdown = CancellationToken::new();
        let window = Window::next(None, 1, 1);
        let long = Duration::from_secs(30);
        let sender = {
            let receipts = receipts.clone();
            std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(50));
                receipts.record(3, &ack(1, 1));
            })
        };
        assert_eq!(
            receipts.wait_for_credit(3, window, 2, 1, long, &shutdown, || false),
            Credit::Granted
        );
        sender.join().unwrap();
        let stopper = {
            let shutdown = shutdown.clone();
            std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(50));
                shutdown.cancel();
            })
        };
        assert_eq!(
            receipts.wait_for_credit(3, window, 3, 1, long, &shutdown, || false),
            Credit::Shutdown
        );
        stopper.join().unwrap();
    }
}

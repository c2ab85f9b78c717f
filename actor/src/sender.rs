//! The gradient sender: numbers a worker's gradient messages, waits for the learner's credit
//! (at most `gradients_in_flight` unacknowledged) and puts them on the worker's gradients key.

use crate::counters::ActorCounters;
use crate::credit::{Credit, Receipts, Window};
use crate::weights::LatestWeights;
use prost::Message;
use rally_bus::{put_reliable, Gradients, Incarnation, Keys, Session};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio_util::sync::CancellationToken;

/// How long a worker waits for a receipt before it sends on: a learner this silent is gone or
/// cut off (one under load answers within a few seconds: it has at most workers x
/// `gradients_in_flight` messages to take).
const RECEIPT_PATIENCE: Duration = Duration::from_secs(10);

/// One worker's way to the learner.
pub struct GradientSender {
    pub actor: String,
    pub worker: u32,
    pub session: Session,
    pub keys: Keys,
    /// Messages sent without the learner's receipt before the worker waits (0: no limit).
    pub gradients_in_flight: u64,
    pub counters: Arc<ActorCounters>,
    /// The learner's receipts for this actor's gradients.
    pub receipts: Arc<Receipts>,
    /// The weights the actor follows: they tell which learner incarnation is current.
    pub latest: Arc<LatestWeights>,
    /// Where this worker's window of unacknowledged messages begins.
    pub window: Option<Window>,
    pub shutdown: CancellationToken,
}

impl GradientSender {
    /// Sends `message` (gradients over `env_steps` steps, for the learner `incarnation` whose
    /// weights drove them) once the learner's credit allows; a failed put is only logged.
    /// Returns the message's sequence number.
    pub fn send(&mut self, mut message: Gradients, env_steps: u32) -> u64 {
        let incarnation = message.incarnation;
        let sequence = self.counters.next_sequence(self.worker);
        message.sequence = sequence;
        let bytes = message.encode_to_vec();
        let key = self.keys.grads(&self.actor, self.worker);
        self.counters
            .env_steps
            .fetch_add(u64::from(env_steps), Ordering::Relaxed);
        let window = Window::next(self.window, incarnation, sequence);
        self.window = Some(window);
        // A restarted learner never acknowledges what was sent to the old one: stop waiting
        // once the actor follows the new one.
        let superseded = || {
            self.latest
                .get()
                .and_then(|weights| Incarnation::of_weights(&weights))
                .is_some_and(|followed| followed.id != window.incarnation)
        };
        let credit = self.receipts.wait_for_credit(
            self.worker,
            window,
            sequence,
            self.gradients_in_flight,
            RECEIPT_PATIENCE,
            &self.shutdown,
            superseded,
        );
        if credit == Credit::GaveUp {
            tracing::warn!(
                worker = self.worker,
                "no receipt from the learner for {} s; sending gradients {sequence} anyway",
                RECEIPT_PATIENCE.as_secs()
            );
        }
        match put_reliable(&self.session, &key, bytes) {
            Ok(()) => {
                self.counters.sent(self.worker, sequence);
                self.receipts.link.sent(Instant::now());
            }
            Err(err) => tracing::warn!(
                worker = self.worker,
                "cannot publish gradients {sequence}: {err}"
            ),
        }
        sequence
    }
}

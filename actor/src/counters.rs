//! What the actor has done so far, shared with whoever started it, and its totals at the end.

use crate::drain::Drained;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// What the workers and the weights receiver have done so far (shared; atomics, and one lock
/// taken only when weights are refused).
#[derive(Debug, Default)]
pub struct ActorCounters {
    pub env_steps: AtomicU64,
    pub gradients_sent: AtomicU64,
    pub runs: AtomicU64,
    pub game_reconnects: AtomicU64,
    /// Weights messages taken from the subscription, and their delivery latency (publish to
    /// decoded here; same-host clocks, or synchronised ones, make it meaningful).
    pub weights_received: AtomicU64,
    pub weights_latency_us_sum: AtomicU64,
    pub weights_latency_us_max: AtomicU64,
    /// Learner incarnations followed (1 once the first weights came; +1 per learner restart).
    pub learner_incarnations: AtomicU64,
    /// Weights messages refused, by reason (`wrong_model`, `mismatch`, `non_finite`, ...).
    pub weights_refused: Mutex<BTreeMap<String, u64>>,
    /// Each worker's gradients sequence (`Gradients.sequence`): the last number given out, and
    /// the last one the bus took.
    sequences: Mutex<BTreeMap<u32, Sequence>>,
}

#[derive(Debug, Default, Clone, Copy)]
struct Sequence {
    numbered: u64,
    put: u64,
}

impl ActorCounters {
    pub(crate) fn record_weights_latency(&self, published_unix_ns: u64) {
        let now = rally_bus::unix_ns();
        if published_unix_ns == 0 || now < published_unix_ns {
            return;
        }
        let us = (now - published_unix_ns) / 1000;
        self.weights_received.fetch_add(1, Ordering::Relaxed);
        self.weights_latency_us_sum.fetch_add(us, Ordering::Relaxed);
        self.weights_latency_us_max.fetch_max(us, Ordering::Relaxed);
    }

    /// Mean weights delivery latency so far, ms.
    pub fn mean_weights_latency_ms(&self) -> Option<f64> {
        let n = self.weights_received.load(Ordering::Relaxed);
        (n > 0)
            .then(|| self.weights_latency_us_sum.load(Ordering::Relaxed) as f64 / n as f64 / 1000.0)
    }

    /// The sequence number of `worker`'s next gradients message (1 for its first). A number
    /// whose put fails is not given again: the learner sees the gap.
    pub(crate) fn next_sequence(&self, worker: u32) -> u64 {
        let mut sequences = self.sequences.lock().unwrap_or_else(|p| p.into_inner());
        let entry = sequences.entry(worker).or_default();
        entry.numbered += 1;
        entry.numbered
    }

    /// `worker`'s message `sequence` was put on the bus.
    pub(crate) fn sent(&self, worker: u32, sequence: u64) {
        self.gradients_sent.fetch_add(1, Ordering::Relaxed);
        let mut sequences = self.sequences.lock().unwrap_or_else(|p| p.into_inner());
        let entry = sequences.entry(worker).or_default();
        entry.put = entry.put.max(sequence);
    }

    /// The last sequence number each worker put on the bus (workers that sent nothing absent).
    pub fn last_sent(&self) -> BTreeMap<u32, u64> {
        let sequences = self.sequences.lock().unwrap_or_else(|p| p.into_inner());
        sequences
            .iter()
            .filter(|(_, s)| s.put > 0)
            .map(|(&worker, s)| (worker, s.put))
            .collect()
    }

    /// Weights refused so far, by reason.
    pub fn weights_refused(&self) -> BTreeMap<String, u64> {
        self.weights_refused
            .lock()
            .map(|counts| counts.clone())
            .unwrap_or_default()
    }

    pub(crate) fn report(&self, drained: Drained) -> ActorReport {
        ActorReport {
            drained,
            env_steps: self.env_steps.load(Ordering::Relaxed),
            gradients_sent: self.gradients_sent.load(Ordering::Relaxed),
            runs: self.runs.load(Ordering::Relaxed),
            game_reconnects: self.game_reconnects.load(Ordering::Relaxed),
            learner_incarnations: self.learner_incarnations.load(Ordering::Relaxed),
            weights_refused: self.weights_refused(),
        }
    }
}

/// Totals when an actor stops.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ActorReport {
    pub env_steps: u64,
    pub gradients_sent: u64,
    pub runs: u64,
    pub game_reconnects: u64,
    /// Learner incarnations whose weights the actor adopted (2 after one learner restart).
    pub learner_incarnations: u64,
    /// Weights messages refused, by reason.
    pub weights_refused: BTreeMap<String, u64>,
    /// Whether the learner counted the last gradients before the actor left the bus.
    pub drained: Drained,
}

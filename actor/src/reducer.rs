//! The host's reducer: with `reduce_parts` above 1, the workers hand it their gradients messages
//! instead of the bus; it sums each `reduce_parts` of them into one ([`GradientSum`]) and its own
//! sender puts that on worker 0's key, so the learner applies one update per sum.
//!
//! The workers wait while a full sum waits for the sender (which waits for the learner's
//! credit): a slow learner holds them back as `gradients_in_flight` does without a reducer.
//! A sum waits for its `reduce_parts` messages however long they take (any worker may give
//! several), so every update is of the same size whatever the machine's load; only the
//! actor's end sends a partial one.

use crate::sender::GradientSender;
use crate::weights::LatestWeights;
use rally_agent::reduce::GradientSum;
use rally_bus::{Dtype, Gradients};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::Duration;
use tokio_util::sync::CancellationToken;

/// How often a waiting worker or the sender looks at the shutdown token.
const NAP: Duration = Duration::from_millis(50);

/// What the reducer did, for the actor's last log line.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct ReducerReport {
    /// Worker messages that went into a sum.
    pub parts: u64,
    /// Sums handed to the sender.
    pub sums: u64,
    /// Parts thrown away because they were for a learner the actor no longer follows.
    pub discarded: u64,
}

/// One actor host's reducer, shared by its workers and its sender thread.
pub struct HostReducer {
    parts: u32,
    dtype: Dtype,
    latest: Arc<LatestWeights>,
    state: Mutex<State>,
    changed: Condvar,
}

#[derive(Default)]
struct State {
    sum: GradientSum,
    /// No worker adds any more: the last partial sum goes out, then the sender ends.
    closed: bool,
    report: ReducerReport,
}

impl HostReducer {
    /// A reducer of `parts` worker messages per sum (at least 2), put in `dtype`; `latest` says
    /// which learner incarnation the actor follows.
    pub fn new(parts: u32, dtype: Dtype, latest: Arc<LatestWeights>) -> HostReducer {
        HostReducer {
            parts: parts.max(2),
            dtype,
            latest,
            state: Mutex::new(State::default()),
            changed: Condvar::new(),
        }
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Adds one worker's message; waits while a full sum is not yet taken (until shutdown, after
    /// which it adds at once: nothing computed is dropped on the way out).
    pub fn add(&self, message: &Gradients, shutdown: &CancellationToken) {
        let mut state = self.lock();
        while state.sum.parts() >= self.parts && !shutdown.is_cancelled() {
            state = self
                .changed
                .wait_timeout(state, NAP)
                .map(|(guard, _)| guard)
                .unwrap_or_else(|p| p.into_inner().0);
        }
        if state
            .sum
            .incarnation()
            .is_some_and(|sum| sum != message.incarnation)
        {
            // A learner restarted: keep whichever of the two is for the one the actor follows.
            let followed = self.latest.get().map(|w| w.incarnation);
            if followed != Some(message.incarnation) {
                state.report.discarded += 1;
                return;
            }
            state.report.discarded += u64::from(state.sum.parts());
            state.sum = GradientSum::new();
        }
        if let Err(err) = state.sum.add(message) {
            tracing::warn!("the reducer refused a worker's gradients: {err}");
            return;
        }
        state.report.parts += 1;
        self.changed.notify_all();
    }

    /// The next sum to send: once it holds `parts` messages, or (closed) whatever it holds;
    /// `None` once closed and empty.
    fn next(&self) -> Option<Gradients> {
        let mut state = self.lock();
        loop {
            let full = state.sum.parts() >= self.parts;
            if full || (state.closed && state.sum.parts() > 0) {
                state.report.sums += 1;
                let sum = state.sum.take(self.dtype);
                self.changed.notify_all();
                return sum;
            }
            if state.closed {
                return None;
            }
            state = self
                .changed
                .wait_timeout(state, NAP)
                .map(|(guard, _)| guard)
                .unwrap_or_else(|p| p.into_inner().0);
        }
    }

    /// No more parts come (the workers have ended): the sender puts the last sum and ends.
    pub fn close(&self) {
        self.lock().closed = true;
        self.changed.notify_all();
    }

    pub fn report(&self) -> ReducerReport {
        self.lock().report
    }

    /// The sender thread's loop: puts each sum with `sender` (worker 0's key and credit) until
    /// [`HostReducer::close`] and the last sum.
    pub fn send_sums(&self, mut sender: GradientSender) {
        while let Some(mut message) = self.next() {
            message.worker = sender.worker;
            let env_steps = message.env_steps;
            sender.send(message, env_steps);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rally_bus::{Tensor, Weights};

    fn part(value: f32, incarnation: u64) -> Gradients {
        Gradients {
            model: "m".into(),
            incarnation,
            env_steps: 120,
            rollouts: 6,
            tensors: vec![Tensor {
                name: "w".into(),
                shape: vec![1],
                dtype: Dtype::F32 as i32,
                data: value.to_le_bytes().to_vec(),
            }],
            ..Default::default()
        }
    }

    fn value(message: &Gradients) -> f32 {
        f32::from_le_bytes(message.tensors[0].data[..4].try_into().unwrap())
    }

    fn following(incarnation: u64) -> Arc<LatestWeights> {
        let latest = Arc::new(LatestWeights::default());
        latest.store(Weights {
            incarnation,
            ..Default::default()
        });
        latest
    }

    #[test]
    fn each_sum_holds_parts_messages_and_the_last_partial_one_goes_out_on_close() {
        let reducer = HostReducer::new(3, Dtype::F32, following(1));
        let shutdown = CancellationToken::new();
        for v in [1.0, 2.0, 3.0] {
            reducer.add(&part(v, 1), &shutdown);
        }
        let first = reducer.next().unwrap();
        assert_eq!(
            (value(&first), first.env_steps, first.rollouts),
            (6.0, 360, 18)
        );
        reducer.add(&part(4.0, 1), &shutdown);
        reducer.close();
        let last = reducer.next().unwrap();
        assert_eq!((value(&last), last.env_steps), (4.0, 120));
        assert!(reducer.next().is_none());
        let report = reducer.report();
        assert_eq!((report.parts, report.sums, report.discarded), (4, 2, 0));
    }

    #[test]
    fn a_worker_waits_while_a_full_sum_is_not_taken() {
        let reducer = Arc::new(HostReducer::new(2, Dtype::F32, following(1)));
        let shutdown = CancellationToken::new();
        reducer.add(&part(1.0, 1), &shutdown);
        reducer.add(&part(1.0, 1), &shutdown);
        let waiting = {
            let (reducer, shutdown) = (reducer.clone(), shutdown.clone());
            std::thread::spawn(move || reducer.add(&part(5.0, 1), &shutdown))
        };
        std::thread::sleep(Duration::from_millis(200));
        assert!(!waiting.is_finished(), "the third part did not wait");
        assert_eq!(value(&reducer.next().unwrap()), 2.0);
        waiting.join().unwrap();
        reducer.close();
        assert_eq!(value(&reducer.next().unwrap()), 5.0);
    }

    #[test]
    fn after_a_learner_restart_only_the_followed_learners_parts_are_kept() {
        let latest = following(1);
        let reducer = HostReducer::new(4, Dtype::F32, latest.clone());
        let shutdown = CancellationToken::new();
        reducer.add(&part(1.0, 1), &shutdown);
        reducer.add(&part(2.0, 1), &shutdown);
        latest.store(Weights {
            incarnation: 2,
            ..Default::default()
        });
        // The new learner's first part replaces the old sum; a late part for the old one is
        // thrown away.
        reducer.add(&part(10.0, 2), &shutdown);
        reducer.add(&part(3.0, 1), &shutdown);
        reducer.close();
        let sum = reducer.next().unwrap();
        assert_eq!((sum.incarnation, value(&sum)), (2, 10.0));
        assert_eq!(reducer.report().discarded, 3);
    }
}

//! The host's own steps: with `local_steps` above 1, the workers hand it their gradients; it
//! takes an RMSProp step with each on the host's copy of the network (`rally_agent::local`),
//! which the workers act with, and its sender puts what `local_steps` steps changed on worker
//! 0's key, for the learner to add.
//!
//! One change is on its way at a time. Once the learner's receipt for it came, the host waits
//! for weights at least as new as that receipt's version (they hold the change) and takes them,
//! keeping the steps it took meanwhile; then the next change may go. A host more than
//! `AHEAD` changes' worth of steps ahead of the learner makes its workers wait, as a slow
//! learner holds workers back without it.

use crate::credit::Receipts;
use crate::sender::GradientSender;
use crate::weights::LatestWeights;
use rally_agent::local::{LocalError, LocalSteps, Rebase};
use rally_agent::{AgentError, ModelConfig};
use rally_bus::{unix_ns, Dtype, Gradients, Weights};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use tokio_util::sync::CancellationToken;

/// How often the sender looks at receipts, weights and the shutdown token.
const NAP: Duration = Duration::from_millis(5);
/// A worker waits while the host holds this many changes' worth of unsent steps.
const AHEAD: u32 = 4;
/// How long the sender waits for a change's receipt before it takes the learner's weights
/// anyway (the learner is gone or cut off; the change may be lost with it).
const RECEIPT_PATIENCE: Duration = Duration::from_secs(10);

/// What the host's steps came to, for the actor's last log line.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct LocalReport {
    /// Worker messages the host stepped with.
    pub steps: u64,
    /// Weights changes handed to the sender.
    pub changes: u64,
    /// The learner's weights taken (kept steps or a fresh start).
    pub rebases: u64,
    /// Steps lost because the learner restarted before their change reached it.
    pub dropped_steps: u64,
    /// Worker messages refused (for another learner incarnation, or not finite).
    pub refused: u64,
}

/// One actor host's optimizer, shared by its workers and its sender thread.
pub struct HostSteps {
    every: u32,
    dtype: Dtype,
    /// The learner's weights (the receiver's slot).
    learner: Arc<LatestWeights>,
    /// The host's weights, which the workers act with.
    host: Arc<LatestWeights>,
    state: Mutex<State>,
    changed: Condvar,
}

struct State {
    steps: LocalSteps,
    closed: bool,
    report: LocalReport,
}

/// The learner's weights message a rebase took.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Taken {
    incarnation: u64,
    version: u64,
    published_unix_ns: u64,
}

impl Taken {
    fn of(weights: &Weights) -> Taken {
        Taken {
            incarnation: weights.incarnation,
            version: weights.version,
            published_unix_ns: weights.published_unix_ns,
        }
    }
}

/// The change on its way to the learner.
#[derive(Debug, Clone, Copy)]
struct InFlight {
    incarnation: u64,
    sequence: u64,
    sent: Instant,
}

impl HostSteps {
    /// A host sending a change every `every` steps (at least 2) in `dtype`; it follows the
    /// learner's weights in `learner` and puts its own in `host`.
    pub fn new(
        every: u32,
        dtype: Dtype,
        model_cfg: &ModelConfig,
        learner: Arc<LatestWeights>,
        host: Arc<LatestWeights>,
    ) -> Result<HostSteps, AgentError> {
        Ok(HostSteps {
            every: every.max(2),
            dtype,
            learner,
            host,
            state: Mutex::new(State {
                steps: LocalSteps::new(model_cfg)?,
                closed: false,
                report: LocalReport::default(),
            }),
            changed: Condvar::new(),
        })
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn wait<'a>(&self, state: MutexGuard<'a, State>, nap: Duration) -> MutexGuard<'a, State> {
        self.changed
            .wait_timeout(state, nap)
            .map(|(guard, _)| guard)
            .unwrap_or_else(|p| p.into_inner().0)
    }

    /// Steps with one worker's message; waits while the host is `AHEAD` changes ahead of the
    /// learner (until shutdown, after which it steps at once: nothing computed is dropped on
    /// the way out).
    pub fn add(&self, message: &Gradients, shutdown: &CancellationToken) {
        let mut state = self.lock();
        while state.steps.unsent_steps() >= AHEAD * self.every && !shutdown.is_cancelled() {
            state = self.wait(state, Duration::from_millis(50));
        }
        match state.steps.step(message) {
            Ok(_) => {
                state.report.steps += 1;
                self.publish(&state);
            }
            // Computed on the weights of a learner that has since restarted.
            Err(LocalError::Incarnation { .. }) => state.report.refused += 1,
            Err(err) => {
                state.report.refused += 1;
                tracing::warn!("the host refused a worker's gradients: {err}");
            }
        }
        self.changed.notify_all();
    }

    /// The host's weights, for its workers.
    fn publish(&self, state: &State) {
        if let Some(weights) = state.steps.weights(unix_ns()) {
            self.host.store(weights);
        }
    }

    /// No more steps come (the workers have ended): the sender puts the last change and ends.
    pub fn close(&self) {
        self.lock().closed = true;
        self.changed.notify_all();
    }

    pub fn report(&self) -> LocalReport {
        self.lock().report
    }

    /// The sender thread's loop: takes the learner's weights when they hold every change
    /// sent, and puts a change with `sender` (worker 0's key and credit) every `every` steps,
    /// until [`HostSteps::close`] and the last change.
    pub fn send_changes(&self, mut sender: GradientSender, receipts: Arc<Receipts>) {
        let mut in_flight: Option<InFlight> = None;
        // The learner version whose weights hold the last change sent (from its receipt).
        let mut holds_changes_at: Option<u64> = None;
        let mut taken: Option<Taken> = None;
        loop {
            if let Some(change) = in_flight {
                if let Some(version) =
                    receipts.taken_at(sender.worker, change.incarnation, change.sequence)
                {
                    holds_changes_at = Some(version);
                    in_flight = None;
                } else if change.sent.elapsed() > RECEIPT_PATIENCE {
                    tracing::warn!(
                        "no receipt for weights change {} in {} s; following the learner's \
                         weights without it",
                        change.sequence,
                        RECEIPT_PATIENCE.as_secs()
                    );
                    holds_changes_at = Some(0);
                    in_flight = None;
                }
            }
            if let Some(weights) = self.learner.get() {
                let restarted = taken.is_some_and(|t| t.incarnation != weights.incarnation);
                let holds_ours = in_flight.is_none()
                    && holds_changes_at.is_none_or(|version| weights.version >= version);
                // After a receipt, weights the host already took are taken again: a change
                // the learner dropped (stale) left its version where they are.
                let new = taken != Some(Taken::of(&weights)) || holds_changes_at.is_some();
                if taken.is_none() || restarted || (holds_ours && new) {
                    if self.rebase(&weights) {
                        taken = Some(Taken::of(&weights));
                        holds_changes_at = None;
                        if restarted {
                            in_flight = None;
                        }
                    } else {
                        // Weights that cannot be stepped with (logged): look again later.
                        std::thread::sleep(Duration::from_secs(1));
                    }
                }
            }
            let mut state = self.lock();
            let unsent = state.steps.unsent_steps();
            let settled = in_flight.is_none() && holds_changes_at.is_none();
            if state.closed || (settled && unsent >= self.every) {
                if let Some(mut change) = state.steps.take_change(self.dtype) {
                    state.report.changes += 1;
                    let incarnation = change.incarnation;
                    drop(state);
                    change.worker = sender.worker;
                    let env_steps = change.env_steps;
                    let sequence = sender.send(change, env_steps);
                    in_flight = Some(InFlight {
                        incarnation,
                        sequence,
                        sent: Instant::now(),
                    });
                    continue;
                }
                if state.closed {
                    return;
                }
            }
            drop(self.wait(state, NAP));
        }
    }

    /// Takes the learner's `weights`; false when they cannot be taken (logged).
    fn rebase(&self, weights: &Weights) -> bool {
        let mut state = self.lock();
        match state.steps.rebase(weights) {
            Ok(rebase) => {
                state.report.rebases += 1;
                if let Rebase::Fresh { dropped_steps } = rebase {
                    state.report.dropped_steps += u64::from(dropped_steps);
                }
                self.publish(&state);
                self.changed.notify_all();
                true
            }
            Err(err) => {
                tracing::warn!(
                    "cannot take the learner's weights version {} for the host's steps: {err}",
                    weights.version
                );
                false
            }
        }
    }
}

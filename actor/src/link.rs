//! Whether the bus still carries anything between this actor and a learner that is alive: a
//! watchdog for the one failure nothing else heals (docs/reliability.md, "A session that
//! carries nothing").
//!
//! After a network cut that ends near zenoh's lease, zenoh 1.10 can come back with the two
//! peers seeing each other's liveliness tokens while neither's puts reach the other (seen once
//! in CI's run of tests/tests/multi_host.rs: "Unable to find transport for link event", then
//! no receipt and no gradient through for the test's remaining minute). A gradient that goes
//! without a receipt for `patience` while the learner's token was present the whole time is
//! that state: the actor ends with [`crate::ActorError::LinkStuck`] and `rally actor` opens a
//! fresh session. A learner that is gone (no token) is waited for, as before; a slow one still
//! sends receipts for what it takes, dropped messages included.

use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Whether the learner's token is present, and what this actor sent since its last receipt.
#[derive(Debug, Default)]
pub struct LearnerLink {
    state: Mutex<State>,
}

#[derive(Debug, Default)]
struct State {
    /// Since when the learner's liveliness token has been present (`None`: absent).
    present_since: Option<Instant>,
    /// The first gradients message put after the last thing heard from the learner.
    first_unanswered: Option<Instant>,
}

impl LearnerLink {
    fn state(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The learner's liveliness token appeared (`true`) or went (`false`).
    pub fn learner_present(&self, present: bool, now: Instant) {
        let mut state = self.state();
        state.present_since = match (present, state.present_since) {
            (true, Some(since)) => Some(since),
            (true, None) => Some(now),
            (false, _) => None,
        };
    }

    /// A receipt came: the learner answers. (Weights alone do not: they reach an actor whose
    /// gradients do not reach the learner just as well.)
    pub fn heard(&self) {
        self.state().first_unanswered = None;
    }

    /// A worker put a gradients message.
    pub fn sent(&self, now: Instant) {
        self.state().first_unanswered.get_or_insert(now);
    }

    /// How long a gradient has gone unanswered while the learner's token was present, when
    /// that is at least `patience` (`patience` zero: never).
    pub fn stuck(&self, patience: Duration, now: Instant) -> Option<Duration> {
        if patience.is_zero() {
            return None;
        }
        let state = self.state();
        let present = now.saturating_duration_since(state.present_since?);
        let unanswered = now.saturating_duration_since(state.first_unanswered?);
        let silent = present.min(unanswered);
        (silent >= patience).then_some(silent)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PATIENCE: Duration = Duration::from_secs(20);

    #[test]
    fn an_unanswered_gradient_to_a_present_learner_is_stuck_after_the_patience() {
        let link = LearnerLink::default();
        let t0 = Instant::now();
        let at = |s: u64| t0 + Duration::from_secs(s);
        link.learner_present(true, at(0));
        link.sent(at(1));
        link.sent(at(5)); // the first unanswered one counts
        assert_eq!(link.stuck(PATIENCE, at(20)), None);
        assert_eq!(link.stuck(PATIENCE, at(21)), Some(PATIENCE));
        // A receipt settles everything sent before it.
        link.heard();
        assert_eq!(link.stuck(PATIENCE, at(60)), None);
        link.sent(at(61));
        assert_eq!(link.stuck(PATIENCE, at(80)), None);
        assert_eq!(link.stuck(PATIENCE, at(81)), Some(PATIENCE));
        // Zero patience turns the watchdog off.
        assert_eq!(link.stuck(Duration::ZERO, at(500)), None);
    }

    #[test]
    fn an_absent_learner_is_waited_for_and_a_returning_one_gets_the_whole_patience() {
        let link = LearnerLink::default();
        let t0 = Instant::now();
        let at = |s: u64| t0 + Duration::from_secs(s);
        // Nothing sent, or no learner: never stuck.
        assert_eq!(link.stuck(PATIENCE, at(100)), None);
        link.sent(at(0));
        assert_eq!(link.stuck(PATIENCE, at(100)), None);
        // The learner comes back: its patience starts then, not at the old send.
        link.learner_present(true, at(100));
        assert_eq!(link.stuck(PATIENCE, at(119)), None);
        // A second appearance does not restart it; a disappearance does.
        link.learner_present(true, at(110));
        assert_eq!(link.stuck(PATIENCE, at(120)), Some(PATIENCE));
        link.learner_present(false, at(121));
        assert_eq!(link.stuck(PATIENCE, at(130)), None);
    }
}

//! Which learner process a message comes from: a random id drawn when the learner starts, and
//! its start time. A restarted learner is a new incarnation even when it resumes an older
//! checkpoint, so actors can tell its weights from a stale learner's and follow it at once.

use crate::Weights;
use std::fmt;

/// One learner process. `id` is never 0 (0 in a message means "no incarnation given").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Incarnation {
    pub id: u64,
    /// When the learner started (Unix time, ns): a later incarnation replaces an earlier one.
    pub started_unix_ns: u64,
}

impl Incarnation {
    /// A new incarnation starting now.
    pub fn draw() -> Incarnation {
        let id = loop {
            let id: u64 = rand::random();
            if id != 0 {
                break id;
            }
        };
        Incarnation {
            id,
            started_unix_ns: unix_ns(),
        }
    }

    /// The incarnation a weights message was published by; `None` when it names none.
    pub fn of_weights(weights: &Weights) -> Option<Incarnation> {
        (weights.incarnation != 0).then_some(Incarnation {
            id: weights.incarnation,
            started_unix_ns: weights.incarnation_started_unix_ns,
        })
    }

    /// Writes this incarnation into a weights message.
    pub fn stamp(self, weights: &mut Weights) {
        weights.incarnation = self.id;
        weights.incarnation_started_unix_ns = self.started_unix_ns;
    }

    /// Whether this learner started after `other` (and so replaces it).
    pub fn started_after(self, other: Incarnation) -> bool {
        self.started_unix_ns > other.started_unix_ns
    }
}

/// The id as 16 hex digits, as in the status JSON and the logs.
impl fmt::Display for Incarnation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:016x}", self.id)
    }
}

/// Now as Unix time in ns (0 if the clock is before 1970).
pub fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn incarnations_differ_and_round_trip_through_weights() {
        let first = Incarnation::draw();
        let second = Incarnation::draw();
        assert_ne!(first.id, second.id);
        assert_ne!(first.id, 0);
        let mut weights = Weights::default();
        assert_eq!(Incarnation::of_weights(&weights), None);
        second.stamp(&mut weights);
        assert_eq!(Incarnation::of_weights(&weights), Some(second));
        assert_eq!(format!("{first}").len(), 16);
    }

    #[test]
    fn the_later_start_replaces() {
        let old = Incarnation {
            id: 1,
            started_unix_ns: 100,
        };
        let new = Incarnation {
            id: 2,
            started_unix_ns: 200,
        };
        assert!(new.started_after(old));
        assert!(!old.started_after(new));
        assert!(!old.started_after(old));
    }
}

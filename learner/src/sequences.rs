//! Which gradients messages of each worker reached this learner: the numbers the actors stamp
//! on them (`Gradients.sequence`, 1, 2, 3, ... per worker), their gaps counted as missing.

use rally_bus::WorkerSequence;
use std::collections::BTreeMap;

/// The sequences of every worker this learner process has heard from.
#[derive(Debug, Default)]
pub struct Sequences {
    by_worker: BTreeMap<String, WorkerSequence>,
}

impl Sequences {
    /// Records that message `sequence` of `worker` (`<actor>/<worker>`) arrived, applied or
    /// dropped; returns how many of that worker's messages before it never came (usually 0).
    ///
    /// A number lower than the last one is a restarted actor of the same name numbering from 1
    /// again: a new first number, nothing missing. The first number heard from a worker may be
    /// above 1: its earlier messages went to an earlier learner, or were sent before this one
    /// subscribed; [`WorkerSequence::first`] keeps it, for whoever can tell the two apart.
    pub fn record(&mut self, worker: &str, sequence: u64) -> u64 {
        if sequence == 0 {
            // A sender from before sequences: nothing to tell.
            return 0;
        }
        let Some(seen) = self.by_worker.get_mut(worker) else {
            self.by_worker.insert(
                worker.to_string(),
                WorkerSequence {
                    first: sequence,
                    last: sequence,
                    missing: 0,
                },
            );
            return 0;
        };
        if sequence > seen.last {
            let gap = sequence - seen.last - 1;
            seen.missing += gap;
            seen.last = sequence;
            gap
        } else {
            seen.first = sequence;
            seen.last = sequence;
            0
        }
    }

    pub fn by_worker(&self) -> &BTreeMap<String, WorkerSequence> {
        &self.by_worker
    }

    /// Messages missing over all workers.
    pub fn missing(&self) -> u64 {
        self.by_worker.values().map(|s| s.missing).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_count_as_missing_and_a_restart_numbers_anew() {
        let mut sequences = Sequences::default();
        assert_eq!(sequences.record("a/0", 1), 0);
        assert_eq!(sequences.record("a/0", 2), 0);
        // 3 and 4 never came.
        assert_eq!(sequences.record("a/0", 5), 2);
        // Another worker, heard from first at 9 (its first 8 went elsewhere).
        assert_eq!(sequences.record("a/1", 9), 0);
        assert_eq!(sequences.missing(), 2);
        let a0 = sequences.by_worker()["a/0"];
        assert_eq!((a0.first, a0.last, a0.missing), (1, 5, 2));
        assert_eq!(sequences.by_worker()["a/1"].first, 9);

        // Actor a restarted: its worker 0 numbers from 1 again.
        assert_eq!(sequences.record("a/0", 1), 0);
        let a0 = sequences.by_worker()["a/0"];
        assert_eq!((a0.first, a0.last, a0.missing), (1, 1, 2));
        // A sender without sequences changes nothing.
        assert_eq!(sequences.record("old/0", 0), 0);
        assert!(!sequences.by_worker().contains_key("old/0"));
    }
}

//! Counting refused messages by reason, with logs that a flood of bad messages cannot flood.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// A reason a message is refused; its name is the key in counters and logs.
pub trait DropReason: Copy + Ord {
    fn name(self) -> &'static str;
}

/// Counts drops by reason and logs each reason at most once per interval (with the count
/// since the last line).
pub struct DropLog<R> {
    /// What is dropped, for the log line (`gradients`, `weights`).
    what: &'static str,
    counts: BTreeMap<R, u64>,
    unlogged: BTreeMap<R, (u64, Option<Instant>)>,
    interval: Duration,
}

impl<R: DropReason> DropLog<R> {
    pub fn new(what: &'static str, interval: Duration) -> DropLog<R> {
        DropLog {
            what,
            counts: BTreeMap::new(),
            unlogged: BTreeMap::new(),
            interval,
        }
    }

    /// Records one drop from `source` (the message's key) with its detail.
    pub fn record(&mut self, reason: R, source: &str, detail: &str) {
        *self.counts.entry(reason).or_default() += 1;
        let (pending, last) = self.unlogged.entry(reason).or_insert((0, None));
        *pending += 1;
        if last.is_none_or(|at| at.elapsed() >= self.interval) {
            tracing::warn!(
                reason = reason.name(),
                count = *pending,
                "dropped {} from {source}: {detail}",
                self.what
            );
            *pending = 0;
            *last = Some(Instant::now());
        }
    }

    /// Drops so far, by reason name.
    pub fn counts(&self) -> BTreeMap<String, u64> {
        self.counts
            .iter()
            .map(|(reason, count)| (reason.name().to_string(), *count))
            .collect()
    }

    pub fn count(&self, reason: R) -> u64 {
        self.counts.get(&reason).copied().unwrap_or(0)
    }

    pub fn total(&self) -> u64 {
        self.counts.values().sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
    enum Why {
        Stale,
        NonFinite,
        Malformed,
    }

    impl DropReason for Why {
        fn name(self) -> &'static str {
            match self {
                Why::Stale => "stale",
                Why::NonFinite => "non_finite",
                Why::Malformed => "malformed",
            }
        }
    }

    #[test]
    fn drops_are_counted_by_reason() {
        let mut log = DropLog::new("gradients", Duration::from_secs(60));
        log.record(Why::Stale, "k", "x");
        log.record(Why::Stale, "k", "x");
        log.record(Why::NonFinite, "k", "x");
        assert_eq!(log.count(Why::Stale), 2);
        assert_eq!(log.counts().get("non_finite"), Some(&1));
        assert_eq!(log.count(Why::Malformed), 0);
        assert_eq!(log.total(), 3);
    }
}

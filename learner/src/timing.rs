//! Where the learner thread's time goes, per stage of an update, for `rally bench learner`
//! (scale/): process-wide totals of nanoseconds and counts, two relaxed atomic adds per span.
//! A learner process has one model thread, so the totals are its.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// A stage of the learner thread's work.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Span {
    /// Protobuf decode of a gradients message, then its tensors checked against the network
    /// (names, shapes, sizes, finite values).
    Decode,
    /// The check of a message's loss terms and learning sums (its tensors are checked in Decode).
    Check,
    /// RMSProp over the parameters, reading the gradient from the message's bytes.
    Optimizer,
    /// The weights to a protobuf message (at most once per `weights_interval_ms`).
    Encode,
    /// The weights put on the bus.
    Publish,
    /// One gradients message taken, whole: the above but the weights, plus the receipt and
    /// the bookkeeping.
    Update,
}

const SPANS: usize = 6;

static NANOS: [AtomicU64; SPANS] = [const { AtomicU64::new(0) }; SPANS];
static COUNTS: [AtomicU64; SPANS] = [const { AtomicU64::new(0) }; SPANS];

/// Totals of one span since the process started.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Total {
    pub count: u64,
    pub seconds: f64,
}

/// Every span's totals.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Timings {
    pub decode: Total,
    pub check: Total,
    pub optimizer: Total,
    pub encode: Total,
    pub publish: Total,
    pub update: Total,
}

impl Timings {
    /// What happened between `earlier` and `self`.
    pub fn since(&self, earlier: &Timings) -> Timings {
        let d = |a: Total, b: Total| Total {
            count: a.count.saturating_sub(b.count),
            seconds: (a.seconds - b.seconds).max(0.0),
        };
        Timings {
            decode: d(self.decode, earlier.decode),
            check: d(self.check, earlier.check),
            optimizer: d(self.optimizer, earlier.optimizer),
            encode: d(self.encode, earlier.encode),
            publish: d(self.publish, earlier.publish),
            update: d(self.update, earlier.update),
        }
    }
}

/// Adds `since`'s elapsed time to `span`.
pub fn record(span: Span, since: Instant) {
    let nanos = since.elapsed().as_nanos().min(u128::from(u64::MAX)) as u64;
    NANOS[span as usize].fetch_add(nanos, Ordering::Relaxed);
    COUNTS[span as usize].fetch_add(1, Ordering::Relaxed);
}

/// The totals so far.
pub fn snapshot() -> Timings {
    let total = |span: Span| Total {
        count: COUNTS[span as usize].load(Ordering::Relaxed),
        seconds: NANOS[span as usize].load(Ordering::Relaxed) as f64 * 1e-9,
    };
    Timings {
        decode: total(Span::Decode),
        check: total(Span::Check),
        optimizer: total(Span::Optimizer),
        encode: total(Span::Encode),
        publish: total(Span::Publish),
        update: total(Span::Update),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spans_add_up_and_subtract() {
        let before = snapshot();
        record(Span::Publish, Instant::now());
        record(Span::Publish, Instant::now());
        let after = snapshot().since(&before);
        assert!(after.publish.count >= 2);
        assert!(after.publish.seconds >= 0.0);
    }
}

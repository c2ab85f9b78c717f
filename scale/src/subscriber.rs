//! A weights subscriber: one session (one simulated host that only reads weights) that times
//! each publication from the learner's stamp (`published_unix_ns`) to its arrival, and counts
//! what it received.

use crate::{ScaleError, WeightsHeader};
use prost::Message;
use rally_bus::zenoh::pubsub::Subscriber;
use rally_bus::zenoh::Wait;
use rally_bus::{unix_ns, zenoh_error, Keys, Session};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

#[derive(Debug, Default)]
struct Tally {
    recording: AtomicBool,
    received: AtomicU64,
    bytes: AtomicU64,
    /// Delivery latencies (ns) of the publications received while recording.
    latencies: Mutex<Vec<u64>>,
}

/// A running subscriber.
pub struct WeightsSubscriber {
    tally: Arc<Tally>,
    _subscriber: Subscriber<()>,
    _session: Session,
}

/// What a subscriber counted while recording.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Received {
    pub publications: u64,
    pub bytes: u64,
    pub latencies_ns: Vec<u64>,
}

impl WeightsSubscriber {
    pub fn start(session: Session, keys: &Keys) -> Result<WeightsSubscriber, ScaleError> {
        let tally = Arc::new(Tally::default());
        let key = keys.weights();
        let counted = tally.clone();
        let subscriber = session
            .declare_subscriber(&key)
            .callback(move |sample| {
                let arrived = unix_ns();
                if !counted.recording.load(Ordering::Relaxed) {
                    return;
                }
                let payload = sample.payload();
                counted.received.fetch_add(1, Ordering::Relaxed);
                counted
                    .bytes
                    .fetch_add(payload.len() as u64, Ordering::Relaxed);
                if let Ok(header) = WeightsHeader::decode(payload.to_bytes().as_ref()) {
                    if let Ok(mut latencies) = counted.latencies.lock() {
                        latencies.push(arrived.saturating_sub(header.published_unix_ns));
                    }
                }
            })
            .wait()
            .map_err(|err| zenoh_error("declare_subscriber", &key, err))?;
        Ok(WeightsSubscriber {
            tally,
            _subscriber: subscriber,
            _session: session,
        })
    }

    /// Starts counting (from zero).
    pub fn record(&self) {
        self.tally.recording.store(true, Ordering::Relaxed);
    }

    /// Stops counting and returns what was counted.
    pub fn take(&self) -> Received {
        self.tally.recording.store(false, Ordering::Relaxed);
        Received {
            publications: self.tally.received.swap(0, Ordering::Relaxed),
            bytes: self.tally.bytes.swap(0, Ordering::Relaxed),
            latencies_ns: self
                .tally
                .latencies
                .lock()
                .map(|mut l| std::mem::take(&mut *l))
                .unwrap_or_default(),
        }
    }
}

//! The learner's weights on the bus: put when the version changed (at most every
//! `weights_interval_ms`) or when an actor shows it is on another incarnation's weights, and
//! kept for the queryable that answers late joiners.

use crate::timing::{self, Span};
use crate::trainer::Trainer;
use crate::LearnerError;
use prost::Message;
use rally_bus::{put_lossy, put_reliable, unix_ns, BusError, Dtype, Incarnation, Keys, Session};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The newest encoded weights, shared with the queryable.
pub type LatestWeights = Arc<Mutex<Vec<u8>>>;

pub struct WeightsPublisher {
    key: String,
    incarnation: Incarnation,
    interval: Duration,
    dtype: Dtype,
    latest: LatestWeights,
    published_version: Option<u64>,
    last_put: Option<Instant>,
    /// An actor sent gradients of another incarnation: it missed our weights (they went out
    /// before its session reconnected), so put them again even if the version did not change.
    wanted: bool,
}

impl WeightsPublisher {
    /// A publisher whose queryable slot already holds the trainer's weights, so a query that
    /// arrives before the first put is answered.
    pub fn new(
        keys: &Keys,
        incarnation: Incarnation,
        interval: Duration,
        dtype: Dtype,
        trainer: &Trainer,
    ) -> WeightsPublisher {
        let publisher = WeightsPublisher {
            key: keys.weights(),
            incarnation,
            interval,
            dtype,
            latest: Arc::default(),
            published_version: None,
            last_put: None,
            wanted: false,
        };
        publisher.encode(trainer);
        publisher
    }

    /// The slot the queryable answers from.
    pub fn latest(&self) -> LatestWeights {
        self.latest.clone()
    }

    /// Asks for the weights to be put again at the next chance.
    pub fn want(&mut self) {
        self.wanted = true;
    }

    /// Puts the weights when the version changed or they were wanted, at most once per interval.
    pub fn publish_if_due(
        &mut self,
        session: &Session,
        trainer: &Trainer,
    ) -> Result<(), LearnerError> {
        let changed = self.published_version != Some(trainer.version());
        let waited = self.last_put.is_none_or(|at| at.elapsed() >= self.interval);
        if (changed || self.wanted) && waited {
            self.publish(session, trainer)?;
        }
        Ok(())
    }

    /// Puts the weights now, with Drop: a reader too slow to take them misses this version,
    /// not the learner's time (docs/bus.md, "Receipts").
    pub fn publish(&mut self, session: &Session, trainer: &Trainer) -> Result<(), LearnerError> {
        self.put(session, trainer, put_lossy)
    }

    /// Puts the last weights of this learner, with Block: no later version makes good a lost
    /// one, and a stopping learner can wait for its readers.
    pub fn publish_last(
        &mut self,
        session: &Session,
        trainer: &Trainer,
    ) -> Result<(), LearnerError> {
        self.put(session, trainer, put_reliable)
    }

    fn put(
        &mut self,
        session: &Session,
        trainer: &Trainer,
        put: fn(&Session, &str, Vec<u8>) -> Result<(), BusError>,
    ) -> Result<(), LearnerError> {
        let encoding = Instant::now();
        let bytes = self.encode(trainer);
        timing::record(Span::Encode, encoding);
        let putting = Instant::now();
        put(session, &self.key, bytes)?;
        timing::record(Span::Publish, putting);
        self.published_version = Some(trainer.version());
        self.last_put = Some(Instant::now());
        self.wanted = false;
        Ok(())
    }

    /// Encodes the weights stamped with the incarnation and the time, into the slot too.
    fn encode(&self, trainer: &Trainer) -> Vec<u8> {
        let mut weights = trainer.weights(self.dtype);
        self.incarnation.stamp(&mut weights);
        weights.published_unix_ns = unix_ns();
        let bytes = weights.encode_to_vec();
        if let Ok(mut slot) = self.latest.lock() {
            slot.clone_from(&bytes);
        }
        bytes
    }
}

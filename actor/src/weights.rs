//! The newest weights an actor has received, shared by its workers.

use rally_bus::Weights;
use std::sync::{Arc, Mutex};

/// A slot holding the newest weights; filled by the bus subscriber and the initial query, read
/// by each worker before a rollout.
#[derive(Default)]
pub struct LatestWeights {
    slot: Mutex<Option<Arc<Weights>>>,
}

impl LatestWeights {
    /// Stores weights from the subscription. They replace whatever is there, even an older
    /// version: a learner restarted without a checkpoint starts again from 0, and zenoh delivers
    /// one publisher's samples in order.
    pub fn publish(&self, weights: Weights) {
        if let Ok(mut slot) = self.slot.lock() {
            *slot = Some(Arc::new(weights));
        }
    }

    /// Stores weights from a query reply only if nothing newer arrived meanwhile.
    pub fn offer(&self, weights: Weights) {
        if let Ok(mut slot) = self.slot.lock() {
            if slot.as_ref().is_none_or(|w| w.version < weights.version) {
                *slot = Some(Arc::new(weights));
            }
        }
    }

    /// The newest weights, if any arrived.
    pub fn get(&self) -> Option<Arc<Weights>> {
        self.slot.lock().ok().and_then(|slot| slot.clone())
    }

    pub fn version(&self) -> Option<u64> {
        self.get().map(|w| w.version)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn weights(version: u64) -> Weights {
        Weights {
            version,
            ..Default::default()
        }
    }

    #[test]
    fn subscription_replaces_and_query_only_fills_with_newer() {
        let latest = LatestWeights::default();
        assert_eq!(latest.version(), None);
        latest.offer(weights(5));
        assert_eq!(latest.version(), Some(5));
        latest.offer(weights(3));
        assert_eq!(latest.version(), Some(5));
        latest.publish(weights(0));
        assert_eq!(
            latest.version(),
            Some(0),
            "a restarted learner's weights win"
        );
        latest.publish(weights(7));
        assert_eq!(latest.version(), Some(7));
    }
}

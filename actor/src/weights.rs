//! The newest accepted weights, shared by an actor's workers.

use rally_bus::Weights;
use std::sync::{Arc, Mutex};

/// A slot holding the newest weights that passed the guard; written by the weights receiver
/// only, read by each worker before a rollout.
#[derive(Default)]
pub struct LatestWeights {
    slot: Mutex<Option<Arc<Weights>>>,
}

impl LatestWeights {
    /// Replaces the weights (the receiver has decided they are the ones to follow).
    pub fn store(&self, weights: Weights) {
        if let Ok(mut slot) = self.slot.lock() {
            *slot = Some(Arc::new(weights));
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

    #[test]
    fn the_slot_holds_the_last_stored() {
        let latest = LatestWeights::default();
        assert_eq!(latest.version(), None);
        for version in [5, 3] {
            latest.store(Weights {
                version,
                ..Default::default()
            });
        }
        assert_eq!(latest.version(), Some(3));
    }
}

//! The key space of one run: everything lives under `rally/<run>/`.

use crate::{BusError, Incarnation};

/// The keys of one run (docs/bus.md lists them with their payloads and QoS).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    prefix: String,
}

impl Keys {
    /// Keys of the run `run` (one key chunk, e.g. `coast-2026-12-13`).
    pub fn new(run: &str) -> Result<Keys, BusError> {
        if !is_key_chunk(run) {
            return Err(BusError::BadRunName(run.into()));
        }
        Ok(Keys {
            prefix: format!("rally/{run}"),
        })
    }

    /// `rally/<run>`.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Protobuf [`Weights`](crate::Weights), put by the learner; also answered by its queryable.
    pub fn weights(&self) -> String {
        format!("{}/weights", self.prefix)
    }

    /// Protobuf [`Gradients`](crate::Gradients) of one worker.
    pub fn grads(&self, actor: &str, worker: u32) -> String {
        format!("{}/grads/{actor}/{worker}", self.prefix)
    }

    /// `<actor>/<worker>` of a gradients key of this run.
    pub fn worker_of_grads_key<'k>(&self, key: &'k str) -> Option<&'k str> {
        key.strip_prefix(&self.prefix)?.strip_prefix("/grads/")
    }

    /// Every worker's gradients (the learner's subscription).
    pub fn all_grads(&self) -> String {
        format!("{}/grads/**", self.prefix)
    }

    /// Protobuf [`GradientsAck`](crate::GradientsAck) on `acks/<actor>/<worker>`, put by the
    /// learner after each gradients message it took from `grads/<actor>/<worker>` (the
    /// worker's credit to send more): the receipt key answering `grads_key`, if that is one of
    /// this run's.
    pub fn ack_for_grads_key(&self, grads_key: &str) -> Option<String> {
        let worker = self.worker_of_grads_key(grads_key)?;
        Some(format!("{}/acks/{worker}", self.prefix))
    }

    /// The receipts for every worker of one actor process (its subscription).
    pub fn acks_of_actor(&self, actor: &str) -> String {
        format!("{}/acks/{actor}/*", self.prefix)
    }

    /// The worker number in an `acks/<actor>/<worker>` key of this run and actor.
    pub fn worker_of_ack_key(&self, actor: &str, key: &str) -> Option<u32> {
        key.strip_prefix(&self.prefix)?
            .strip_prefix("/acks/")?
            .strip_prefix(actor)?
            .strip_prefix('/')?
            .parse()
            .ok()
    }

    /// Protobuf [`RunStats`](crate::RunStats) of one worker, one message per finished run.
    pub fn stats(&self, actor: &str, worker: u32) -> String {
        format!("{}/stats/{actor}/{worker}", self.prefix)
    }

    /// Every worker's run statistics.
    pub fn all_stats(&self) -> String {
        format!("{}/stats/**", self.prefix)
    }

    /// The learner's [`Status`](crate::Status) as JSON text, once a second.
    pub fn status(&self) -> String {
        format!("{}/status", self.prefix)
    }

    /// Liveliness token of one learner process, named by its incarnation (16 hex digits): an
    /// actor follows weights of an incarnation only while this token is alive.
    pub fn alive_learner(&self, incarnation: Incarnation) -> String {
        format!("{}/alive/learner/{incarnation}", self.prefix)
    }

    /// Every learner's liveliness token (actors watch it; a learner watches it for a second
    /// learner under the same run name).
    pub fn all_alive_learners(&self) -> String {
        format!("{}/alive/learner/*", self.prefix)
    }

    /// The incarnation id in an `alive/learner/<incarnation>` key of this run.
    pub fn learner_of_alive_key(&self, key: &str) -> Option<u64> {
        let hex = key
            .strip_prefix(&self.prefix)?
            .strip_prefix("/alive/learner/")?;
        (hex.len() == 16)
            .then(|| u64::from_str_radix(hex, 16).ok())
            .flatten()
            .filter(|&id| id != 0)
    }

    /// Liveliness token of one actor process.
    pub fn alive_actor(&self, actor: &str) -> String {
        format!("{}/alive/actor/{actor}", self.prefix)
    }

    /// Every actor's liveliness token.
    pub fn all_alive_actors(&self) -> String {
        format!("{}/alive/actor/*", self.prefix)
    }

    /// The actor name in an `alive/actor/<actor>` key, if it is one of this run's.
    pub fn actor_of_alive_key(&self, key: &str) -> Option<String> {
        let rest = key
            .strip_prefix(&self.prefix)?
            .strip_prefix("/alive/actor/")?;
        is_key_chunk(rest).then(|| rest.to_string())
    }
}

/// Whether `name` can be one chunk of a key (actor and run names must be).
pub fn is_key_chunk(name: &str) -> bool {
    !name.is_empty()
        && !name
            .chars()
            .any(|c| matches!(c, '/' | '*' | '$' | '?' | '#') || c.is_whitespace())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_live_under_the_run_prefix() {
        let keys = Keys::new("coast-1").unwrap();
        assert_eq!(keys.weights(), "rally/coast-1/weights");
        assert_eq!(keys.grads("host-a", 3), "rally/coast-1/grads/host-a/3");
        assert_eq!(keys.stats("host-a", 0), "rally/coast-1/stats/host-a/0");
        assert_eq!(
            keys.ack_for_grads_key(&keys.grads("host-a", 3)).as_deref(),
            Some("rally/coast-1/acks/host-a/3")
        );
        assert_eq!(keys.ack_for_grads_key("rally/other/grads/host-a/3"), None);
        assert_eq!(
            keys.worker_of_ack_key("host-a", "rally/coast-1/acks/host-a/3"),
            Some(3)
        );
        // Another actor's receipts, whose name starts with ours, are not ours.
        assert_eq!(
            keys.worker_of_ack_key("host-a", "rally/coast-1/acks/host-ab/3"),
            None
        );
        assert_eq!(
            keys.worker_of_ack_key("host-a", "rally/coast-1/acks/host-a/x"),
            None
        );
        assert_eq!(keys.status(), "rally/coast-1/status");
        assert_eq!(keys.alive_actor("a"), "rally/coast-1/alive/actor/a");
        assert_eq!(
            keys.actor_of_alive_key("rally/coast-1/alive/actor/host-b"),
            Some("host-b".into())
        );
        assert_eq!(keys.actor_of_alive_key("rally/other/alive/actor/x"), None);
        assert_eq!(keys.actor_of_alive_key("rally/coast-1/alive/learner"), None);
        let learner = Incarnation {
            id: 0xab,
            started_unix_ns: 1,
        };
        let token = keys.alive_learner(learner);
        assert_eq!(token, "rally/coast-1/alive/learner/00000000000000ab");
        assert_eq!(keys.learner_of_alive_key(&token), Some(0xab));
        for bad in [
            "rally/coast-1/alive/learner",
            "rally/coast-1/alive/learner/ab",
            "rally/coast-1/alive/learner/000000000000000g",
            "rally/coast-1/alive/learner/0000000000000000",
            "rally/other/alive/learner/00000000000000ab",
        ] {
            assert_eq!(keys.learner_of_alive_key(bad), None, "{bad}");
        }
    }

    #[test]
    fn run_names_must_be_one_chunk() {
        for bad in ["", "a/b", "a*", "**", "a b", "$x"] {
            assert!(Keys::new(bad).is_err(), "{bad:?} accepted");
        }
    }
}

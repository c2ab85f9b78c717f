//! Which learner processes of a run are alive, from their liveliness tokens.
//!
//! Each learner declares `rally/<run>/alive/learner/<incarnation>` once it listens. A weights
//! message can claim any incarnation (anyone who reaches an actor's session can put one); a
//! token is held by a session that is up, and zenoh withdraws it when that session ends or its
//! lease runs out. Actors follow only incarnations whose token is alive (actor/src/guard.rs),
//! and a learner that sees another learner's token under its run name reports it.

use crate::{zenoh_error, BusError, Keys, Session};
use std::collections::BTreeSet;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;
use zenoh::pubsub::Subscriber;
use zenoh::sample::SampleKind;
use zenoh::Wait;

/// The incarnation ids whose learner token is alive. Cloning shares the set.
#[derive(Debug, Clone, Default)]
pub struct LiveLearners {
    ids: Arc<Mutex<BTreeSet<u64>>>,
}

/// One token that appeared or went, with the set after it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LearnerChange {
    pub id: u64,
    pub alive: bool,
    /// Every incarnation alive after this change.
    pub live: Vec<u64>,
}

impl LiveLearners {
    /// A fixed set (tests, or a caller with its own evidence).
    pub fn of(ids: impl IntoIterator<Item = u64>) -> LiveLearners {
        LiveLearners {
            ids: Arc::new(Mutex::new(ids.into_iter().collect())),
        }
    }

    fn lock(&self) -> MutexGuard<'_, BTreeSet<u64>> {
        self.ids.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Whether incarnation `id`'s token is alive.
    pub fn contains(&self, id: u64) -> bool {
        self.lock().contains(&id)
    }

    /// The incarnations alive, in id order.
    pub fn ids(&self) -> Vec<u64> {
        self.lock().iter().copied().collect()
    }

    /// Records that `id`'s token appeared (`alive`) or went; `None` when nothing changed.
    pub fn set(&self, id: u64, alive: bool) -> Option<LearnerChange> {
        let mut ids = self.lock();
        let changed = if alive {
            ids.insert(id)
        } else {
            ids.remove(&id)
        };
        changed.then(|| LearnerChange {
            id,
            alive,
            live: ids.iter().copied().collect(),
        })
    }

    /// Keeps a set from the run's learner tokens for as long as the returned subscriber lives
    /// (with history: tokens declared before it count too). `on_change` runs on zenoh's thread
    /// after each change: keep it short.
    pub fn watch(
        session: &Session,
        keys: &Keys,
        on_change: impl Fn(&LearnerChange) + Send + Sync + 'static,
    ) -> Result<(LiveLearners, Subscriber<()>), BusError> {
        let live = LiveLearners::default();
        let set = live.clone();
        let watched = keys.clone();
        let key = keys.all_alive_learners();
        let subscriber = session
            .liveliness()
            .declare_subscriber(&key)
            .history(true)
            .callback(move |sample| {
                let Some(id) = watched.learner_of_alive_key(sample.key_expr().as_str()) else {
                    return;
                };
                if let Some(change) = set.set(id, sample.kind() == SampleKind::Put) {
                    on_change(&change);
                }
            })
            .wait()
            .map_err(|err| zenoh_error("declare liveliness subscriber", &key, err))?;
        Ok((live, subscriber))
    }

    /// The tokens alive now, asked once: for a process that checks weights now and then (e.g.
    /// right after querying them) instead of watching all along.
    pub fn query(
        session: &Session,
        keys: &Keys,
        timeout: Duration,
    ) -> Result<LiveLearners, BusError> {
        let key = keys.all_alive_learners();
        let replies = session
            .liveliness()
            .get(&key)
            .timeout(timeout)
            .wait()
            .map_err(|err| zenoh_error("liveliness query", &key, err))?;
        let live = LiveLearners::default();
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                if let Some(id) = keys.learner_of_alive_key(sample.key_expr().as_str()) {
                    live.set(id, true);
                }
            }
        }
        Ok(live)
    }
}

/// The endpoints `session` listens on, as zenoh bound them: a `tcp/127.0.0.1:0` or
/// `quic/127.0.0.1:0` listener shows the port the OS gave it. Listeners on an unspecified
/// address (0.0.0.0) are listed per interface, without loopback.
pub fn listen_locators(session: &Session) -> Vec<String> {
    session
        .info()
        .locators()
        .wait()
        .into_iter()
        .map(|locator| locator.to_string())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{BusConfig, Incarnation};
    use std::time::Instant;

    fn loopback_listener(protocol: &str) -> Session {
        BusConfig {
            listen: vec![format!("{protocol}/127.0.0.1:0")],
            ..Default::default()
        }
        .open()
        .unwrap()
    }

    #[test]
    fn a_listener_on_port_zero_reports_the_port_it_got() {
        let session = loopback_listener("tcp");
        let locators = listen_locators(&session);
        assert_eq!(locators.len(), 1, "{locators:?}");
        let port: u16 = locators[0]
            .strip_prefix("tcp/127.0.0.1:")
            .and_then(|p| p.parse().ok())
            .unwrap_or_else(|| panic!("{locators:?}"));
        assert_ne!(port, 0);
        // Another session reaches it there.
        let other = BusConfig {
            connect: locators,
            ..Default::default()
        }
        .open()
        .unwrap();
        let zid = session.info().zid().wait();
        let deadline = Instant::now() + Duration::from_secs(10);
        while !other.info().peers_zid().wait().any(|peer| peer == zid) {
            assert!(Instant::now() < deadline, "never connected");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    #[test]
    fn learner_tokens_are_seen_coming_and_going_and_queried() {
        let keys = Keys::new("live").unwrap();
        let watcher = loopback_listener("tcp");
        let (tx, rx) = std::sync::mpsc::channel();
        let (live, _subscriber) = LiveLearners::watch(&watcher, &keys, move |change| {
            let _ = tx.send(change.clone());
        })
        .unwrap();
        let learner = BusConfig {
            connect: listen_locators(&watcher),
            ..Default::default()
        }
        .open()
        .unwrap();
        let incarnation = Incarnation::draw();
        let token = learner
            .liveliness()
            .declare_token(keys.alive_learner(incarnation))
            .wait()
            .unwrap();
        let came = rx.recv_timeout(Duration::from_secs(10)).expect("the token");
        assert_eq!(
            came,
            LearnerChange {
                id: incarnation.id,
                alive: true,
                live: vec![incarnation.id]
            }
        );
        assert!(live.contains(incarnation.id));
        let queried = LiveLearners::query(&watcher, &keys, Duration::from_secs(2)).unwrap();
        assert_eq!(queried.ids(), vec![incarnation.id]);
        drop(token);
        let went = rx.recv_timeout(Duration::from_secs(10)).expect("its end");
        assert!(!went.alive && went.live.is_empty(), "{went:?}");
        assert!(!live.contains(incarnation.id));
    }
}

//! The zenoh bus of a rally run: how sessions are opened (peer mode, explicit endpoints)
//! and the keys under `rally/<run>/` that learner and actors use.
//!
//! Every key, payload and QoS choice is listed in docs/bus.md; this crate is its code.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

pub use rally_proto::bus::{Dtype, Gradients, RunStats, Tensor, Weights};
pub use zenoh;
pub use zenoh::Session;

/// What can go wrong on the bus.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("zenoh config file {path}: {reason}")]
    ConfigFile { path: PathBuf, reason: String },
    #[error("zenoh config key {key} = {value}: {reason}")]
    ConfigKey {
        key: String,
        value: String,
        reason: String,
    },
    #[error("cannot open the zenoh session (listen {listen:?}, connect {connect:?}): {reason}")]
    Open {
        listen: Vec<String>,
        connect: Vec<String>,
        reason: String,
    },
    #[error("run name {0:?} is not a single key chunk (non-empty, no '/', '*', '$', '?' or '#')")]
    BadRunName(String),
    #[error("zenoh {what} on {key}: {reason}")]
    Zenoh {
        what: &'static str,
        key: String,
        reason: String,
    },
}

/// How to join the bus. Shared by the learner, the actors and the monitor.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BusConfig {
    /// Endpoints this peer listens on, e.g. `tcp/0.0.0.0:7447`. Empty: zenoh picks a random port.
    pub listen: Vec<String>,
    /// Endpoints of other peers to connect to, e.g. `tcp/10.0.0.5:7447`.
    pub connect: Vec<String>,
    /// Multicast scouting (finds peers on the LAN by itself). Off by default: explicit is safer.
    pub scouting: bool,
    /// A zenoh config file (json5) used as the base; the fields above override it.
    pub zenoh_config: Option<PathBuf>,
}

impl BusConfig {
    /// The zenoh configuration: the file (if any), then peer mode, scouting and endpoints.
    pub fn to_zenoh(&self) -> Result<zenoh::Config, BusError> {
        let mut config = match &self.zenoh_config {
            Some(path) => zenoh::Config::from_file(path).map_err(|err| BusError::ConfigFile {
                path: path.clone(),
                reason: err.to_string(),
            })?,
            None => zenoh::Config::default(),
        };
        set_json5(&mut config, "mode", "\"peer\"")?;
        let scouting = if self.scouting { "true" } else { "false" };
        set_json5(&mut config, "scouting/multicast/enabled", scouting)?;
        if !self.listen.is_empty() {
            set_json5(&mut config, "listen/endpoints", &json_list(&self.listen))?;
        }
        if !self.connect.is_empty() {
            set_json5(&mut config, "connect/endpoints", &json_list(&self.connect))?;
        }
        Ok(config)
    }

    /// Opens a zenoh session with this configuration (blocking; callable from any thread).
    pub fn open(&self) -> Result<Session, BusError> {
        let config = self.to_zenoh()?;
        zenoh::open(config).wait().map_err(|err| BusError::Open {
            listen: self.listen.clone(),
            connect: self.connect.clone(),
            reason: err.to_string(),
        })
    }
}

fn json_list(items: &[String]) -> String {
    serde_json::to_string(items).unwrap_or_else(|_| "[]".into())
}

fn set_json5(config: &mut zenoh::Config, key: &str, value: &str) -> Result<(), BusError> {
    config
        .insert_json5(key, value)
        .map_err(|err| BusError::ConfigKey {
            key: key.into(),
            value: value.into(),
            reason: err.to_string(),
        })
}

/// The key space of one run: everything lives under `rally/<run>/`.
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

    /// Protobuf [`Weights`], put by the learner; also answered by its queryable.
    pub fn weights(&self) -> String {
        format!("{}/weights", self.prefix)
    }

    /// Protobuf [`Gradients`] of one worker.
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

    /// Protobuf [`RunStats`] of one worker, one message per finished run.
    pub fn stats(&self, actor: &str, worker: u32) -> String {
        format!("{}/stats/{actor}/{worker}", self.prefix)
    }

    /// Every worker's run statistics.
    pub fn all_stats(&self) -> String {
        format!("{}/stats/**", self.prefix)
    }

    /// The learner's [`Status`] as JSON text, once a second.
    pub fn status(&self) -> String {
        format!("{}/status", self.prefix)
    }

    /// Liveliness token of the learner.
    pub fn alive_learner(&self) -> String {
        format!("{}/alive/learner", self.prefix)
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

/// Puts a big message (weights, gradients) so it is never dropped: congestion control Block
/// waits for room in the transmission queue instead of discarding, as zenoh's default Drop would.
pub fn put_reliable(session: &Session, key: &str, payload: Vec<u8>) -> Result<(), BusError> {
    session
        .put(key, payload)
        .congestion_control(CongestionControl::Block)
        .priority(Priority::Data)
        .wait()
        .map_err(|err| zenoh_error("put", key, err))
}

/// Puts a small message that may be dropped under congestion (status): the next one follows.
pub fn put_lossy(session: &Session, key: &str, payload: Vec<u8>) -> Result<(), BusError> {
    session
        .put(key, payload)
        .congestion_control(CongestionControl::Drop)
        .wait()
        .map_err(|err| zenoh_error("put", key, err))
}

/// Asks the bus for the latest weights (the learner's queryable) and returns the newest reply's
/// payload, or `None` when nobody answered within `timeout`.
pub fn query_latest_weights(
    session: &Session,
    keys: &Keys,
    timeout: Duration,
) -> Result<Option<Vec<u8>>, BusError> {
    let key = keys.weights();
    let replies = session
        .get(&key)
        .congestion_control(CongestionControl::Block)
        .timeout(timeout)
        .wait()
        .map_err(|err| zenoh_error("get", &key, err))?;
    let mut newest = None;
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            newest = Some(sample.payload().to_bytes().into_owned());
        }
    }
    Ok(newest)
}

/// A zenoh error with what was being done and on which key.
pub fn zenoh_error(what: &'static str, key: &str, err: zenoh::Error) -> BusError {
    BusError::Zenoh {
        what,
        key: key.into(),
        reason: err.to_string(),
    }
}

/// The learner's status, published as JSON under [`Keys::status`] so any zenoh tool prints it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Status {
    /// Weights version (gradients applied since the run began, across restarts).
    pub version: u64,
    /// Model identifier, e.g. `mnih/discrete`.
    pub model: String,
    /// Gradients applied by this learner process.
    pub updates_applied: u64,
    /// Gradients received by this learner process (applied or dropped).
    pub gradients_received: u64,
    /// Environment steps behind the applied gradients, whole run.
    pub env_steps: u64,
    /// Rates over the last status interval.
    pub updates_per_s: f64,
    pub env_steps_per_s: f64,
    /// Bytes of gradient messages received per applied update, last interval.
    pub bytes_per_update: f64,
    /// Mean staleness (version - base_version) of the gradients applied, last interval.
    pub mean_staleness: f64,
    /// Names of the actors whose liveliness tokens are present.
    pub actors_alive: Vec<String>,
    /// Gradients applied by this learner process, by `<actor>/<worker>`.
    pub applied_by_worker: BTreeMap<String, u64>,
    /// Gradients dropped, by reason (`stale`, `malformed`, `non_finite`, `wrong_model`, ...).
    pub dropped: BTreeMap<String, u64>,
    /// Driving figures over the most recent finished runs.
    pub recent: DrivingFigures,
    /// Seconds since this learner process started.
    pub uptime_s: f64,
}

impl Status {
    /// The JSON payload.
    pub fn to_json(&self) -> Vec<u8> {
        serde_json::to_vec(self).unwrap_or_default()
    }

    /// Parses a status payload; `None` when it is not a status.
    pub fn from_json(bytes: &[u8]) -> Option<Status> {
        serde_json::from_slice(bytes).ok()
    }

    /// Total of all dropped gradients.
    pub fn dropped_total(&self) -> u64 {
        self.dropped.values().sum()
    }
}

/// Averages over a window of finished runs: one definition, in the records crate.
pub use rally_runs::DrivingFigures;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_live_under_the_run_prefix() {
        let keys = Keys::new("coast-1").unwrap();
        assert_eq!(keys.weights(), "rally/coast-1/weights");
        assert_eq!(keys.grads("host-a", 3), "rally/coast-1/grads/host-a/3");
        assert_eq!(keys.stats("host-a", 0), "rally/coast-1/stats/host-a/0");
        assert_eq!(keys.status(), "rally/coast-1/status");
        assert_eq!(keys.alive_actor("a"), "rally/coast-1/alive/actor/a");
        assert_eq!(
            keys.actor_of_alive_key("rally/coast-1/alive/actor/host-b"),
            Some("host-b".into())
        );
        assert_eq!(keys.actor_of_alive_key("rally/other/alive/actor/x"), None);
        assert_eq!(keys.actor_of_alive_key("rally/coast-1/alive/learner"), None);
    }

    #[test]
    fn run_names_must_be_one_chunk() {
        for bad in ["", "a/b", "a*", "**", "a b", "$x"] {
            assert!(Keys::new(bad).is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn config_sets_peer_mode_scouting_and_endpoints() {
        let config = BusConfig {
            listen: vec!["tcp/127.0.0.1:7999".into()],
            connect: vec!["tcp/127.0.0.1:7998".into()],
            ..Default::default()
        }
        .to_zenoh()
        .unwrap();
        let json = format!("{config}");
        assert!(json.contains("tcp/127.0.0.1:7999"), "{json}");
        assert!(json.contains("tcp/127.0.0.1:7998"), "{json}");
        assert_eq!(config.get_json("mode").unwrap(), "\"peer\"");
        assert_eq!(
            config.get_json("scouting/multicast/enabled").unwrap(),
            "false"
        );
    }

    #[test]
    fn bad_endpoint_and_missing_file_are_errors() {
        let bad = BusConfig {
            listen: vec!["not an endpoint".into()],
            ..Default::default()
        };
        assert!(bad.to_zenoh().is_err());
        let missing = BusConfig {
            zenoh_config: Some("/nonexistent/zenoh.json5".into()),
            ..Default::default()
        };
        assert!(matches!(
            missing.to_zenoh(),
            Err(BusError::ConfigFile { .. })
        ));
    }

    #[test]
    fn status_round_trips_as_json() {
        let mut status = Status {
            version: 17,
            actors_alive: vec!["a".into()],
            ..Default::default()
        };
        status.dropped.insert("stale".into(), 2);
        let back = Status::from_json(&status.to_json()).unwrap();
        assert_eq!(back, status);
        assert_eq!(back.dropped_total(), 2);
        assert!(Status::from_json(b"not json").is_none());
    }

    #[test]
    fn two_peers_exchange_a_reliable_put() {
        let port = free_port();
        let learner = BusConfig {
            listen: vec![format!("tcp/127.0.0.1:{port}")],
            ..Default::default()
        }
        .open()
        .unwrap();
        let actor = BusConfig {
            connect: vec![format!("tcp/127.0.0.1:{port}")],
            ..Default::default()
        }
        .open()
        .unwrap();
        let keys = Keys::new("t").unwrap();
        let sub = learner.declare_subscriber(keys.all_grads()).wait().unwrap();
        let payload = vec![7u8; 3 << 20];
        // The subscription takes a moment to reach the other peer; retry the put until it lands.
        let deadline = std::time::Instant::now() + Duration::from_secs(5);
        let received = loop {
            put_reliable(&actor, &keys.grads("a", 0), payload.clone()).unwrap();
            if let Ok(Some(sample)) = sub.recv_timeout(Duration::from_millis(200)) {
                break sample;
            }
            assert!(std::time::Instant::now() < deadline, "no sample arrived");
        };
        assert_eq!(received.key_expr().as_str(), "rally/t/grads/a/0");
        assert_eq!(received.payload().to_bytes().as_ref(), payload.as_slice());
    }

    fn free_port() -> u16 {
        std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port()
    }
}

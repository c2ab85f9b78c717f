//! How the benchmark's sessions meet: through a zenoh router that every session connects to
//! (the learner as a peer, hosts and subscribers as clients, so every message goes through the
//! router: one copy of each weights version leaves the learner), or straight to the learner,
//! which listens (as `rally actor --connect` does; the learner sends every copy itself).

use crate::ScaleError;
use rally_bus::zenoh::{self, Wait};
use rally_bus::{listen_locators, one_line, BusConfig, BusError, Session};

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Topology {
    Router,
    Direct,
}

impl std::str::FromStr for Topology {
    type Err = String;
    fn from_str(s: &str) -> Result<Topology, String> {
        match s {
            "router" => Ok(Topology::Router),
            "direct" => Ok(Topology::Direct),
            other => Err(format!("{other:?}: router or direct")),
        }
    }
}

/// The bus of a benchmark: the router, when there is one.
pub struct Bus {
    pub topology: Topology,
    router: Option<(Session, String)>,
}

impl Bus {
    /// Starts a router on loopback (port 0: the OS picks) for [`Topology::Router`].
    pub fn start(topology: Topology) -> Result<Bus, ScaleError> {
        let router = match topology {
            Topology::Direct => None,
            Topology::Router => {
                let mut config = zenoh::Config::default();
                for (key, value) in [
                    ("mode", "\"router\""),
                    ("listen/endpoints", "[\"tcp/127.0.0.1:0\"]"),
                    ("scouting/multicast/enabled", "false"),
                ] {
                    config
                        .insert_json5(key, value)
                        .map_err(|err| ScaleError::Setup(format!("{key}: {err}")))?;
                }
                let session = zenoh::open(config).wait().map_err(|err| BusError::Open {
                    listen: vec!["tcp/127.0.0.1:0".into()],
                    connect: vec![],
                    reason: one_line(&err),
                })?;
                let endpoint = first_locator(&session)?;
                tracing::info!("zenoh router on {endpoint}");
                Some((session, endpoint))
            }
        };
        Ok(Bus { topology, router })
    }

    /// The learner's session and the endpoint everyone else connects to.
    pub fn learner_session(&self) -> Result<(Session, String), ScaleError> {
        match &self.router {
            Some((_, endpoint)) => {
                let session = BusConfig {
                    connect: vec![endpoint.clone()],
                    ..Default::default()
                }
                .open()?;
                Ok((session, endpoint.clone()))
            }
            None => {
                let session = BusConfig {
                    listen: vec!["tcp/127.0.0.1:0".into()],
                    ..Default::default()
                }
                .open()?;
                let endpoint = first_locator(&session)?;
                Ok((session, endpoint))
            }
        }
    }
}

/// A client session to `endpoint`: no listening, no gossip, every message through the
/// session it connected to.
pub fn client(endpoint: &str) -> Result<Session, ScaleError> {
    let mut config = BusConfig {
        connect: vec![endpoint.to_string()],
        ..Default::default()
    }
    .to_zenoh()?;
    config
        .insert_json5("mode", "\"client\"")
        .map_err(|err| ScaleError::Setup(format!("mode: {err}")))?;
    let session = zenoh::open(config).wait().map_err(|err| BusError::Open {
        listen: vec![],
        connect: vec![endpoint.to_string()],
        reason: one_line(&err),
    })?;
    Ok(session)
}

fn first_locator(session: &Session) -> Result<String, ScaleError> {
    listen_locators(session)
        .into_iter()
        .next()
        .ok_or_else(|| ScaleError::Setup("the session listens nowhere".into()))
}

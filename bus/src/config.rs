//! How to join the bus: peer mode, explicit endpoints, an optional zenoh config file.

use crate::error::one_line;
use crate::BusError;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::str::FromStr;
use zenoh::Wait;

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
        // Checked one by one first, so that a typo is named instead of zenoh's whole list.
        check_endpoints("listen", &self.listen)?;
        check_endpoints("connect", &self.connect)?;
        let mut config = match &self.zenoh_config {
            Some(path) => zenoh::Config::from_file(path).map_err(|err| BusError::ConfigFile {
                path: path.clone(),
                reason: one_line(&err),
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
    pub fn open(&self) -> Result<zenoh::Session, BusError> {
        let config = self.to_zenoh()?;
        let session = zenoh::open(config).wait().map_err(|err| BusError::Open {
            listen: self.listen.clone(),
            connect: self.connect.clone(),
            reason: one_line(&err),
        })?;
        // The bound endpoints, so that a listener on port 0 (the OS's choice, never a probed
        // port that another process may take meanwhile) can be found: tests and scripts read
        // this line.
        tracing::info!(
            "zenoh session {} listening on {}",
            session.info().zid().wait(),
            crate::listen_locators(&session).join(" ")
        );
        Ok(session)
    }
}

/// Refuses the first endpoint that is not `<protocol>/<address>[?<metadata>][#<config>]`.
fn check_endpoints(field: &'static str, endpoints: &[String]) -> Result<(), BusError> {
    match endpoints
        .iter()
        .find(|endpoint| zenoh::config::EndPoint::from_str(endpoint).is_err())
    {
        Some(bad) => Err(BusError::BadEndpoint {
            field,
            endpoint: bad.clone(),
        }),
        None => Ok(()),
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
            reason: one_line(&err),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn a_bad_endpoint_is_named_on_one_line() {
        let bad = BusConfig {
            listen: vec!["tcp/127.0.0.1:7000".into()],
            connect: vec!["tcp/127.0.0.1:7001".into(), "tcp:127.0.0.1:7447".into()],
            ..Default::default()
        };
        let err = bad.to_zenoh().unwrap_err();
        assert!(
            matches!(&err, BusError::BadEndpoint { field: "connect", endpoint } if endpoint == "tcp:127.0.0.1:7447"),
            "{err:?}"
        );
        let message = err.to_string();
        assert!(!message.contains('\n'), "{message}");
        assert!(!message.contains(".rs:"), "{message}");
        assert!(message.contains("\"tcp:127.0.0.1:7447\""), "{message}");
    }

    #[test]
    fn a_missing_file_is_an_error_naming_it() {
        let missing = BusConfig {
            zenoh_config: Some("/nonexistent/zenoh.json5".into()),
            ..Default::default()
        };
        let err = missing.to_zenoh().unwrap_err();
        assert!(matches!(err, BusError::ConfigFile { .. }), "{err:?}");
        assert!(err.to_string().contains("/nonexistent/zenoh.json5"));
        assert!(!err.to_string().contains(".rs:"), "{err}");
    }
}

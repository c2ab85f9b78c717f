//! What can go wrong on the bus, with zenoh's messages cut to one line.

use std::path::PathBuf;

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
    #[error(
        "bad zenoh {field} endpoint {endpoint:?}: expected <protocol>/<address>, e.g. tcp/10.0.0.5:7447"
    )]
    BadEndpoint {
        /// `listen` or `connect`.
        field: &'static str,
        endpoint: String,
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

/// A zenoh error with what was being done and on which key.
pub fn zenoh_error(what: &'static str, key: &str, err: zenoh::Error) -> BusError {
    BusError::Zenoh {
        what,
        key: key.into(),
        reason: one_line(&err),
    }
}

/// zenoh's error text on one line, without the source locations it appends to each cause
/// (` at /home/…/zenoh-config-1.10.2/src/lib.rs:123.`): they name files of our build machine,
/// not anything the user can change.
pub fn one_line(err: &dyn std::fmt::Display) -> String {
    let text = err.to_string().replace(['\n', '\r'], " ");
    let mut out = String::with_capacity(text.len());
    let mut rest = text.as_str();
    while let Some(at) = rest.find(" at ") {
        let after = &rest[at + 4..];
        let end = after.find(char::is_whitespace).unwrap_or(after.len());
        out.push_str(&rest[..at]);
        if !is_source_location(&after[..end]) {
            out.push_str(" at ");
            out.push_str(&after[..end]);
        }
        rest = &after[end..];
    }
    out.push_str(rest);
    out.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// `path/to/file.rs:123` (with or without a trailing dot).
fn is_source_location(token: &str) -> bool {
    token
        .trim_end_matches('.')
        .rsplit_once(':')
        .is_some_and(|(file, line)| {
            file.ends_with(".rs") && !line.is_empty() && line.bytes().all(|b| b.is_ascii_digit())
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn source_locations_are_cut_and_the_rest_kept() {
        let zenoh = "Endpoints must be of the form <protocol>/<address>: tcp:1 at \
                     /root/.cargo/registry/src/index/zenoh-protocol-1.10.2/src/core/endpoint.rs:615. \
                     - Caused by\nbad at home";
        assert_eq!(
            one_line(&zenoh),
            "Endpoints must be of the form <protocol>/<address>: tcp:1 - Caused by bad at home"
        );
        assert_eq!(one_line(&"plain"), "plain");
    }
}

//! Endpoints checked before a run starts: a `--connect` peer or a `--game` server that does
//! not answer would otherwise show up as a run that trains alone (zenoh keeps trying in the
//! background) or an actor that retries for ever, with a run folder left behind.
//!
//! The check is a TCP connect, retried until [`ANSWER_WITHIN`] has passed (a peer started a
//! moment after the run still counts). Endpoints that are not TCP (zenoh's `udp/`, `quic/`,
//! `unixsock-stream/`...) are not probed.

use crate::ClusterError;
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

/// How long an endpoint has to accept a TCP connection.
pub const ANSWER_WITHIN: Duration = Duration::from_secs(10);

/// Checks that every zenoh `connect` endpoint and every game server accepts a TCP connection
/// within `within` (counted from the start, for all of them together).
pub fn check_endpoints(
    connect: &[String],
    games: &[String],
    within: Duration,
) -> Result<(), ClusterError> {
    let deadline = Instant::now() + within;
    for endpoint in connect {
        if let Some(address) = tcp_address_of(endpoint) {
            probe(&address, deadline).map_err(|why| {
                ClusterError::Config(format!(
                    "--connect {endpoint}: nothing answered within {} s ({why}); is the address right and its peer running?",
                    within.as_secs_f64()
                ))
            })?;
        }
    }
    for game in games {
        probe(game, deadline).map_err(|why| {
            ClusterError::Config(format!(
                "--game {game}: no game server answered within {} s ({why}); is `rally game` (or another rally.game.v1 server) running there?",
                within.as_secs_f64()
            ))
        })?;
    }
    Ok(())
}

/// `HOST:PORT` of a zenoh endpoint that runs over TCP (`tcp/`, `tls/`, `ws/`), without its
/// metadata (`?...`) and configuration (`#...`) parts.
fn tcp_address_of(endpoint: &str) -> Option<String> {
    let (protocol, rest) = endpoint.split_once('/')?;
    if !matches!(protocol, "tcp" | "tls" | "ws") {
        return None;
    }
    let address = rest.split(['?', '#']).next().unwrap_or(rest);
    Some(address.to_string())
}

/// Connects to `address` until it accepts or `deadline` passes; the last reason otherwise.
fn probe(address: &str, deadline: Instant) -> Result<(), String> {
    loop {
        let why = match address.to_socket_addrs() {
            Ok(addrs) => match connect_any(addrs.collect(), deadline) {
                Ok(()) => return Ok(()),
                Err(why) => why,
            },
            Err(err) => format!("cannot resolve it: {err}"),
        };
        if Instant::now() >= deadline {
            return Err(why);
        }
        std::thread::sleep(Duration::from_millis(250).min(deadline - Instant::now()));
    }
}

/// One connect to each of `addrs`, each bounded by what is left until `deadline`.
fn connect_any(addrs: Vec<SocketAddr>, deadline: Instant) -> Result<(), String> {
    let mut why = "it resolves to no address".to_string();
    for addr in addrs {
        let left = deadline.saturating_duration_since(Instant::now());
        let timeout = left.clamp(Duration::from_millis(100), Duration::from_secs(2));
        match TcpStream::connect_timeout(&addr, timeout) {
            Ok(_) => return Ok(()),
            Err(err) => why = err.to_string(),
        }
    }
    Err(why)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zenoh_endpoints_give_their_tcp_address() {
        assert_eq!(
            tcp_address_of("tcp/127.0.0.1:7447").as_deref(),
            Some("127.0.0.1:7447")
        );
        assert_eq!(
            tcp_address_of("tls/learner.lan:7447?x=1#iface=eth0").as_deref(),
            Some("learner.lan:7447")
        );
        assert_eq!(tcp_address_of("udp/127.0.0.1:7447"), None);
        assert_eq!(tcp_address_of("quic/127.0.0.1:7447"), None);
    }

    #[test]
    fn a_listening_endpoint_passes_and_a_closed_one_is_named() {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let open = listener.local_addr().unwrap().to_string();
        let within = Duration::from_millis(300);
        check_endpoints(
            &[format!("tcp/{open}")],
            std::slice::from_ref(&open),
            within,
        )
        .unwrap();
        drop(listener);
        // A port that was just released: nothing listens there.
        let err = check_endpoints(&[], std::slice::from_ref(&open), within)
            .unwrap_err()
            .to_string();
        assert!(
            err.starts_with(&format!(
                "--game {open}: no game server answered within 0.3 s"
            )),
            "{err}"
        );
        let err = check_endpoints(&[format!("tcp/{open}")], &[], within)
            .unwrap_err()
            .to_string();
        assert!(err.contains(&format!("--connect tcp/{open}")), "{err}");
    }
}

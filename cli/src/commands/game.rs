//! `rally game`: serves the built-in rally game over the game-bridge protocol
//! (docs/game-bridge-protocol.md) until Ctrl-C or SIGTERM.

use anyhow::{Context, Result};
use rally_game_bridge::server::{self, ServerConfig, DEFAULT_LISTEN};
use rally_game_bridge::session::SessionLimits;
use std::net::SocketAddr;
use std::time::Duration;

#[derive(clap::Args)]
pub struct Args {
    /// Address to listen on, IP:PORT or, as the bus endpoints are written, tcp/IP:PORT.
    /// Loopback by default; use 0.0.0.0:PORT to accept other machines.
    #[arg(long, default_value = DEFAULT_LISTEN, value_name = "IP:PORT", value_parser = listen_address)]
    pub listen: SocketAddr,
    /// Stage for clients that do not name one: a built-in name (see `rally track`) or a file.
    #[arg(long, default_value = "coast")]
    pub track: String,
    /// Let clients name stage files on this machine's disk in their Hello.
    #[arg(long)]
    pub allow_stage_files: bool,
    /// Connections (game sessions) served at once; more are refused as busy. The default
    /// serves two actor workers of 6 games each (`--envs-per-worker`) with room to reconnect.
    #[arg(long, default_value_t = 16)]
    pub max_connections: usize,
    /// Close a client that sends nothing for this many seconds.
    #[arg(long, default_value_t = 60.0)]
    pub idle_timeout_s: f64,
    /// Largest image width or height a client may ask for, pixels.
    #[arg(long, default_value_t = 1024)]
    pub max_image_side: u32,
}

pub fn run(args: Args) -> Result<()> {
    anyhow::ensure!(
        args.max_connections > 0,
        "--max-connections must be at least 1"
    );
    let idle_timeout = Duration::try_from_secs_f64(args.idle_timeout_s)
        .ok()
        .filter(|timeout| !timeout.is_zero())
        .with_context(|| {
            format!(
                "--idle-timeout-s must be a positive number of seconds, got {}",
                args.idle_timeout_s
            )
        })?;
    let min_side = *SessionLimits::default().image_side.start();
    anyhow::ensure!(
        args.max_image_side >= min_side,
        "--max-image-side must be at least {min_side}"
    );
    if !args.listen.ip().is_loopback() {
        tracing::warn!(
            listen = %args.listen,
            "listening beyond loopback: anyone who reaches this port can drive the game"
        );
    }
    let config = ServerConfig {
        listen: args.listen,
        default_stage: args.track,
        allow_stage_files: args.allow_stage_files,
        max_connections: args.max_connections,
        idle_timeout,
        limits: SessionLimits {
            image_side: min_side..=args.max_image_side,
        },
    };
    server::serve_until_signal(config).context("the game server failed")
}

/// `IP:PORT`, or `tcp/IP:PORT` as every other `--listen` (a zenoh endpoint) spells it: the
/// game bridge is TCP, so both mean the same socket.
fn listen_address(text: &str) -> Result<SocketAddr, String> {
    text.strip_prefix("tcp/")
        .unwrap_or(text)
        .parse()
        .map_err(|_| format!("{text:?}: expected IP:PORT or tcp/IP:PORT, e.g. 0.0.0.0:7000"))
}

#[cfg(test)]
mod tests {
    use super::listen_address;

    #[test]
    fn listen_takes_the_bus_spelling_too() {
        let plain = listen_address("127.0.0.1:7000").unwrap();
        assert_eq!(listen_address("tcp/127.0.0.1:7000").unwrap(), plain);
        let err = listen_address("udp/127.0.0.1:7000").unwrap_err();
        assert!(err.contains("tcp/IP:PORT"), "{err}");
    }
}

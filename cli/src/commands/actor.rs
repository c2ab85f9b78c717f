//! `rally actor`: N workers driving games and publishing gradients, for a cluster across machines.

use super::run_config::{shutdown_on_signals, CommonArgs};
use anyhow::{bail, Context, Result};
use clap::Args as ClapArgs;
use rally_actor::ActorCounters;
use rally_bus::zenoh::Wait;
use rally_game_bridge::{ServerConfig, ServerHandle};
use std::sync::Arc;

#[derive(ClapArgs, Debug)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// This actor's name on the bus (default: <host>-<pid>).
    #[arg(long)]
    pub name: Option<String>,
    /// Worker threads, one game each.
    #[arg(long)]
    pub workers: Option<usize>,
    /// Game server address host:port (repeatable; worker i uses game i mod count).
    #[arg(long = "game", value_name = "HOST:PORT")]
    pub games: Vec<String>,
    /// Start one game server per worker inside this process instead of using --game.
    #[arg(long, conflicts_with = "games")]
    pub local_games: bool,
}

pub fn run(args: Args) -> Result<()> {
    let mut config = args.common.resolve()?;
    if let Some(name) = args.name {
        config.actor.name = name;
    }
    if let Some(workers) = args.workers {
        config.actor.workers = workers;
    }
    if !args.games.is_empty() {
        config.actor.games = args.games;
    }
    config.validate()?;
    let keys = config.keys()?;

    let local_servers = if args.local_games {
        let servers = start_local_games(config.actor.workers, &config.actor.stage)?;
        config.actor.games = servers.iter().map(|s| s.local_addr().to_string()).collect();
        servers
    } else {
        Vec::new()
    };
    if config.actor.games.is_empty() {
        bail!("no game servers: give --game HOST:PORT (repeatable) or --local-games");
    }

    let shutdown = shutdown_on_signals()?;
    let session = config.bus.open().context("cannot join the bus")?;
    tracing::info!(
        run = keys.prefix(),
        games = ?config.actor.games,
        "actor {} on the bus",
        config.actor.name
    );
    let counters = Arc::new(ActorCounters::default());
    let report = rally_actor::run(
        &session,
        &keys,
        &config.model,
        &config.a3c,
        &config.actor,
        counters,
        &shutdown,
    )?;
    drop(local_servers);
    if let Err(err) = session.close().wait() {
        tracing::warn!("closing the zenoh session: {err}");
    }
    println!(
        "actor stopped: {} env steps, {} gradients sent, {} runs, {} game reconnects",
        report.env_steps, report.gradients_sent, report.runs, report.game_reconnects
    );
    Ok(())
}

/// Game servers on loopback ephemeral ports, one per worker.
pub fn start_local_games(count: usize, stage: &str) -> Result<Vec<ServerHandle>> {
    (0..count)
        .map(|_| {
            let config = ServerConfig {
                listen: "127.0.0.1:0".parse().expect("a literal address"),
                default_stage: stage.to_string(),
                allow_stage_files: true,
                ..ServerConfig::default()
            };
            ServerHandle::spawn(config)
                .with_context(|| format!("cannot start a game server for {stage:?}"))
        })
        .collect()
}

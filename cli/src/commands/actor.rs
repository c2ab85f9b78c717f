//! `rally actor`: N workers driving games and publishing gradients, for a cluster across machines.

use super::shared::CommonArgs;
use super::values::at_least_one;
use crate::say;
use anyhow::{bail, Context, Result};
use clap::Args as ClapArgs;
use rally_actor::{ActorCounters, ActorError};
use rally_bus::zenoh::Wait;
use rally_cluster::local::start_local_games;
use rally_cluster::signals::shutdown_on_signals;
use std::sync::Arc;

#[derive(ClapArgs, Debug)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// This actor's name on the bus (default: <host>-<pid>).
    #[arg(long)]
    pub name: Option<String>,
    /// Worker threads, each driving --envs-per-worker games.
    #[arg(long, value_parser = at_least_one, allow_negative_numbers = true)]
    pub workers: Option<usize>,
    /// Game server address host:port (repeatable; game k of worker i is number
    /// i * envs_per_worker + k, modulo the count).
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
        let servers = start_local_games(
            config.actor.workers,
            config.actor.envs_per_worker,
            &config.actor.stage,
        )?;
        config.actor.games = servers.iter().map(|s| s.local_addr().to_string()).collect();
        servers
    } else {
        Vec::new()
    };
    if config.actor.games.is_empty() {
        bail!("no game servers: give --game HOST:PORT (repeatable) or --local-games");
    }

    let shutdown = shutdown_on_signals()?;
    let counters = Arc::new(ActorCounters::default());
    // A session that carries nothing from a learner that is alive (a zenoh state after some
    // network cuts, actor/src/link.rs) is closed and a fresh one opened: the workers start
    // again, their counters and gradient sequences go on.
    let report = loop {
        let session = config.bus.open().context("cannot join the bus")?;
        tracing::info!(
            run = keys.prefix(),
            games = ?config.actor.games,
            "actor {} on the bus",
            config.actor.name
        );
        let outcome = rally_actor::run(
            &session,
            &keys,
            &config.model,
            &config.a3c,
            &config.actor,
            counters.clone(),
            &shutdown,
        );
        if let Err(err) = session.close().wait() {
            tracing::warn!("closing the zenoh session: {err}");
        }
        match outcome {
            Err(err @ ActorError::LinkStuck { .. }) if !shutdown.is_cancelled() => {
                tracing::warn!("{err}; opening a fresh session");
            }
            outcome => break outcome?,
        }
    };
    drop(local_servers);
    say!(
        "actor stopped: {} env steps, {} gradients sent ({}), {} runs, {} game reconnects, \
         {} learner incarnations followed",
        report.env_steps,
        report.gradients_sent,
        report.drained,
        report.runs,
        report.game_reconnects,
        report.learner_incarnations
    );
    Ok(())
}

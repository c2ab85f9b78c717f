//! `rally monitor`: prints the learner's live status (version, rates, actors, driving figures).

use super::shared::CommonArgs;
use anyhow::{bail, Context, Result};
use clap::Args as ClapArgs;
use rally_bus::zenoh::Wait;
use rally_bus::Status;
use std::io::Write as _;
use std::time::{Duration, Instant};

#[derive(ClapArgs, Debug)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Print the status payloads as they come (JSON, one per line).
    #[arg(long)]
    pub json: bool,
    /// Exit after the first status.
    #[arg(long)]
    pub once: bool,
    /// Give up when no status arrives for this many seconds (0: wait forever).
    #[arg(long, default_value_t = 30.0)]
    pub timeout_s: f64,
}

pub fn run(args: Args) -> Result<()> {
    let config = args.common.resolve()?;
    let keys = config.keys()?;
    let session = config.bus.open().context("cannot join the bus")?;
    let endpoints = describe_endpoints(&config.bus);
    if !config.bus.connect.is_empty() {
        wait_for_a_peer(&session, &endpoints, PEER_WAIT)?;
    }
    let subscriber = session
        .declare_subscriber(keys.status())
        .wait()
        .map_err(|err| anyhow::anyhow!("cannot subscribe to {}: {err}", keys.status()))?;
    eprintln!("watching {} (Ctrl-C to stop)", keys.status());
    let timeout = (args.timeout_s > 0.0).then(|| Duration::from_secs_f64(args.timeout_s));
    let mut last_seen = Instant::now();
    loop {
        let sample = subscriber
            .recv_timeout(Duration::from_millis(250))
            .map_err(|err| anyhow::anyhow!("status subscription closed: {err}"))?;
        let Some(sample) = sample else {
            if timeout.is_some_and(|t| last_seen.elapsed() > t) {
                bail!(
                    "no status on {} for {:.0} s ({endpoints}): is a learner of run `{}` \
                     running there? (--timeout-s 0 waits forever)",
                    keys.status(),
                    args.timeout_s,
                    config.run
                );
            }
            continue;
        };
        last_seen = Instant::now();
        let bytes = sample.payload().to_bytes();
        let line = if args.json {
            String::from_utf8_lossy(&bytes).into_owned()
        } else {
            match Status::from_json(&bytes) {
                Some(status) => render(&status),
                None => {
                    eprintln!("not a status payload: {}", String::from_utf8_lossy(&bytes));
                    continue;
                }
            }
        };
        // SIGPIPE stays ignored here (zenoh's sockets), so a reader that has gone
        // (`rally monitor | head -1`) shows up as a broken pipe: end quietly, as `head` expects.
        let mut out = std::io::stdout().lock();
        match writeln!(out, "{line}").and_then(|()| out.flush()) {
            Err(err) if err.kind() == std::io::ErrorKind::BrokenPipe => return Ok(()),
            other => other.context("cannot write the status to stdout")?,
        }
        if args.once {
            return Ok(());
        }
    }
}

/// How long a monitor told to connect somewhere waits for that peer before saying it is not there.
const PEER_WAIT: Duration = Duration::from_secs(5);

/// The bus endpoints in words, for error messages.
fn describe_endpoints(bus: &rally_bus::BusConfig) -> String {
    let mut parts = Vec::new();
    if !bus.connect.is_empty() {
        parts.push(format!("connecting to {}", bus.connect.join(", ")));
    }
    if !bus.listen.is_empty() {
        parts.push(format!("listening on {}", bus.listen.join(", ")));
    }
    if parts.is_empty() {
        parts.push("no endpoint given, multicast scouting only".into());
    }
    parts.join("; ")
}

/// A wrong `--connect` would otherwise look like a quiet learner: fail early when no peer answers.
fn wait_for_a_peer(session: &rally_bus::Session, endpoints: &str, wait: Duration) -> Result<()> {
    let start = Instant::now();
    while start.elapsed() < wait {
        if session.info().peers_zid().wait().next().is_some() {
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    bail!(
        "no zenoh peer answered within {:.0} s ({endpoints}): is the address right and a learner running?",
        wait.as_secs_f64()
    )
}

fn render(s: &Status) -> String {
    let r = &s.recent;
    format!(
        "v{} {} | {:.1} upd/s {:.0} steps/s | {} env steps | staleness {:.1} | actors {} [{}] | dropped {} | runs {} (last {}: {:.0} m, {:.1} km/h, {:.1} hits/km)",
        s.version,
        s.model,
        s.updates_per_s,
        s.env_steps_per_s,
        s.env_steps,
        s.mean_staleness,
        s.actors_alive.len(),
        s.actors_alive.join(","),
        s.dropped_total(),
        r.runs_total,
        r.runs,
        r.mean_distance_m,
        r.mean_speed_kmh,
        r.hits_per_km
    ) + &rally_cluster::local::stages_part(s)
        + &s
        .learning
        .as_ref()
        .map(|l| format!(" | {l} | lr {:.2e}", s.learning_rate))
        .unwrap_or_default()
}

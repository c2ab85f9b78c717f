//! `rally monitor`: prints the learner's live status (version, rates, driving figures, learning
//! diagnostics) and each evaluation's line (`rally/<run>/evaluation`). Without --run it watches
//! every run on the bus (`rally/*/status`).

use super::shared::BusArgs;
use crate::say;
use anyhow::{bail, Context, Result};
use clap::Args as ClapArgs;
use rally_bus::zenoh::Wait;
use rally_bus::Status;
use rally_cluster::local::{status_lines, STATUS_LEGEND};
use rally_cluster::preflight::ANSWER_WITHIN;
use rally_evaluator::EvalStatus;
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(ClapArgs, Debug)]
pub struct Args {
    /// TOML config file (its [bus] section and run name); flags override its values.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub bus: BusArgs,
    /// Print the status payloads as they come (JSON, one per line).
    #[arg(long)]
    pub json: bool,
    /// Exit after the first status.
    #[arg(long)]
    pub once: bool,
    /// Give up when no status arrives for this many seconds, counted from the start (joining
    /// the bus included; a --connect peer must answer within 10 s, or this if shorter); 0:
    /// wait forever.
    #[arg(long, default_value_t = 30.0, value_name = "SECONDS")]
    pub timeout_s: f64,
}

pub fn run(args: Args) -> Result<()> {
    let timeout = if args.timeout_s == 0.0 {
        None
    } else {
        Some(
            Duration::try_from_secs_f64(args.timeout_s)
                .ok()
                .with_context(|| {
                    format!(
                        "--timeout-s must be 0 (wait forever) or a positive number of seconds, got {}",
                        args.timeout_s
                    )
                })?,
        )
    };
    let started = Instant::now();
    let config = rally_cluster::RunConfig::resolve(args.config.as_deref(), &args.bus.overrides())?;
    // A run named by --run or the config file's `run`; else every run on the bus.
    let named = args.bus.run.is_some() || config.run != rally_cluster::RunConfig::default().run;
    let key = if named {
        config.keys()?.status()
    } else {
        "rally/*/status".to_string()
    };
    let session = config.bus.open().context("cannot join the bus")?;
    let endpoints = describe_endpoints(&config.bus);
    if !config.bus.connect.is_empty() {
        // As `rally train` checks its endpoints: a wrong address fails within 10 s, or within
        // the timeout when that is shorter.
        let answer_within = timeout.map_or(ANSWER_WITHIN, |t| t.min(ANSWER_WITHIN));
        wait_for_a_peer(&session, &endpoints, started, answer_within)?;
    }
    let subscriber = session
        .declare_subscriber(&key)
        .wait()
        .map_err(|err| anyhow::anyhow!("cannot subscribe to {key}: {err}"))?;
    // The evaluator's figures (held-out stages), one line each as they come.
    let eval_key = key.replace("/status", "/evaluation");
    let evaluations = session
        .declare_subscriber(&eval_key)
        .wait()
        .map_err(|err| anyhow::anyhow!("cannot subscribe to {eval_key}: {err}"))?;
    eprintln!("watching {key} (Ctrl-C to stop)");
    if !args.json {
        eprintln!("{STATUS_LEGEND}");
    }
    let mut last_seen = started;
    loop {
        while let Ok(Some(sample)) = evaluations.try_recv() {
            if args.json {
                continue;
            }
            if let Some(evaluated) = EvalStatus::from_json(&sample.payload().to_bytes()) {
                if named {
                    say!("{}", evaluated.line());
                } else {
                    let key = sample.key_expr().as_str().replace("/evaluation", "/status");
                    say!("[{}] {}", run_of(&key), evaluated.line());
                }
            }
        }
        let sample = subscriber
            .recv_timeout(Duration::from_millis(250))
            .map_err(|err| anyhow::anyhow!("status subscription closed: {err}"))?;
        let Some(sample) = sample else {
            if timeout.is_some_and(|t| last_seen.elapsed() > t) {
                let which = if named {
                    format!("is a learner of run `{}` running there?", config.run)
                } else {
                    "is a learner running there? (--run NAME watches one run)".to_string()
                };
                bail!(
                    "no status on {key} within {} s ({endpoints}): {which} (--timeout-s 0 waits forever)",
                    args.timeout_s
                );
            }
            continue;
        };
        last_seen = Instant::now();
        let bytes = sample.payload().to_bytes();
        if args.json {
            say!("{}", String::from_utf8_lossy(&bytes));
        } else {
            let Some(status) = Status::from_json(&bytes) else {
                eprintln!("not a status payload: {}", String::from_utf8_lossy(&bytes));
                continue;
            };
            // Watching every run: each status says whose it is.
            let run = (!named).then(|| run_of(sample.key_expr().as_str()));
            for (i, line) in status_lines(&status).into_iter().enumerate() {
                match (&run, i) {
                    (Some(run), 0) => say!("[{run}] {line}"),
                    _ => say!("{line}"),
                }
            }
        }
        // A reader that has gone (`rally monitor | head -1`): nothing more to do.
        if args.once || crate::output::gone() {
            return Ok(());
        }
    }
}

/// `rally/<run>/status` -> `<run>`.
fn run_of(key: &str) -> &str {
    key.strip_prefix("rally/")
        .and_then(|rest| rest.strip_suffix("/status"))
        .unwrap_or(key)
}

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

/// A wrong `--connect` would otherwise look like a quiet learner: fail when no peer has
/// answered within `within` of `started`.
fn wait_for_a_peer(
    session: &rally_bus::Session,
    endpoints: &str,
    started: Instant,
    within: Duration,
) -> Result<()> {
    while started.elapsed() < within {
        if session.info().peers_zid().wait().next().is_some() {
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    bail!(
        "no zenoh peer answered within {} s ({endpoints}): is the address right and a learner running?",
        within.as_secs_f64()
    )
}

#[cfg(test)]
mod tests;

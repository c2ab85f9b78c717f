//! Logs through tracing-subscriber (RUST_LOG, default `info`) and the one-line error report.

use tracing_subscriber::EnvFilter;

/// Installs the global subscriber: RUST_LOG if set, else `info` for our crates and `warn` for
/// the libraries (zenoh is chatty at info).
pub fn init() {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| {
        EnvFilter::new("warn,rally=info,rally_sim=info,rally_game_bridge=info,rally_agent=info,rally_bus=info,rally_learner=info,rally_actor=info")
    });
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .init();
}

/// Prints an error as one line, then its causes, one per line.
pub fn print_error(err: &anyhow::Error) {
    eprintln!("error: {err}");
    for cause in err.chain().skip(1) {
        eprintln!("  caused by: {cause}");
    }
}

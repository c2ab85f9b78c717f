//! Logs through tracing-subscriber (RUST_LOG, default `info`) to stderr and, once a command
//! names one, to a log file in the run folder; plus the one-line error report.

use std::fs::File;
use std::io::{self, IsTerminal, Write};
use std::path::Path;
use std::sync::{Mutex, OnceLock};
use tracing_subscriber::fmt::MakeWriter;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::{EnvFilter, Layer};

/// The run's log file, set by [`also_to_file`]; until then the file layer writes nowhere.
static LOG_FILE: OnceLock<Mutex<File>> = OnceLock::new();

/// Installs the global subscriber: RUST_LOG if set, else `info` for our crates and `warn` for
/// the libraries (zenoh is chatty at info).
pub fn init() {
    let filter = || {
        EnvFilter::try_from_default_env().unwrap_or_else(|_| {
            EnvFilter::new("warn,rally=info,rally_sim=info,rally_game_bridge=info,rally_agent=info,rally_bus=info,rally_learner=info,rally_actor=info")
        })
    };
    // Colour only for a person at a terminal: redirected logs stay plain text.
    let stderr = tracing_subscriber::fmt::layer()
        .with_writer(io::stderr)
        .with_ansi(io::stderr().is_terminal())
        .with_target(false)
        .with_filter(filter());
    let file = tracing_subscriber::fmt::layer()
        .with_writer(RunLogWriter)
        .with_ansi(false)
        .with_filter(filter());
    tracing_subscriber::registry()
        .with(stderr)
        .with(file)
        .init();
}

/// From now on, log lines also go to `path` (appended). Only the first call takes effect: one
/// process writes one run.
pub fn also_to_file(path: &Path) -> io::Result<()> {
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)?;
    let _ = LOG_FILE.set(Mutex::new(file));
    Ok(())
}

/// Writes to the run's log file when there is one, else drops the bytes.
struct RunLogWriter;

impl Write for RunLogWriter {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        match LOG_FILE.get() {
            Some(file) => match file.lock() {
                Ok(mut file) => file.write(buf),
                Err(_) => Ok(buf.len()),
            },
            None => Ok(buf.len()),
        }
    }

    fn flush(&mut self) -> io::Result<()> {
        match LOG_FILE.get().map(|file| file.lock()) {
            Some(Ok(mut file)) => file.flush(),
            _ => Ok(()),
        }
    }
}

impl<'a> MakeWriter<'a> for RunLogWriter {
    type Writer = RunLogWriter;

    fn make_writer(&'a self) -> Self::Writer {
        RunLogWriter
    }
}

/// Prints an error as one line, then its causes, one per line. A cause whose text the line above
/// already says (errors that format their source into their own message) is not repeated.
pub fn print_error(err: &anyhow::Error) {
    for line in error_lines(err) {
        eprintln!("{line}");
    }
}

fn error_lines(err: &anyhow::Error) -> Vec<String> {
    let mut lines = vec![format!("error: {err}")];
    let mut said = err.to_string();
    for cause in err.chain().skip(1) {
        let text = cause.to_string();
        if !said.contains(&text) {
            lines.push(format!("  caused by: {text}"));
        }
        said = text;
    }
    lines
}

#[cfg(test)]
mod tests {
    use super::error_lines;
    use anyhow::Context;

    #[test]
    fn causes_already_in_the_message_are_not_repeated() {
        let io = std::io::Error::other("connection refused");
        let err = anyhow::Error::new(io)
            .context("cannot open session: connection refused")
            .context("cannot join the bus");
        assert_eq!(
            error_lines(&err),
            [
                "error: cannot join the bus",
                "  caused by: cannot open session: connection refused"
            ]
        );
    }

    #[test]
    fn distinct_causes_are_all_printed() {
        let err = Err::<(), _>(std::io::Error::other("disk full"))
            .context("writing checkpoint v7")
            .unwrap_err();
        assert_eq!(
            error_lines(&err),
            ["error: writing checkpoint v7", "  caused by: disk full"]
        );
    }
}

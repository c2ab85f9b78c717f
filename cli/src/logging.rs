//! Logs through tracing-subscriber to stderr and, once a command names one, to a log file in
//! the run folder; plus the one-line error report.
//!
//! The file gets INFO and up of our crates (RUST_LOG overrides). The terminal gets the same
//! for the services run alone (`rally learner`, `actor`, `game`: their stderr is their log),
//! and WARN and up for the commands a person watches (`rally train`, `eval`...), whose INFO
//! lines (`hello peer=...`, `client closed`) would bury the progress; RUST_LOG overrides
//! that too. Colour only for a terminal, and never with `NO_COLOR` set (no-color.org).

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

/// INFO of our crates, WARN of the libraries (zenoh is chatty at info).
const INFO: &str = "warn,rally=info,rally_sim=info,rally_game_bridge=info,rally_agent=info,rally_bus=info,rally_learner=info,rally_actor=info,rally_cluster=info,rally_eval=info";

/// Who reads the terminal's log lines.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Terminal {
    /// A service's log (INFO and up).
    Log,
    /// A person watching a command's own output (WARN and up).
    Quiet,
}

/// Installs the global subscriber.
pub fn init(terminal: Terminal) {
    let from_env = || EnvFilter::try_from_default_env().ok();
    let terminal_filter = from_env().unwrap_or_else(|| match terminal {
        Terminal::Log => EnvFilter::new(INFO),
        Terminal::Quiet => EnvFilter::new("warn"),
    });
    let stderr = tracing_subscriber::fmt::layer()
        .with_writer(io::stderr)
        .with_ansi(colour(
            io::stderr().is_terminal(),
            std::env::var_os("NO_COLOR"),
        ))
        .with_target(false)
        .with_filter(terminal_filter);
    let file = tracing_subscriber::fmt::layer()
        .with_writer(RunLogWriter)
        .with_ansi(false)
        .with_filter(from_env().unwrap_or_else(|| EnvFilter::new(INFO)));
    tracing_subscriber::registry()
        .with(stderr)
        .with(file)
        .init();
}

/// Whether log lines are coloured: at a terminal, unless `NO_COLOR` is set to anything but
/// the empty string.
fn colour(terminal: bool, no_color: Option<std::ffi::OsString>) -> bool {
    terminal && no_color.is_none_or(|v| v.is_empty())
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
    use super::{colour, error_lines};
    use anyhow::Context;

    #[test]
    fn no_color_turns_colour_off_at_a_terminal() {
        assert!(colour(true, None));
        assert!(colour(true, Some("".into())), "an empty NO_COLOR is unset");
        assert!(!colour(true, Some("1".into())));
        assert!(!colour(false, None));
    }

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

//! What the commands print on stdout goes through [`say!`], which never panics where
//! `println!` would. A reader that has gone (`rally eval ... | head -1`) or a stdout that
//! cannot take the text (`> /dev/full`) stops the printing, not the work: an evaluation still
//! writes its files. At the end, [`finish`] turns a full stdout into one error line and a
//! failure; a closed pipe ends quietly, as `head` expects.

use std::io::{self, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::OnceLock;

/// Set once stdout failed: nothing more is written to it.
static GONE: AtomicBool = AtomicBool::new(false);
/// The first failure that was not a closed pipe.
static FAILED: OnceLock<String> = OnceLock::new();

/// Prints one line on stdout, like `println!`, without panicking when stdout fails.
#[macro_export]
macro_rules! say {
    () => {
        $crate::output::line(format_args!(""))
    };
    ($($arg:tt)*) => {
        $crate::output::line(format_args!($($arg)*))
    };
}

/// Writes `text` and a newline to stdout, flushed (a line is what a reader waits for).
pub fn line(text: std::fmt::Arguments<'_>) {
    if GONE.load(Ordering::Relaxed) {
        return;
    }
    let mut out = io::stdout().lock();
    if let Err(err) = writeln!(out, "{text}").and_then(|()| out.flush()) {
        GONE.store(true, Ordering::Relaxed);
        if err.kind() != io::ErrorKind::BrokenPipe {
            let _ = FAILED.set(err.to_string());
        }
    }
}

/// Whether stdout has gone (a command with nothing else to do may stop).
pub fn gone() -> bool {
    GONE.load(Ordering::Relaxed)
}

/// The error a failed stdout leaves the command with, if any (a closed pipe is none).
pub fn finish() -> Option<String> {
    FAILED
        .get()
        .map(|err| format!("error: cannot write to stdout: {err}"))
}

//! Ctrl-C and SIGTERM as a cancellation token for the services of one process.

use crate::ClusterError;
use tokio_util::sync::CancellationToken;

/// A token cancelled by the first Ctrl-C or SIGTERM; a second one exits at once.
pub fn shutdown_on_signals() -> Result<CancellationToken, ClusterError> {
    let token = CancellationToken::new();
    let handler_token = token.clone();
    ctrlc::set_handler(move || {
        if handler_token.is_cancelled() {
            eprintln!("second interrupt: exiting without a clean shutdown");
            std::process::exit(130);
        }
        eprintln!("stopping (Ctrl-C again to exit at once)...");
        handler_token.cancel();
    })
    .map_err(|err| {
        ClusterError::Process(format!("cannot install the Ctrl-C/SIGTERM handler: {err}"))
    })?;
    Ok(token)
}

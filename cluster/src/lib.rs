//! Orchestration of rally runs, below the command line: the run configuration and its layers,
//! the preflight checks, the embedded local cluster of `rally train` and its evaluator. The
//! studies of what a run trained (experiments, explain, predict, pictures) are `rally-studies`.
//!
//! - [`config`]: [`RunConfig`] = `rally train` defaults, then a TOML file, then [`Overrides`].
//! - [`preflight`]: the `--connect` peers and `--game` servers checked before a run starts.
//! - [`local`]: one process running a learner, an actor and its game servers on loopback.
//! - [`embedded_eval`]: the evaluator thread of `rally train` and its final evaluation.
//! - [`signals`], [`time`]: Ctrl-C/SIGTERM as a cancellation token; UTC names for folders.

pub mod config;
pub mod embedded_eval;
mod error;
pub mod local;
pub mod preflight;
pub mod signals;
pub mod time;

pub use config::{Overrides, RunConfig, TrainLimits};
pub use error::ClusterError;

/// `Result` with a [`ClusterError`].
pub type Result<T, E = ClusterError> = std::result::Result<T, E>;

//! Orchestration of rally runs, below the command line: the run configuration and its layers,
//! the embedded local cluster of `rally train`, policies from run folders, the experiments.
//!
//! - [`config`]: [`RunConfig`] = `rally train` defaults, then a TOML file, then [`Overrides`].
//! - [`local`]: one process running a learner, an actor and its game servers on loopback.
//! - [`embedded_eval`]: the evaluator thread of `rally train` and its final evaluation.
//! - [`policy`]: a checkpoint (or a run folder's newest) as a network, with its action repeat.
//! - [`experiment`]: trains variants of one factor and compares them; the speed-limit study.
//! - [`explain`]: guided backpropagation pictures along one run of a policy.
//! - [`predict`]: a policy run open-loop on a folder of images.
//! - [`pictures`]: a run folder's pictures (`rally plot`).
//! - [`drive`]: one run of the expert driver, optionally recorded as a GIF.
//! - [`bench`]: the compute limit of training on this machine.
//! - [`signals`], [`time`]: Ctrl-C/SIGTERM as a cancellation token; UTC names for folders.

pub mod bench;
pub mod config;
pub mod drive;
pub mod embedded_eval;
mod error;
pub mod experiment;
pub mod explain;
pub mod local;
pub mod pictures;
pub mod policy;
pub mod predict;
pub mod preflight;
pub mod signals;
pub mod time;

pub use config::{Overrides, RunConfig, TrainLimits};
pub use error::ClusterError;

/// `Result` with a [`ClusterError`].
pub type Result<T, E = ClusterError> = std::result::Result<T, E>;

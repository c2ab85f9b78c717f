//! The studies of trained policies, above the orchestration: the paper's comparisons and the
//! pictures and figures made from run folders, checkpoints, stages and images.
//!
//! - [`experiment`]: trains variants of one factor and compares them; the generalisation and
//!   speed-limit studies.
//! - [`policy`]: a checkpoint (or a run folder's best or newest) as a network, with its action
//!   repeat (`rally eval`, the experiments, explain, predict).
//! - [`explain`]: guided backpropagation pictures along one run of a policy.
//! - [`predict`]: a policy run open-loop on a folder of images.
//! - [`pictures`]: a run folder's pictures (`rally plot`).
//! - [`drive`]: one run of the expert driver, optionally recorded as a GIF.
//! - [`bench`]: the compute limit of training on this machine.

pub mod bench;
pub mod drive;
mod error;
pub mod experiment;
pub mod explain;
pub mod pictures;
pub mod policy;
pub mod predict;

pub use error::StudyError;

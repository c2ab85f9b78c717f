//! Simulated actor hosts and weights subscribers for measuring one learner: real-sized gradient
//! messages and real zenoh sessions against the real learner service (`rally bench learner`).
//!
//! [`bench::run_case`] starts the learner (learner crate) in-process on a bus of its own
//! ([`topology`]: through a zenoh router, or every session straight to the learner), K
//! synthetic workers on H hosts ([`host`]: no network compute, the actors' message types,
//! receipts and credit) and N weights subscribers ([`subscriber`]), and returns the
//! [`bench::Figures`]: applied updates/s, the learner's time per update by stage, weights
//! delivery, staleness. [`report`] prints them as tables. docs/scaling.md reads them.

pub mod bench;
pub mod host;
pub mod report;
pub mod subscriber;
pub mod topology;

pub use bench::{run_case, Case, Figures, Setup};
pub use topology::Topology;

/// What stops a benchmark.
#[derive(Debug, thiserror::Error)]
pub enum ScaleError {
    #[error(transparent)]
    Bus(#[from] rally_bus::BusError),
    #[error("network: {0}")]
    Agent(#[from] rally_agent::AgentError),
    #[error("learner: {0}")]
    Learner(String),
    #[error("{0}")]
    Setup(String),
}

/// The weights message without its tensors (prost skips them): what a host or subscriber
/// needs of each publication, without decoding 5 MB.
#[derive(Clone, PartialEq, prost::Message)]
pub struct WeightsHeader {
    #[prost(uint64, tag = "1")]
    pub version: u64,
    #[prost(uint64, tag = "5")]
    pub published_unix_ns: u64,
    #[prost(fixed64, tag = "6")]
    pub incarnation: u64,
}

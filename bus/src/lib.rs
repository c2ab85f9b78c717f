//! The zenoh bus of a rally run: how sessions are opened (peer mode, explicit endpoints),
//! the keys under `rally/<run>/`, and the messages learner and actors exchange on them.
//!
//! Every key, payload and QoS choice is listed in docs/bus.md; this crate is its code.
//! [`metrics`] is the one table of the learner's figures: how each is published in the
//! status, written to `metrics.csv` and TensorBoard, and shown in the status lines.

mod config;
mod drops;
mod error;
mod incarnation;
mod keys;
mod learners;
pub mod metrics;
mod publish;
mod status;

pub use config::BusConfig;
pub use drops::{DropLog, DropReason};
pub use error::{one_line, zenoh_error, BusError};
pub use incarnation::{unix_ns, Incarnation};
pub use keys::{is_key_chunk, Keys};
pub use learners::{listen_locators, LearnerChange, LiveLearners};
pub use publish::{put_lossy, put_reliable, put_urgent, query_latest_weights};
/// Averages over a window of finished runs: one definition, in the records crate.
pub use rally_records::{DrivingFigures, LearningFigures, LearningSums};
pub use status::{Status, WorkerLearning, WorkerSequence};

pub use rally_proto::bus::{
    Dtype, Gradients, GradientsAck, GradientsKind, LearningStats, OptimizerSettings, RunStats,
    Tensor, Weights,
};
pub use zenoh;
pub use zenoh::Session;

//! The learner service: holds the shared network and RMSProp state, applies gradients from
//! all actors as they arrive, publishes versioned weights and status, checkpoints.
//!
//! [`run`] is the whole service; it blocks its thread, which owns the network (tch tensors are
//! not `Sync`). Everything else reaches it as bytes from zenoh. See docs/bus.md for the keys.

pub mod checkpoints;
mod gradients;
pub mod kl_control;
mod listeners;
mod metrics;
mod progress;
mod publisher;
pub mod runs;
mod sequences;
mod service;
pub mod tensorboard;
pub mod timing;
pub mod trainer;
pub mod validate;

pub use checkpoints::{checkpoint_path, latest_checkpoint};
pub use gradients::Dropped;
pub use service::{run, LearnerReport};
pub use validate::DropReason;

use rally_agent::DeviceChoice;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The learner's own settings (the network and optimizer have theirs in the agent crate).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerConfig {
    /// Gradients computed on weights more than this many versions old are dropped.
    pub max_staleness: u64,
    /// Weights are published at most this often (ms), when the version changed.
    pub weights_interval_ms: u64,
    /// The weights' precision on the bus: f32 (what the learner holds), or bf16 (half the
    /// bytes to every subscriber; actors then act with the weights rounded to bf16).
    pub weights_dtype: WeightsDtype,
    /// Status (and metrics rows) every this many ms.
    pub status_interval_ms: u64,
    /// A checkpoint every this many minutes when the version moved (0: only on shutdown). A
    /// crash loses at most this much training; docs/training.md has what a checkpoint costs.
    pub checkpoint_minutes: f64,
    /// How many checkpoints to keep in the run folder.
    pub keep_checkpoints: usize,
    /// Gradient messages waiting for the model thread before zenoh stops reading the network.
    /// Keep it at least the actors' workers x `gradients_in_flight` (their receipts bound what
    /// is on its way): a link zenoh does not read for long is closed, its messages lost.
    pub gradient_queue: usize,
    /// Finished runs over which the status's driving figures are averaged.
    pub stats_window: usize,
    /// Anneal the learning rate (along `optimizer.lr_schedule`) over this many minutes of
    /// training, the run's sessions together (0: off). `--minutes M` sets it to M, as
    /// `--steps` sets the optimizer's env-step horizon.
    pub anneal_minutes: f64,
    /// Stop once that budget (minutes or the optimizer's env steps) is spent: `rally train`
    /// and `rally learner` with a budget set it.
    pub stop_at_budget: bool,
    /// KL per probe measurement (nats, the workers' probes about a second apart) that the
    /// learning rate is scaled to hold ([`kl_control`]; 0: off, the paper's schedule alone).
    pub kl_target: f64,
    /// Seeds the initial network of a fresh run (experiments compare variants from one seed).
    pub seed: u64,
    /// Where the shared network and its optimizer run.
    pub device: DeviceChoice,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        LearnerConfig {
            max_staleness: 32,
            weights_interval_ms: 100,
            weights_dtype: WeightsDtype::F32,
            status_interval_ms: 1000,
            checkpoint_minutes: 1.0,
            keep_checkpoints: 3,
            gradient_queue: 32,
            stats_window: 50,
            anneal_minutes: 0.0,
            stop_at_budget: false,
            kl_target: 0.0,
            seed: 0,
            device: DeviceChoice::default(),
        }
    }
}

/// The precision of the weights on the bus.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WeightsDtype {
    #[default]
    F32,
    Bf16,
}

impl WeightsDtype {
    pub fn to_proto(self) -> rally_bus::Dtype {
        match self {
            WeightsDtype::F32 => rally_bus::Dtype::F32,
            WeightsDtype::Bf16 => rally_bus::Dtype::Bf16,
        }
    }
}

/// A value of the `[learner]` section that cannot serve; the message names the key.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LearnerConfigError {
    #[error("learner.{key} must be {meaning}, got {value}")]
    OutOfRange {
        key: &'static str,
        meaning: &'static str,
        value: f64,
    },
}

impl LearnerConfig {
    /// Checks what the learner would only find out while training.
    pub fn validate(&self) -> Result<(), LearnerConfigError> {
        let kl = self.kl_target;
        if !(kl.is_finite() && kl >= 0.0) {
            return Err(LearnerConfigError::OutOfRange {
                key: "kl_target",
                meaning: "0 (off) or a positive KL in nats",
                value: kl,
            });
        }
        Ok(())
    }
}

/// What stops a learner.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    #[error(transparent)]
    Bus(#[from] rally_bus::BusError),
    #[error("network: {0}")]
    Agent(rally_agent::AgentError),
    #[error("checkpoint {path}: {reason}")]
    Checkpoint { path: PathBuf, reason: String },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

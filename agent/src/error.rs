//! Errors of the agent crate.

use crate::codec::CodecError;

/// Anything that can go wrong in the agent crate, besides decoding a bus message
/// ([`CodecError`], which converts into this).
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    #[error(transparent)]
    Codec(#[from] CodecError),
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("checkpoint {path}: {message}")]
    Checkpoint { path: String, message: String },
    /// An observation, rollout or configuration the model cannot take.
    #[error("invalid input: {0}")]
    Input(String),
    /// A loss or gradient that is NaN or infinite (nothing is published or applied).
    #[error("non-finite {what}: {value}")]
    NonFinite { what: &'static str, value: f64 },
    /// Gradients, optimizer state or weights that do not belong to this model.
    #[error("mismatch: {0}")]
    Mismatch(String),
    #[error("unknown {what} {value:?} (expected one of {expected})")]
    UnknownName {
        what: &'static str,
        value: String,
        expected: &'static str,
    },
}

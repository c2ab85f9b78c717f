//! Errors of the agent crate. This module depends on nothing else in the crate, so that every
//! module can raise these without a module cycle.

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
    /// A name (of an encoder, head, reward) that is not one of `expected`.
    #[error("unknown {what} {value:?} (expected one of {})", .expected.join(", "))]
    UnknownName {
        what: &'static str,
        value: String,
        expected: &'static [&'static str],
    },
}

/// Why a bus message was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CodecError {
    #[error("message is for model {got:?}, this model is {expected:?}")]
    Model { expected: String, got: String },
    #[error("tensor {0}: missing")]
    Missing(String),
    #[error("tensor {0}: not a parameter of this model")]
    Unexpected(String),
    #[error("tensor {0}: given more than once")]
    Duplicate(String),
    #[error("tensor {name}: shape {got:?}, expected {expected:?}")]
    Shape {
        name: String,
        expected: Vec<i64>,
        got: Vec<i64>,
    },
    #[error("tensor {name}: unsupported dtype {dtype}")]
    Dtype { name: String, dtype: i32 },
    #[error("tensor {name}: {got} bytes of data, expected {expected}")]
    DataSize {
        name: String,
        expected: usize,
        got: usize,
    },
    #[error("tensor {name}: non-finite value {value} at index {index}")]
    NonFinite {
        name: String,
        index: usize,
        value: f32,
    },
}

//! Weights and gradients to and from the bus messages (`rally.bus.v1.Weights`, `Gradients`).
//!
//! Tensors travel sorted by name, each as little-endian f32 or bf16 (the top half of an f32,
//! rounded to nearest even) with its shape. Decoding checks everything against the receiving
//! model (model id, every name present once and no other, shapes, dtype, data size, finite
//! values) and names the tensor and the problem when it refuses.

use half::bf16;
use rally_proto::bus;
use tch::{Device, Kind, Tensor};

use crate::a3c::{Gradients, LossStats};
use crate::model::ActorCritic;

pub use rally_proto::bus::Dtype;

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
    Shape { name: String, expected: Vec<i64>, got: Vec<i64> },
    #[error("tensor {name}: unsupported dtype {dtype}")]
    Dtype { name: String, dtype: i32 },
    #[error("tensor {name}: {got} bytes of data, expected {expected}")]
    DataSize { name: String, expected: usize, got: usize },
    #[error("tensor {name}: non-finite value {value} at index {index}")]
    NonFinite { name: String, index: usize, value: f32 },
}

/// What a gradients message says besides the tensors.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GradientsMeta {
    pub base_version: u64,
    pub actor: String,
    pub worker: u32,
    /// [`ActorCritic::id`] of the model the gradients were computed on.
    pub model: String,
    pub env_steps: u32,
    pub rollouts: u32,
    pub stats: LossStats,
}

/// The f32 values of a tensor, flattened (copied to the CPU when needed).
fn tensor_f32(t: &Tensor) -> Vec<f32> {
    let t = t.detach().to_device(Device::Cpu).to_kind(Kind::Float).contiguous();
    let n = t.numel();
    let mut v = vec![0f32; n];
    t.copy_data(&mut v, n);
    v
}

/// Encodes f32 values as `dtype` bytes, little-endian.
pub fn encode_values(values: &[f32], dtype: Dtype) -> Vec<u8> {
    match dtype {
        Dtype::Bf16 => {
            let mut out = vec![0u8; values.len() * 2];
            for (o, v) in out.chunks_exact_mut(2).zip(values) {
                o.copy_from_slice(&bf16::from_f32(*v).to_bits().to_le_bytes());
            }
            out
        }
        // Unspecified is taken as f32 on encode.
        Dtype::F32 | Dtype::Unspecified => {
            let mut out = vec![0u8; values.len() * 4];
            for (o, v) in out.chunks_exact_mut(4).zip(values) {
                o.copy_from_slice(&v.to_le_bytes());
            }
            out
        }
    }
}

fn encode_tensor(name: &str, t: &Tensor, dtype: Dtype) -> bus::Tensor {
    let dtype = if dtype == Dtype::Unspecified { Dtype::F32 } else { dtype };
    bus::Tensor {
        name: name.to_string(),
        shape: t.size(),
        dtype: dtype as i32,
        data: encode_values(&tensor_f32(t), dtype),
    }
}

/// Decodes one tensor's data into f32 values, checking dtype, size and finiteness.
pub fn decode_values(t: &bus::Tensor, numel: usize) -> Result<Vec<f32>, CodecError> {
    let name = || t.name.clone();
    let width = match Dtype::try_from(t.dtype) {
        Ok(Dtype::F32) => 4,
        Ok(Dtype::Bf16) => 2,
        _ => return Err(CodecError::Dtype { name: name(), dtype: t.dtype }),
    };
    if t.data.len() != numel * width {
        return Err(CodecError::DataSize { name: name(), expected: numel * width, got: t.data.len() });
    }
    let mut out = vec![0f32; numel];
    if width == 4 {
        for (o, b) in out.iter_mut().zip(t.data.chunks_exact(4)) {
            *o = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        }
    } else {
        for (o, b) in out.iter_mut().zip(t.data.chunks_exact(2)) {
            *o = f32::from_bits((u16::from_le_bytes([b[0], b[1]]) as u32) << 16);
        }
    }
    // Branch-free scan first; look for the culprit only when there is one.
    if !out.iter().fold(true, |ok, v| ok & v.is_finite()) {
        let index = out.iter().position(|v| !v.is_finite()).unwrap_or(0);
        return Err(CodecError::NonFinite { name: name(), index, value: out[index] });
    }
    Ok(out)
}

/// Checks `tensors` against the model's parameters and decodes them, in the model's order.
fn decode_named(model: &ActorCritic, tensors: &[bus::Tensor]) -> Result<Vec<Tensor>, CodecError> {
    let params = model.parameters();
    let mut slots: Vec<Option<&bus::Tensor>> = vec![None; params.len()];
    for (k, t) in tensors.iter().enumerate() {
        // Sorted messages hit on the first guess.
        let i = if params.get(k).is_some_and(|(n, _)| *n == t.name) {
            k
        } else {
            params
                .binary_search_by(|(n, _)| n.as_str().cmp(&t.name))
                .map_err(|_| CodecError::Unexpected(t.name.clone()))?
        };
        if slots[i].replace(t).is_some() {
            return Err(CodecError::Duplicate(t.name.clone()));
        }
    }
    let device = model.device();
    params
        .iter()
        .zip(slots)
        .map(|((name, p), slot)| {
            let t = slot.ok_or_else(|| CodecError::Missing(name.clone()))?;
            let shape = p.size();
            if t.shape != shape {
                return Err(CodecError::Shape { name: name.clone(), expected: shape, got: t.shape.clone() });
            }
            let values = decode_values(t, p.numel())?;
            Ok(Tensor::from_slice(&values).reshape(&shape).to_device(device))
        })
        .collect()
}

fn check_model(model: &ActorCritic, got: &str) -> Result<(), CodecError> {
    let expected = model.id();
    if got != expected {
        return Err(CodecError::Model { expected, got: got.to_string() });
    }
    Ok(())
}

/// The model's parameters as a weights message (a copy: later updates do not show in it).
pub fn encode_weights(model: &ActorCritic, version: u64, env_steps: u64, dtype: Dtype) -> bus::Weights {
    bus::Weights {
        version,
        model: model.id(),
        tensors: model.parameters().iter().map(|(n, t)| encode_tensor(n, t, dtype)).collect(),
        env_steps,
    }
}

/// Loads a weights message into `model`; on error the model is left unchanged.
pub fn load_weights(model: &mut ActorCritic, weights: &bus::Weights) -> Result<(), CodecError> {
    check_model(model, &weights.model)?;
    let values = decode_named(model, &weights.tensors)?;
    tch::no_grad(|| {
        for ((_, p), v) in model.parameters().iter().zip(&values) {
            p.shallow_clone().copy_(v);
        }
    });
    Ok(())
}

/// A gradients message.
pub fn encode_gradients(grads: &Gradients, dtype: Dtype, meta: &GradientsMeta) -> bus::Gradients {
    bus::Gradients {
        base_version: meta.base_version,
        actor: meta.actor.clone(),
        worker: meta.worker,
        model: meta.model.clone(),
        env_steps: meta.env_steps,
        rollouts: meta.rollouts,
        tensors: grads.iter().map(|(n, t)| encode_tensor(n, t, dtype)).collect(),
        policy_loss: meta.stats.policy_loss,
        value_loss: meta.stats.value_loss,
        entropy: meta.stats.entropy,
    }
}

/// Decodes a gradients message for `model` (on its device), checking it fully.
pub fn decode_gradients(model: &ActorCritic, msg: &bus::Gradients) -> Result<Gradients, CodecError> {
    check_model(model, &msg.model)?;
    let tensors = decode_named(model, &msg.tensors)?;
    let named = model.parameters().iter().map(|(n, _)| n.clone()).zip(tensors).collect();
    Ok(Gradients::new(named).expect("model parameter names are unique"))
}

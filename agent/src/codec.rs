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
use crate::probe::ProbeStats;

pub use crate::error::CodecError;
pub use rally_proto::bus::Dtype;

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
    /// The worker's probe, when it was measured for this message.
    pub probe: Option<ProbeStats>,
}

/// A tensor's values as little-endian `dtype` bytes (copied to the CPU when needed; bf16 is
/// rounded to nearest even by libtorch, like `half::bf16::from_f32`).
fn tensor_bytes(t: &Tensor, dtype: Dtype) -> Vec<u8> {
    let kind = if dtype == Dtype::Bf16 {
        Kind::BFloat16
    } else {
        Kind::Float
    };
    let t = t.detach().to_device(Device::Cpu).to_kind(kind).contiguous();
    let n = t.numel();
    let mut out = vec![0u8; n * kind.elt_size_in_bytes()];
    t.copy_data_u8(&mut out, n);
    if cfg!(target_endian = "big") {
        out.chunks_exact_mut(kind.elt_size_in_bytes())
            .for_each(<[u8]>::reverse);
    }
    out
}

/// Encodes f32 values as `dtype` bytes, little-endian (`Unspecified` is taken as f32).
pub fn encode_values(values: &[f32], dtype: Dtype) -> Vec<u8> {
    match dtype {
        Dtype::Bf16 => values
            .iter()
            .flat_map(|v| bf16::from_f32(*v).to_bits().to_le_bytes())
            .collect(),
        Dtype::F32 | Dtype::Unspecified => values.iter().flat_map(|v| v.to_le_bytes()).collect(),
    }
}

pub(crate) fn encode_tensor(name: &str, t: &Tensor, dtype: Dtype) -> bus::Tensor {
    let dtype = if dtype == Dtype::Unspecified {
        Dtype::F32
    } else {
        dtype
    };
    bus::Tensor {
        name: name.to_string(),
        shape: t.size(),
        dtype: dtype as i32,
        data: tensor_bytes(t, dtype),
    }
}

/// Checks one tensor's dtype, data size and finiteness; returns its element width in bytes.
fn check_data(t: &bus::Tensor, numel: usize) -> Result<usize, CodecError> {
    let name = || t.name.clone();
    let width = match Dtype::try_from(t.dtype) {
        Ok(Dtype::F32) => 4,
        Ok(Dtype::Bf16) => 2,
        _ => {
            return Err(CodecError::Dtype {
                name: name(),
                dtype: t.dtype,
            })
        }
    };
    if t.data.len() != numel * width {
        return Err(CodecError::DataSize {
            name: name(),
            expected: numel * width,
            got: t.data.len(),
        });
    }
    // A value is not finite when its exponent bits are all ones. Branch-free scan first (it
    // vectorises); look for the culprit only when there is one.
    let bad = |i: usize| -> bool {
        if width == 4 {
            let b = &t.data[4 * i..4 * i + 4];
            u32::from_le_bytes([b[0], b[1], b[2], b[3]]) & 0x7f80_0000 == 0x7f80_0000
        } else {
            let b = &t.data[2 * i..2 * i + 2];
            u16::from_le_bytes([b[0], b[1]]) & 0x7f80 == 0x7f80
        }
    };
    let any_bad = if width == 4 {
        t.data.chunks_exact(4).fold(false, |acc, b| {
            acc | (u32::from_le_bytes([b[0], b[1], b[2], b[3]]) & 0x7f80_0000 == 0x7f80_0000)
        })
    } else {
        t.data.chunks_exact(2).fold(false, |acc, b| {
            acc | (u16::from_le_bytes([b[0], b[1]]) & 0x7f80 == 0x7f80)
        })
    };
    if any_bad {
        let index = (0..numel).find(|&i| bad(i)).unwrap_or(0);
        let value = decode_values(t, numel)
            .map(|v| v[index])
            .unwrap_or(f32::NAN);
        return Err(CodecError::NonFinite {
            name: name(),
            index,
            value,
        });
    }
    Ok(width)
}

/// Decodes one tensor's data into f32 values (no finiteness check).
pub fn decode_values(t: &bus::Tensor, numel: usize) -> Result<Vec<f32>, CodecError> {
    match Dtype::try_from(t.dtype) {
        Ok(Dtype::F32) if t.data.len() == 4 * numel => Ok(f32_values(&t.data).collect()),
        Ok(Dtype::Bf16) if t.data.len() == 2 * numel => Ok(bf16_values(&t.data).collect()),
        _ => Err(CodecError::Dtype {
            name: t.name.clone(),
            dtype: t.dtype,
        }),
    }
}

/// One checked tensor's values, as they lie in its message.
fn wire(t: &bus::Tensor, width: usize) -> WireValues<'_> {
    if width == 4 {
        WireValues::F32(&t.data)
    } else {
        WireValues::Bf16(&t.data)
    }
}

/// The values of a contiguous f32 CPU tensor, to write into; `None` for any other tensor.
///
/// SAFETY (of the callers): the tensor must not be read or written through another handle
/// while the slice lives, and no autograd graph may depend on its old values.
// A tensor handle is a shared reference to mutable storage, hence &Tensor -> &mut [f32].
#[allow(clippy::mut_from_ref)]
pub(crate) unsafe fn cpu_f32_mut(t: &Tensor) -> Option<&mut [f32]> {
    let ok = t.device() == Device::Cpu && t.kind() == Kind::Float && t.is_contiguous();
    (ok && t.numel() > 0)
        .then(|| std::slice::from_raw_parts_mut(t.data_ptr() as *mut f32, t.numel()))
}

/// Checks `tensors` against the model's parameters; returns each parameter's message tensor and
/// element width, in the model's order.
fn check_named<'a>(
    model: &ActorCritic,
    tensors: &'a [bus::Tensor],
) -> Result<Vec<(&'a bus::Tensor, usize)>, CodecError> {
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
    params
        .iter()
        .zip(slots)
        .map(|((name, p), slot)| {
            let t = slot.ok_or_else(|| CodecError::Missing(name.clone()))?;
            let shape = p.size();
            if t.shape != shape {
                return Err(CodecError::Shape {
                    name: name.clone(),
                    expected: shape,
                    got: t.shape.clone(),
                });
            }
            Ok((t, check_data(t, p.numel())?))
        })
        .collect()
}

fn check_model(model: &ActorCritic, got: &str) -> Result<(), CodecError> {
    let expected = model.id();
    if got != expected {
        return Err(CodecError::Model {
            expected,
            got: got.to_string(),
        });
    }
    Ok(())
}

/// The model's parameters as a weights message (a copy: later updates do not show in it).
pub fn encode_weights(
    model: &ActorCritic,
    version: u64,
    env_steps: u64,
    dtype: Dtype,
) -> bus::Weights {
    bus::Weights {
        version,
        model: model.id(),
        tensors: model
            .parameters()
            .iter()
            .map(|(n, t)| encode_tensor(n, t, dtype))
            .collect(),
        env_steps,
        // Stamped by the learner as it publishes.
        published_unix_ns: 0,
        incarnation: 0,
        incarnation_started_unix_ns: 0,
        // Set by the learner (Trainer::weights).
        optimizer: None,
    }
}

/// Loads a weights message into `model`; on error the model is left unchanged.
pub fn load_weights(model: &mut ActorCritic, weights: &bus::Weights) -> Result<(), CodecError> {
    check_model(model, &weights.model)?;
    let checked = check_named(model, &weights.tensors)?;
    tch::no_grad(|| {
        for ((_, p), (t, width)) in model.parameters().iter().zip(checked) {
            // SAFETY: the model is borrowed mutably (nobody else uses its parameters) and has no
            // live graph; acting copies of a model only ever run under no_grad.
            match unsafe { cpu_f32_mut(p) } {
                Some(dst) => wire(t, width).write(dst),
                _ => {
                    p.shallow_clone()
                        .copy_(&wire(t, width).to_tensor(&p.size(), Device::Cpu));
                }
            }
        }
    });
    Ok(())
}

/// A gradients message.
pub fn encode_gradients(grads: &Gradients, dtype: Dtype, meta: &GradientsMeta) -> bus::Gradients {
    let probe = meta.probe.unwrap_or_default();
    bus::Gradients {
        base_version: meta.base_version,
        actor: meta.actor.clone(),
        worker: meta.worker,
        model: meta.model.clone(),
        env_steps: meta.env_steps,
        rollouts: meta.rollouts,
        tensors: grads
            .iter()
            .map(|(n, t)| encode_tensor(n, t, dtype))
            .collect(),
        policy_loss: meta.stats.policy_loss,
        value_loss: meta.stats.value_loss,
        entropy: meta.stats.entropy,
        learning: Some(bus::LearningStats {
            steps: meta.stats.steps,
            grad_norm: meta.stats.grad_norm,
            clipped: meta.stats.clipped,
            return_sum: meta.stats.return_sum,
            return_sq_sum: meta.stats.return_sq_sum,
            value_sum: meta.stats.value_sum,
            advantage_sum: meta.stats.advantage_sum,
            advantage_sq_sum: meta.stats.advantage_sq_sum,
            features_zero_sum: meta.stats.features_zero_sum,
            lstm_saturated_sum: meta.stats.lstm_saturated_sum,
            features_abs_sum: meta.stats.features_abs_sum,
            hidden_abs_sum: meta.stats.hidden_abs_sum,
            probe_steps: probe.steps,
            probe_entropy_sum: probe.entropy_sum,
            probe_value_sum: probe.value_sum,
            probe_hidden_abs_sum: probe.hidden_abs_sum,
            probe_kl_steps: probe.kl_steps,
            probe_kl_sum: probe.kl_sum,
        }),
        // Stamped by the actor: the incarnation of the weights it computed them on, and its
        // worker's count of messages.
        incarnation: 0,
        sequence: 0,
        kind: bus::GradientsKind::Loss as i32,
    }
}

/// A gradients message checked against a model (model id, names, shapes, dtypes, data sizes,
/// finite values), its values still in the message's bytes: the learner's optimizer reads them
/// from there in one pass ([`crate::RmsProp::apply_checked`]) instead of decoding into tensors
/// first.
pub struct CheckedGradients<'a> {
    /// The message's tensor for each parameter, in the model's order, with its element width.
    tensors: Vec<(&'a bus::Tensor, usize)>,
}

/// The values of one checked tensor, as they lie in the message.
#[derive(Clone, Copy)]
pub enum WireValues<'a> {
    /// Little-endian f32.
    F32(&'a [u8]),
    /// Little-endian bf16 (the top half of an f32).
    Bf16(&'a [u8]),
}

/// Little-endian f32 bytes as values.
pub fn f32_values(data: &[u8]) -> impl Iterator<Item = f32> + '_ {
    data.chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
}

/// Little-endian bf16 bytes as f32 values (widened exactly).
pub fn bf16_values(data: &[u8]) -> impl Iterator<Item = f32> + '_ {
    data.chunks_exact(2)
        .map(|b| f32::from_bits((u16::from_le_bytes([b[0], b[1]]) as u32) << 16))
}

impl WireValues<'_> {
    /// How many values.
    pub fn len(self) -> usize {
        match self {
            WireValues::F32(data) => data.len() / 4,
            WireValues::Bf16(data) => data.len() / 2,
        }
    }

    pub fn is_empty(self) -> bool {
        self.len() == 0
    }

    /// The values at indices `r`.
    pub fn range(self, r: std::ops::Range<usize>) -> Self {
        match self {
            WireValues::F32(data) => WireValues::F32(&data[4 * r.start..4 * r.end]),
            WireValues::Bf16(data) => WireValues::Bf16(&data[2 * r.start..2 * r.end]),
        }
    }

    /// Writes the values into `dst` (as many as there are).
    pub fn write(self, dst: &mut [f32]) {
        match self {
            WireValues::F32(data) => dst
                .iter_mut()
                .zip(f32_values(data))
                .for_each(|(o, v)| *o = v),
            WireValues::Bf16(data) => dst
                .iter_mut()
                .zip(bf16_values(data))
                .for_each(|(o, v)| *o = v),
        }
    }

    /// The values as a new f32 tensor of `shape` on `device`.
    pub fn to_tensor(self, shape: &[i64], device: Device) -> Tensor {
        let out = Tensor::empty(shape, (Kind::Float, Device::Cpu));
        // SAFETY: `out` is new, contiguous, f32, on the CPU, and only written here.
        if let Some(dst) = unsafe { cpu_f32_mut(&out) } {
            self.write(dst);
        }
        out.to_device(device)
    }
}

impl<'a> CheckedGradients<'a> {
    /// How many parameters (one tensor each).
    pub fn len(&self) -> usize {
        self.tensors.len()
    }

    pub fn is_empty(&self) -> bool {
        self.tensors.is_empty()
    }

    /// The values of the model's `i`-th parameter (in [`ActorCritic::parameters`]' order).
    pub fn values(&self, i: usize) -> WireValues<'a> {
        let (t, width) = self.tensors[i];
        wire(t, width)
    }

    /// The values as f32 tensors on the model's device.
    pub fn to_tensors(&self, model: &ActorCritic) -> Gradients {
        let device = model.device();
        let named = model
            .parameters()
            .iter()
            .zip(&self.tensors)
            .map(|((n, p), &(t, width))| (n.clone(), wire(t, width).to_tensor(&p.size(), device)))
            .collect();
        Gradients::new(named).expect("model parameter names are unique")
    }
}

/// Checks a gradients message for `model` fully, leaving its values where they are.
pub fn check_gradients<'a>(
    model: &ActorCritic,
    msg: &'a bus::Gradients,
) -> Result<CheckedGradients<'a>, CodecError> {
    check_model(model, &msg.model)?;
    Ok(CheckedGradients {
        tensors: check_named(model, &msg.tensors)?,
    })
}

/// Decodes a gradients message for `model` (on its device), checking it fully.
pub fn decode_gradients(
    model: &ActorCritic,
    msg: &bus::Gradients,
) -> Result<Gradients, CodecError> {
    Ok(check_gradients(model, msg)?.to_tensors(model))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// libtorch's bf16 rounding (used on the hot path) is the half crate's, ties and all.
    #[test]
    fn bf16_rounding_matches_half() {
        let mut v: Vec<f32> = vec![
            0.0,
            -0.0,
            1.0,
            -1.5,
            1e-30,
            3.0e38,
            65504.0,
            // Exact ties between two bf16 values: rounded to the even one.
            f32::from_bits(0x3f80_8000),
            f32::from_bits(0x3f81_8000),
        ];
        v.extend((0..10_000).map(|i| ((i as f32) * 0.7123).sin() * 10f32.powi(i % 20 - 10)));
        let t = Tensor::from_slice(&v);
        assert_eq!(
            tensor_bytes(&t, Dtype::Bf16),
            encode_values(&v, Dtype::Bf16)
        );
        assert_eq!(tensor_bytes(&t, Dtype::F32), encode_values(&v, Dtype::F32));
        let msg = bus::Tensor {
            name: "x".into(),
            shape: vec![v.len() as i64],
            dtype: Dtype::F32 as i32,
            data: encode_values(&v, Dtype::F32),
        };
        assert_eq!(decode_values(&msg, v.len()).unwrap(), v);
        assert_eq!(check_data(&msg, v.len()).unwrap(), 4);
    }
}

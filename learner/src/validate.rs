//! Why a gradient message is refused, counted and logged without stopping the learner.

use rally_bus::{Dtype, Gradients};

/// The reasons a gradient message is dropped instead of applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum DropReason {
    /// Bytes that do not decode as a `Gradients` protobuf.
    Malformed,
    /// Computed for another network (`Gradients.model` differs).
    WrongModel,
    /// Tensors whose names, shapes, dtypes or sizes do not match the network.
    Mismatch,
    /// A NaN or infinite value in a tensor or a loss term.
    NonFinite,
    /// `version - base_version` above `max_staleness`.
    Stale,
    /// Computed on the weights of another learner process (`Gradients.incarnation` is not this
    /// learner's): in flight across a learner restart, or from an actor still on old weights.
    OtherIncarnation,
    /// `base_version` ahead of the learner, in this learner's incarnation (never from a
    /// well-behaved actor).
    FutureVersion,
    /// The optimizer refused the update.
    ApplyFailed,
}

impl DropReason {
    /// The name in the status JSON and the logs.
    pub fn name(self) -> &'static str {
        match self {
            DropReason::Malformed => "malformed",
            DropReason::WrongModel => "wrong_model",
            DropReason::Mismatch => "mismatch",
            DropReason::NonFinite => "non_finite",
            DropReason::Stale => "stale",
            DropReason::OtherIncarnation => "other_incarnation",
            DropReason::FutureVersion => "future_version",
            DropReason::ApplyFailed => "apply_failed",
        }
    }
}

impl rally_bus::DropReason for DropReason {
    fn name(self) -> &'static str {
        DropReason::name(self)
    }
}

/// Refuses a message carrying any non-finite value, before it reaches the optimizer: one NaN
/// applied would poison the shared weights for every actor.
pub fn check_finite(grads: &Gradients) -> Result<(), String> {
    for (what, value) in [
        ("policy_loss", grads.policy_loss),
        ("value_loss", grads.value_loss),
        ("entropy", grads.entropy),
    ] {
        if !value.is_finite() {
            return Err(format!("{what} is {value}"));
        }
    }
    // The diagnostics are not applied, but one NaN would blank a whole interval's figures.
    if let Some(stats) = &grads.learning {
        for (what, value) in [
            ("learning.grad_norm", f64::from(stats.grad_norm)),
            ("learning.return_sum", stats.return_sum),
            ("learning.return_sq_sum", stats.return_sq_sum),
            ("learning.value_sum", stats.value_sum),
            ("learning.advantage_sum", stats.advantage_sum),
            ("learning.advantage_sq_sum", stats.advantage_sq_sum),
            ("learning.features_zero_sum", stats.features_zero_sum),
            ("learning.lstm_saturated_sum", stats.lstm_saturated_sum),
            ("learning.features_abs_sum", stats.features_abs_sum),
            ("learning.hidden_abs_sum", stats.hidden_abs_sum),
            ("learning.probe_entropy_sum", stats.probe_entropy_sum),
            ("learning.probe_value_sum", stats.probe_value_sum),
            ("learning.probe_hidden_abs_sum", stats.probe_hidden_abs_sum),
            ("learning.probe_kl_sum", stats.probe_kl_sum),
        ] {
            if !value.is_finite() {
                return Err(format!("{what} is {value}"));
            }
        }
    }
    for tensor in &grads.tensors {
        let finite = match tensor.dtype() {
            Dtype::F32 => tensor
                .data
                .chunks_exact(4)
                .all(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) & 0x7f80_0000 != 0x7f80_0000),
            Dtype::Bf16 => tensor
                .data
                .chunks_exact(2)
                .all(|b| u16::from_le_bytes([b[0], b[1]]) & 0x7f80 != 0x7f80),
            // Left to the codec, which refuses unknown dtypes as a mismatch.
            Dtype::Unspecified => true,
        };
        if !finite {
            return Err(format!("tensor {} holds NaN or infinity", tensor.name));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rally_bus::Tensor;

    fn grads_with(dtype: Dtype, data: Vec<u8>) -> Gradients {
        Gradients {
            tensors: vec![Tensor {
                name: "w".into(),
                shape: vec![2],
                dtype: dtype as i32,
                data,
            }],
            ..Default::default()
        }
    }

    #[test]
    fn finite_values_pass() {
        let f32s: Vec<u8> = [1.5f32, -0.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        assert!(check_finite(&grads_with(Dtype::F32, f32s)).is_ok());
        // bf16 1.0 = 0x3f80, -2.0 = 0xc000.
        let bf16s = [0x80, 0x3f, 0x00, 0xc0].to_vec();
        assert!(check_finite(&grads_with(Dtype::Bf16, bf16s)).is_ok());
    }

    #[test]
    fn nan_and_infinity_are_refused_in_both_dtypes() {
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let f32s: Vec<u8> = [0.5f32, bad].iter().flat_map(|v| v.to_le_bytes()).collect();
            assert!(
                check_finite(&grads_with(Dtype::F32, f32s)).is_err(),
                "{bad}"
            );
            let bf16 = ((bad.to_bits() >> 16) as u16).to_le_bytes();
            let bf16s = [0x80, 0x3f, bf16[0], bf16[1]].to_vec();
            assert!(
                check_finite(&grads_with(Dtype::Bf16, bf16s)).is_err(),
                "{bad}"
            );
        }
        let mut loss = grads_with(Dtype::F32, vec![0; 8]);
        loss.entropy = f32::NAN;
        assert!(check_finite(&loss).is_err());
        let mut stats = grads_with(Dtype::F32, vec![0; 8]);
        stats.learning = Some(rally_bus::LearningStats {
            steps: 5,
            return_sq_sum: f64::INFINITY,
            ..Default::default()
        });
        let msg = check_finite(&stats).unwrap_err();
        assert!(msg.contains("learning.return_sq_sum"), "{msg}");
    }
}

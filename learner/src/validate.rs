//! Why a gradient message is refused, counted and logged without stopping the learner.

use rally_bus::Gradients;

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

/// Refuses a message whose loss terms or learning sums are not finite. Its tensors' values are
/// checked once, by the codec as it decodes them (`CodecError::NonFinite`, dropped as
/// `non_finite` too), before anything reaches the optimizer: one NaN applied would poison the
/// shared weights for every actor.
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
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_losses_and_learning_sums_are_refused() {
        assert!(check_finite(&Gradients::default()).is_ok());
        let loss = Gradients {
            entropy: f32::NAN,
            ..Default::default()
        };
        assert!(check_finite(&loss).is_err());
        let stats = Gradients {
            learning: Some(rally_bus::LearningStats {
                steps: 5,
                return_sq_sum: f64::INFINITY,
                ..Default::default()
            }),
            ..Default::default()
        };
        let msg = check_finite(&stats).unwrap_err();
        assert!(msg.contains("learning.return_sq_sum"), "{msg}");
    }
}

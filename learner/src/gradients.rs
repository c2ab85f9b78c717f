//! One gradient message from the bus: checked in order (decodes, model, incarnation, version,
//! finite values, shapes), then applied; or dropped with its reason.

use crate::timing::{self, Span};
use crate::trainer::{ApplyError, Trainer};
use crate::validate::{check_finite, DropReason};
use prost::Message;
use rally_agent::{CodecError, UpdateStep};
use rally_bus::{Gradients, Incarnation};
use std::time::Instant;

/// Why a message was not applied, with what the log says about it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}: {detail}", .reason.name())]
pub struct Dropped {
    pub reason: DropReason,
    pub detail: String,
    /// The message's `Gradients.sequence` (0 when it did not decode).
    pub sequence: u64,
    /// The learner incarnation whose weights the message was computed on (0: none, or it did
    /// not decode): the status names it for `other_incarnation` drops.
    pub incarnation: u64,
}

impl Dropped {
    fn new(reason: DropReason, detail: impl Into<String>) -> Dropped {
        Dropped {
            reason,
            detail: detail.into(),
            sequence: 0,
            incarnation: 0,
        }
    }
}

/// An applied message.
#[derive(Debug, Clone, PartialEq)]
pub struct Applied {
    /// Learner version minus the message's base version, before applying it.
    pub staleness: u64,
    /// The message without its tensors (its loss terms and learning stats).
    pub message: Gradients,
    /// How far applying it moved the parameters.
    pub step: UpdateStep,
}

/// Checks one message against this learner (`incarnation`, `max_staleness`) and applies it.
pub fn check_and_apply(
    trainer: &mut Trainer,
    incarnation: Incarnation,
    bytes: &[u8],
    max_staleness: u64,
) -> Result<Applied, Dropped> {
    let decoding = Instant::now();
    let grads = Gradients::decode(bytes)
        .map_err(|err| Dropped::new(DropReason::Malformed, err.to_string()))?;
    timing::record(Span::Decode, decoding);
    let (sequence, computed_on) = (grads.sequence, grads.incarnation);
    check_decoded(trainer, incarnation, grads, max_staleness).map_err(|dropped| Dropped {
        sequence,
        incarnation: computed_on,
        ..dropped
    })
}

fn check_decoded(
    trainer: &mut Trainer,
    incarnation: Incarnation,
    mut grads: Gradients,
    max_staleness: u64,
) -> Result<Applied, Dropped> {
    if grads.model != trainer.model_id() {
        return Err(Dropped::new(
            DropReason::WrongModel,
            format!(
                "model {:?}, learner has {:?}",
                grads.model,
                trainer.model_id()
            ),
        ));
    }
    // Before the version: versions of two incarnations cannot be compared.
    if grads.incarnation != incarnation.id {
        return Err(Dropped::new(
            DropReason::OtherIncarnation,
            format!(
                "computed on weights of learner incarnation {:016x}, this learner is {incarnation}",
                grads.incarnation
            ),
        ));
    }
    let version = trainer.version();
    if grads.base_version > version {
        return Err(Dropped::new(
            DropReason::FutureVersion,
            format!("base version {} ahead of {version}", grads.base_version),
        ));
    }
    let staleness = version - grads.base_version;
    if staleness > max_staleness {
        return Err(Dropped::new(
            DropReason::Stale,
            format!("staleness {staleness} > {max_staleness}"),
        ));
    }
    let checking = Instant::now();
    check_finite(&grads).map_err(|detail| Dropped::new(DropReason::NonFinite, detail))?;
    timing::record(Span::Check, checking);
    let step = trainer.apply(&grads).map_err(|err| match err {
        ApplyError::Mismatch(err @ CodecError::NonFinite { .. }) => {
            Dropped::new(DropReason::NonFinite, err.to_string())
        }
        ApplyError::Mismatch(err) => Dropped::new(DropReason::Mismatch, err.to_string()),
        ApplyError::Optimizer(err) => Dropped::new(DropReason::ApplyFailed, err.to_string()),
        err @ ApplyError::Kind(_) => Dropped::new(DropReason::Malformed, err.to_string()),
    })?;
    grads.tensors.clear();
    Ok(Applied {
        staleness,
        message: grads,
        step,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rally_agent::codec;
    use rally_agent::{ActorCritic, EncoderKind, HeadKind, ModelConfig, RmsPropConfig};

    fn small() -> ModelConfig {
        let mut model = ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete);
        model.image_width = 32;
        model.image_height = 32;
        model
    }

    /// Zero gradients for the model, as an actor of `incarnation` at `base_version` sends them.
    fn zero_grads(model: &ModelConfig, incarnation: u64, base_version: u64) -> Vec<u8> {
        let net = ActorCritic::try_new(model, tch::Device::Cpu).unwrap();
        let weights = codec::encode_weights(&net, 0, 0, rally_bus::Dtype::F32);
        let tensors = weights
            .tensors
            .into_iter()
            .map(|mut t| {
                t.data.iter_mut().for_each(|b| *b = 0);
                t
            })
            .collect();
        Gradients {
            base_version,
            model: model.id(),
            env_steps: 5,
            rollouts: 1,
            tensors,
            incarnation,
            ..Default::default()
        }
        .encode_to_vec()
    }

    #[test]
    fn only_this_incarnations_gradients_are_applied() {
        let model = small();
        let mut trainer =
            Trainer::new(&model, &RmsPropConfig::default(), tch::Device::Cpu).unwrap();
        let me = Incarnation::draw();
        let applied = check_and_apply(&mut trainer, me, &zero_grads(&model, me.id, 0), 32);
        assert_eq!(applied.map(|a| a.staleness), Ok(0));
        assert_eq!(trainer.version(), 1);

        // From an actor still on the weights of the learner before a restart, whose version
        // was ahead of ours: other_incarnation, not future_version, and nothing applied.
        let before = Incarnation::draw();
        let dropped =
            check_and_apply(&mut trainer, me, &zero_grads(&model, before.id, 900), 32).unwrap_err();
        assert_eq!(dropped.reason, DropReason::OtherIncarnation);
        // No incarnation at all (a sender from before incarnations).
        let dropped = check_and_apply(&mut trainer, me, &zero_grads(&model, 0, 1), 32).unwrap_err();
        assert_eq!(dropped.reason, DropReason::OtherIncarnation);
        assert_eq!(trainer.version(), 1);

        let dropped =
            check_and_apply(&mut trainer, me, &zero_grads(&model, me.id, 5), 32).unwrap_err();
        assert_eq!(dropped.reason, DropReason::FutureVersion);
        let dropped = check_and_apply(&mut trainer, me, b"\xff\xff not protobuf", 32).unwrap_err();
        assert_eq!(dropped.reason, DropReason::Malformed);
        assert_eq!(trainer.version(), 1);
    }

    /// A host's weights change is added to the weights as it is, whatever the optimizer's
    /// statistics; a kind this learner does not know is dropped as malformed.
    #[test]
    fn a_weights_change_is_added_as_it_is() {
        let model = small();
        let optimizer = RmsPropConfig {
            lr: 3e-4,
            ..RmsPropConfig::default()
        };
        let mut trainer = Trainer::new(&model, &optimizer, tch::Device::Cpu).unwrap();
        let me = Incarnation::draw();
        let before = trainer.weights(rally_bus::Dtype::F32);
        let settings = before.optimizer.unwrap();
        assert_eq!((settings.lr, settings.alpha), (3e-4, optimizer.alpha));
        let mut change = Gradients::decode(zero_grads(&model, me.id, 0).as_slice()).unwrap();
        change.kind = rally_bus::GradientsKind::WeightsChange as i32;
        for t in &mut change.tensors {
            t.data = codec::encode_values(&vec![0.25; t.data.len() / 4], rally_bus::Dtype::F32);
        }
        let applied = check_and_apply(&mut trainer, me, &change.encode_to_vec(), 32).unwrap();
        assert_eq!(trainer.version(), 1);
        assert_eq!(trainer.env_steps(), 5);
        let after = trainer.weights(rally_bus::Dtype::F32);
        let mut count = 0.0;
        for (b, a) in before.tensors.iter().zip(&after.tensors) {
            for (x, y) in codec::f32_values(&b.data).zip(codec::f32_values(&a.data)) {
                assert_eq!(y, x + 0.25);
                count += 1.0;
            }
        }
        assert!((applied.step.norm - 0.25 * f64::sqrt(count)).abs() < 1e-6 * count);

        change.kind = 7;
        let dropped = check_and_apply(&mut trainer, me, &change.encode_to_vec(), 32).unwrap_err();
        assert_eq!(dropped.reason, DropReason::Malformed);
        assert!(dropped.detail.contains("kind 7"), "{}", dropped.detail);
        assert_eq!(trainer.version(), 1);
    }

    /// One NaN or infinity in any tensor, f32 or bf16, drops the message as `non_finite` and
    /// leaves the weights as they were.
    #[test]
    fn a_non_finite_value_in_a_tensor_is_dropped_before_the_optimizer() {
        let model = small();
        let mut trainer =
            Trainer::new(&model, &RmsPropConfig::default(), tch::Device::Cpu).unwrap();
        let me = Incarnation::draw();
        let before = trainer.weights(rally_bus::Dtype::F32);
        for (dtype, bad) in [
            (rally_bus::Dtype::F32, f32::NAN),
            (rally_bus::Dtype::F32, f32::NEG_INFINITY),
            (rally_bus::Dtype::Bf16, f32::INFINITY),
        ] {
            let mut grads = Gradients::decode(zero_grads(&model, me.id, 0).as_slice()).unwrap();
            let last = grads.tensors.last_mut().unwrap();
            last.data = codec::encode_values(&vec![0.0; last.data.len() / 4], dtype);
            last.dtype = dtype as i32;
            let width = if dtype == rally_bus::Dtype::Bf16 {
                2
            } else {
                4
            };
            let at = last.data.len() - width;
            last.data[at..].copy_from_slice(&codec::encode_values(&[bad], dtype));
            let dropped =
                check_and_apply(&mut trainer, me, &grads.encode_to_vec(), 32).unwrap_err();
            assert_eq!(dropped.reason, DropReason::NonFinite, "{dtype:?} {bad}");
        }
        assert_eq!(trainer.version(), 0);
        assert_eq!(
            trainer.weights(rally_bus::Dtype::F32).tensors,
            before.tensors
        );
    }
}

//! The actor's check of weights from the bus, as strict as the learner's of gradients: the
//! bytes decode, they name a learner incarnation and this actor's model, that learner is the
//! one followed (or started later), and the tensors match the network's names and shapes and
//! hold only finite values. Anything else is refused and counted, and the weights in use stay.

use prost::Message;
use rally_agent::codec::{self, CodecError};
use rally_agent::{ActorCritic, AgentError, ModelConfig};
use rally_bus::{Incarnation, Weights};

/// Why weights were refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum WeightsRefusal {
    /// Bytes that do not decode as a `Weights` protobuf.
    Malformed,
    /// `Weights.incarnation` is 0: not from a learner of this version.
    NoIncarnation,
    /// For another network (`Weights.model` differs from this actor's).
    WrongModel,
    /// From a learner incarnation that started no later than the one followed (a replay, or a
    /// learner of an earlier run still publishing).
    OldIncarnation,
    /// Tensor names, shapes, dtypes or sizes that do not match the network.
    Mismatch,
    /// A NaN or infinity in a tensor.
    NonFinite,
}

impl rally_bus::DropReason for WeightsRefusal {
    /// The name in the counters and the logs.
    fn name(self) -> &'static str {
        match self {
            WeightsRefusal::Malformed => "malformed",
            WeightsRefusal::NoIncarnation => "no_incarnation",
            WeightsRefusal::WrongModel => "wrong_model",
            WeightsRefusal::OldIncarnation => "old_incarnation",
            WeightsRefusal::Mismatch => "mismatch",
            WeightsRefusal::NonFinite => "non_finite",
        }
    }
}

/// A refusal with what the log says about it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{detail}")]
pub struct Refused {
    pub reason: WeightsRefusal,
    pub detail: String,
}

fn refused(reason: WeightsRefusal, detail: impl Into<String>) -> Refused {
    Refused {
        reason,
        detail: detail.into(),
    }
}

/// Where weights came from: the subscription delivers one publisher's samples in order; a
/// query reply may be older than what the subscription already brought.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    Subscription,
    Query,
}

/// What to do with weights that passed the checks.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// Follow them.
    Adopt(Weights),
    /// The ones in use are as new (a query reply after the subscription's, or a repeat).
    Keep,
}

/// Which of the followed learner's weights the actor holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Held {
    pub incarnation: Incarnation,
    pub version: u64,
}

/// Whether weights of `incoming` at `version` replace `held`: a learner that started later
/// at once, whatever its version (a restarted learner resumes an older checkpoint); the same
/// learner's when newer (or, from the in-order subscription, whenever they differ).
pub fn decide(
    held: Option<Held>,
    incoming: Incarnation,
    version: u64,
    source: Source,
) -> Result<bool, WeightsRefusal> {
    let Some(held) = held else {
        return Ok(true);
    };
    if incoming.id != held.incarnation.id {
        return if incoming.started_after(held.incarnation) {
            Ok(true)
        } else {
            Err(WeightsRefusal::OldIncarnation)
        };
    }
    Ok(match source {
        Source::Subscription => version != held.version,
        Source::Query => version > held.version,
    })
}

/// The checks, with a scratch copy of the network to check tensors against.
pub struct WeightsGuard {
    checker: ActorCritic,
    model: String,
}

impl WeightsGuard {
    pub fn new(model_cfg: &ModelConfig) -> Result<WeightsGuard, AgentError> {
        Ok(WeightsGuard {
            checker: ActorCritic::try_new(model_cfg, tch::Device::Cpu)?,
            model: model_cfg.id(),
        })
    }

    /// Checks `bytes` against the network and the weights held.
    pub fn check(
        &mut self,
        bytes: &[u8],
        held: Option<Held>,
        source: Source,
    ) -> Result<Verdict, Refused> {
        let weights = Weights::decode(bytes)
            .map_err(|err| refused(WeightsRefusal::Malformed, err.to_string()))?;
        let incarnation = Incarnation::of_weights(&weights).ok_or_else(|| {
            refused(
                WeightsRefusal::NoIncarnation,
                format!("version {} names no learner incarnation", weights.version),
            )
        })?;
        if weights.model != self.model {
            return Err(refused(
                WeightsRefusal::WrongModel,
                format!(
                    "model {:?}, this actor runs {:?}",
                    weights.model, self.model
                ),
            ));
        }
        let adopt = decide(held, incarnation, weights.version, source).map_err(|reason| {
            let held = held.map(|h| h.incarnation.to_string()).unwrap_or_default();
            refused(
                reason,
                format!(
                    "learner incarnation {incarnation} (version {}) started before {held}, the one followed",
                    weights.version
                ),
            )
        })?;
        if !adopt {
            return Ok(Verdict::Keep);
        }
        // Loading into the scratch network checks every name, shape, size and value.
        codec::load_weights(&mut self.checker, &weights).map_err(|err| {
            let reason = match err {
                CodecError::NonFinite { .. } => WeightsRefusal::NonFinite,
                CodecError::Model { .. } => WeightsRefusal::WrongModel,
                _ => WeightsRefusal::Mismatch,
            };
            refused(reason, format!("version {}: {err}", weights.version))
        })?;
        Ok(Verdict::Adopt(weights))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rally_agent::{EncoderKind, HeadKind};

    fn incarnation(id: u64, started_unix_ns: u64) -> Incarnation {
        Incarnation {
            id,
            started_unix_ns,
        }
    }

    #[test]
    fn a_later_learner_is_followed_at_once_whatever_its_version() {
        let old = incarnation(1, 100);
        let held = Some(Held {
            incarnation: old,
            version: 783,
        });
        let restarted = incarnation(2, 200);
        assert_eq!(decide(held, restarted, 728, Source::Subscription), Ok(true));
        assert_eq!(decide(held, restarted, 728, Source::Query), Ok(true));
        let earlier = incarnation(3, 50);
        assert_eq!(
            decide(held, earlier, 9999, Source::Subscription),
            Err(WeightsRefusal::OldIncarnation)
        );
        assert_eq!(
            decide(held, incarnation(4, 100), 9999, Source::Query),
            Err(WeightsRefusal::OldIncarnation),
            "a tie is not later"
        );
    }

    #[test]
    fn the_same_learner_moves_on_and_a_late_query_reply_does_not_go_back() {
        let me = incarnation(1, 100);
        let held = Some(Held {
            incarnation: me,
            version: 10,
        });
        assert_eq!(decide(None, me, 0, Source::Query), Ok(true));
        assert_eq!(decide(held, me, 11, Source::Subscription), Ok(true));
        assert_eq!(decide(held, me, 10, Source::Subscription), Ok(false));
        assert_eq!(decide(held, me, 9, Source::Query), Ok(false));
        assert_eq!(decide(held, me, 11, Source::Query), Ok(true));
    }

    fn small() -> ModelConfig {
        let mut model = ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete);
        model.image_width = 32;
        model.image_height = 32;
        model
    }

    fn good_weights(model: &ModelConfig, learner: Incarnation, version: u64) -> Weights {
        let net = ActorCritic::try_new(model, tch::Device::Cpu).unwrap();
        let mut weights = codec::encode_weights(&net, version, 0, rally_bus::Dtype::F32);
        learner.stamp(&mut weights);
        weights
    }

    #[test]
    fn forged_weights_are_refused_by_kind() {
        let model = small();
        let mut guard = WeightsGuard::new(&model).unwrap();
        let learner = incarnation(7, 1_000);
        let good = good_weights(&model, learner, 3);
        let check = |guard: &mut WeightsGuard, weights: &Weights| {
            guard
                .check(&weights.encode_to_vec(), None, Source::Subscription)
                .map_err(|refused| refused.reason)
        };
        assert!(matches!(check(&mut guard, &good), Ok(Verdict::Adopt(_))));

        let mut wrong_model = good.clone();
        wrong_model.model = "paper/discrete".into();
        assert_eq!(check(&mut guard, &wrong_model), Err(WeightsRefusal::WrongModel));

        let mut wrong_shape = good.clone();
        wrong_shape.tensors[0].shape.push(1);
        assert_eq!(check(&mut guard, &wrong_shape), Err(WeightsRefusal::Mismatch));
        let mut missing = good.clone();
        missing.tensors.pop();
        assert_eq!(check(&mut guard, &missing), Err(WeightsRefusal::Mismatch));

        let mut nan = good.clone();
        nan.tensors[1].data[..4].copy_from_slice(&f32::NAN.to_le_bytes());
        assert_eq!(check(&mut guard, &nan), Err(WeightsRefusal::NonFinite));

        let mut unnamed = good.clone();
        unnamed.incarnation = 0;
        assert_eq!(check(&mut guard, &unnamed), Err(WeightsRefusal::NoIncarnation));

        assert_eq!(
            guard
                .check(b"\xff\xff\xff not protobuf", None, Source::Subscription)
                .map_err(|r| r.reason),
            Err(WeightsRefusal::Malformed)
        );
    }
}

//! The actor's check of weights from the bus, as strict as the learner's of gradients: the
//! bytes decode, they name a learner incarnation and this actor's model, that learner is the
//! run's (its liveliness token is alive) and the one followed, and the tensors match the
//! network's names and shapes and hold only finite values. Anything else is refused and
//! counted, and the weights in use stay.
//!
//! A weights message can claim any incarnation: anyone who reaches an actor's zenoh session
//! can put one. So the learner followed changes only to an incarnation whose liveliness token
//! `rally/<run>/alive/learner/<incarnation>` is alive, and never while the followed one's token
//! lives (a second learner under the same run name is reported, not followed); a start time
//! more than [`CLOCK_TOLERANCE`] ahead of this host's clock is refused. Signing the weights is
//! not done: a forger who also holds a token can take over an actor whose learner is gone.
//!
//! Calling it from another process (e.g. one that queries the newest weights every few
//! minutes): build the guard once with [`WeightsGuard::new`]`(&model_cfg)`; before each check,
//! ask which learners are alive with `rally_bus::LiveLearners::query(&session, &keys,
//! timeout)` (or keep `LiveLearners::watch` running), then call
//! `guard.check(&bytes, held, Source::Query, &live)`, with `held` the incarnation and version
//! of the weights it took last (`None` the first time).

use prost::Message;
use rally_agent::codec::{self, CodecError};
use rally_agent::{ActorCritic, AgentError, ModelConfig};
use rally_bus::{unix_ns, Incarnation, LiveLearners, Weights};
use std::time::Duration;

/// How far ahead of this host's clock a learner's start time may be: more is a forgery, or a
/// learner host whose clock is wrong (both refused, as `future_start`).
pub const CLOCK_TOLERANCE: Duration = Duration::from_secs(60);

/// Why weights were refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum WeightsRefusal {
    /// Bytes that do not decode as a `Weights` protobuf.
    Malformed,
    /// `Weights.incarnation` is 0: not from a learner of this version.
    NoIncarnation,
    /// For another network (`Weights.model` differs from this actor's).
    WrongModel,
    /// From a learner incarnation whose liveliness token is not alive: a forgery, a replay, or
    /// a learner that is gone.
    NotAlive,
    /// From an incarnation that claims to start more than [`CLOCK_TOLERANCE`] from now.
    FutureStart,
    /// From another live learner while the one followed is still alive (two learners under
    /// one run name).
    FollowedAlive,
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
            WeightsRefusal::NotAlive => "not_alive",
            WeightsRefusal::FutureStart => "future_start",
            WeightsRefusal::FollowedAlive => "followed_alive",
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

/// Whether weights of `incoming` at `version` replace `held`, given the learners alive and
/// the time now (Unix ns). Another incarnation is followed at once, whatever its version (a
/// restarted learner resumes an older checkpoint), when its token is alive and the followed
/// one's is not; the same learner's weights when newer (or, from the in-order subscription,
/// whenever they differ).
pub fn decide(
    held: Option<Held>,
    incoming: Incarnation,
    version: u64,
    source: Source,
    alive: &LiveLearners,
    now_unix_ns: u64,
) -> Result<bool, WeightsRefusal> {
    let tolerance = CLOCK_TOLERANCE.as_nanos() as u64;
    if incoming.started_unix_ns > now_unix_ns.saturating_add(tolerance) {
        return Err(WeightsRefusal::FutureStart);
    }
    match held {
        // The learner followed: its token was alive when it was adopted; its last weights may
        // come just after the token went (a learner that stops publishes them last).
        Some(held) if held.incarnation.id == incoming.id => Ok(match source {
            Source::Subscription => version != held.version,
            Source::Query => version > held.version,
        }),
        _ if !alive.contains(incoming.id) => Err(WeightsRefusal::NotAlive),
        Some(held) if alive.contains(held.incarnation.id) => Err(WeightsRefusal::FollowedAlive),
        _ => Ok(true),
    }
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

    /// Checks `bytes` against the network, the weights held and the learners `alive`.
    pub fn check(
        &mut self,
        bytes: &[u8],
        held: Option<Held>,
        source: Source,
        alive: &LiveLearners,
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
        let now = unix_ns();
        let adopt =
            decide(held, incarnation, weights.version, source, alive, now).map_err(|reason| {
                let followed = held.map(|h| h.incarnation.to_string()).unwrap_or_default();
                let why = match reason {
                    WeightsRefusal::FutureStart => format!(
                        "starts {:.0} s from now (more than the {} s clock tolerance)",
                        (incarnation.started_unix_ns - now) as f64 / 1e9,
                        CLOCK_TOLERANCE.as_secs()
                    ),
                    WeightsRefusal::NotAlive => "has no live liveliness token".to_string(),
                    _ => {
                        format!("is another live learner while {followed}, the one followed, lives")
                    }
                };
                refused(
                    reason,
                    format!(
                        "learner incarnation {incarnation} (version {}) {why}",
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

    const NOW: u64 = 1_000_000_000_000;

    fn incarnation(id: u64, started_unix_ns: u64) -> Incarnation {
        Incarnation {
            id,
            started_unix_ns,
        }
    }

    #[test]
    fn another_learner_is_followed_only_on_its_token_and_once_the_followed_one_is_gone() {
        let old = incarnation(1, 100);
        let held = Some(Held {
            incarnation: old,
            version: 783,
        });
        let restarted = incarnation(2, 200);
        let both = LiveLearners::of([1, 2]);
        let only_new = LiveLearners::of([2]);
        let only_old = LiveLearners::of([1]);
        let decide_now = |held, incoming, version, source, alive: &LiveLearners| {
            decide(held, incoming, version, source, alive, NOW)
        };
        // A restarted learner, once the old one's token went, at once whatever its version.
        assert_eq!(
            decide_now(held, restarted, 728, Source::Subscription, &only_new),
            Ok(true)
        );
        assert_eq!(
            decide_now(held, restarted, 728, Source::Query, &only_new),
            Ok(true)
        );
        // Its start time does not matter: its token is the evidence (a host clock behind).
        assert_eq!(
            decide_now(
                held,
                incarnation(3, 50),
                1,
                Source::Query,
                &LiveLearners::of([3])
            ),
            Ok(true)
        );
        // No token: a forgery, a replay, a learner that is gone.
        assert_eq!(
            decide_now(held, restarted, 9999, Source::Subscription, &only_old),
            Err(WeightsRefusal::NotAlive)
        );
        assert_eq!(
            decide_now(None, restarted, 1, Source::Query, &LiveLearners::default()),
            Err(WeightsRefusal::NotAlive)
        );
        // Two live learners: the one followed is kept.
        assert_eq!(
            decide_now(held, restarted, 9999, Source::Subscription, &both),
            Err(WeightsRefusal::FollowedAlive)
        );
        // The first learner is followed once its token is seen.
        assert_eq!(decide_now(None, old, 0, Source::Query, &only_old), Ok(true));
    }

    #[test]
    fn a_start_beyond_the_clock_tolerance_is_refused_and_within_it_taken() {
        let tolerance = CLOCK_TOLERANCE.as_nanos() as u64;
        let alive = LiveLearners::of([5]);
        let ahead = incarnation(5, NOW + tolerance + 1);
        assert_eq!(
            decide(None, ahead, 1, Source::Query, &alive, NOW),
            Err(WeightsRefusal::FutureStart)
        );
        let far = incarnation(5, u64::MAX);
        assert_eq!(
            decide(None, far, 1, Source::Subscription, &alive, NOW),
            Err(WeightsRefusal::FutureStart)
        );
        let slightly = incarnation(5, NOW + tolerance);
        assert_eq!(
            decide(None, slightly, 1, Source::Query, &alive, NOW),
            Ok(true)
        );
    }

    #[test]
    fn the_same_learner_moves_on_and_a_late_query_reply_does_not_go_back() {
        let me = incarnation(1, 100);
        let held = Some(Held {
            incarnation: me,
            version: 10,
        });
        let alive = LiveLearners::of([1]);
        let decide_now = |held, version, source| decide(held, me, version, source, &alive, NOW);
        assert_eq!(decide_now(held, 11, Source::Subscription), Ok(true));
        assert_eq!(decide_now(held, 10, Source::Subscription), Ok(false));
        assert_eq!(decide_now(held, 9, Source::Query), Ok(false));
        assert_eq!(decide_now(held, 11, Source::Query), Ok(true));
        // The last weights of a learner that stops come as its token goes.
        assert_eq!(
            decide(
                held,
                me,
                12,
                Source::Subscription,
                &LiveLearners::default(),
                NOW
            ),
            Ok(true)
        );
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
        let alive = LiveLearners::of([7]);
        let good = good_weights(&model, learner, 3);
        let check = |guard: &mut WeightsGuard, weights: &Weights| {
            guard
                .check(&weights.encode_to_vec(), None, Source::Subscription, &alive)
                .map_err(|refused| refused.reason)
        };
        assert!(matches!(check(&mut guard, &good), Ok(Verdict::Adopt(_))));

        let mut wrong_model = good.clone();
        wrong_model.model = "paper/discrete".into();
        assert_eq!(
            check(&mut guard, &wrong_model),
            Err(WeightsRefusal::WrongModel)
        );

        let mut wrong_shape = good.clone();
        wrong_shape.tensors[0].shape.push(1);
        assert_eq!(
            check(&mut guard, &wrong_shape),
            Err(WeightsRefusal::Mismatch)
        );
        let mut missing = good.clone();
        missing.tensors.pop();
        assert_eq!(check(&mut guard, &missing), Err(WeightsRefusal::Mismatch));

        let mut nan = good.clone();
        nan.tensors[1].data[..4].copy_from_slice(&f32::NAN.to_le_bytes());
        assert_eq!(check(&mut guard, &nan), Err(WeightsRefusal::NonFinite));

        let mut unnamed = good.clone();
        unnamed.incarnation = 0;
        assert_eq!(
            check(&mut guard, &unnamed),
            Err(WeightsRefusal::NoIncarnation)
        );

        let mut tokenless = good.clone();
        tokenless.incarnation = 8;
        assert_eq!(check(&mut guard, &tokenless), Err(WeightsRefusal::NotAlive));

        let mut future = good.clone();
        future.incarnation_started_unix_ns = u64::MAX;
        assert_eq!(check(&mut guard, &future), Err(WeightsRefusal::FutureStart));

        assert_eq!(
            guard
                .check(
                    b"\xff\xff\xff not protobuf",
                    None,
                    Source::Subscription,
                    &alive
                )
                .map_err(|r| r.reason),
            Err(WeightsRefusal::Malformed)
        );
    }
}

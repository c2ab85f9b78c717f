//! Local steps: an actor host applies its workers' gradients to its own copy of the network with
//! RMSProp, one step per message as the learner would, and sends the learner what those steps
//! changed in the weights, which the learner adds as it is (docs/scaling.md).
//!
//! With `R` the learner's weights the host last took and `θ` the host's:
//!
//! | event | the host does |
//! | --- | --- |
//! | a worker's gradients `g` | `θ ← RMSProp(θ, g)` |
//! | a change goes out | sends `Δ = θ − R`, then `R ← θ` |
//! | the learner's weights `W` (every change sent is in them) | `θ ← W + (θ − R)`, `R ← W` |
//!
//! so the steps taken since the last change sent are kept across a rebase, and each step
//! reaches the learner exactly once. A learner of another incarnation starts the host afresh.

use crate::codec::{self, encode_tensor, CodecError};
use crate::model::{ActorCritic, ModelConfig};
use crate::optim::{RmsProp, RmsPropConfig, UpdateStep};
use crate::reduce::GradientSum;
use crate::AgentError;
use rally_proto::bus::{self, Dtype, GradientsKind};
use tch::Tensor;

/// Why a host cannot take its own step.
#[derive(Debug, thiserror::Error)]
pub enum LocalError {
    #[error("no weights from the learner yet")]
    NoWeights,
    #[error(
        "the learner's weights carry no optimizer settings (a learner older than local steps)"
    )]
    NoSettings,
    #[error("gradients for learner incarnation {got:016x}, the host follows {want:016x}")]
    Incarnation { want: u64, got: u64 },
    #[error("a weights change is not a gradient: the host's workers send loss gradients")]
    NotGradients,
    #[error(transparent)]
    Codec(#[from] CodecError),
    #[error(transparent)]
    Agent(#[from] AgentError),
    #[error("{0}")]
    Stats(#[from] crate::reduce::ReduceError),
}

/// The learner's weights a host's copy is based on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Base {
    pub version: u64,
    pub env_steps: u64,
    pub incarnation: u64,
    pub incarnation_started_unix_ns: u64,
}

/// How a host took the learner's weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rebase {
    /// The same learner: its weights plus the host's steps not yet sent.
    Kept { unsent_steps: u32 },
    /// A first learner, or another incarnation: its weights alone (the steps not sent, and the
    /// optimizer's statistics, are dropped).
    Fresh { dropped_steps: u32 },
}

/// One host's network, optimizer and the reference its change is counted from.
pub struct LocalSteps {
    model: ActorCritic,
    /// The learner's weights as they arrive, decoded here before the rebase.
    scratch: ActorCritic,
    optimizer: RmsProp,
    reference: Vec<Tensor>,
    base: Option<Base>,
    /// The loss terms and learning sums of the steps since the last change sent.
    stats: GradientSum,
}

impl LocalSteps {
    /// A host of `model_cfg` on the CPU, without weights until [`LocalSteps::rebase`].
    pub fn new(model_cfg: &ModelConfig) -> Result<LocalSteps, AgentError> {
        let model = ActorCritic::try_new(model_cfg, tch::Device::Cpu)?;
        let scratch = ActorCritic::try_new(model_cfg, tch::Device::Cpu)?;
        let optimizer = RmsProp::new(&model, RmsPropConfig::default());
        let reference = copies(&model);
        Ok(LocalSteps {
            model,
            scratch,
            optimizer,
            reference,
            base: None,
            stats: GradientSum::new(),
        })
    }

    /// The learner's weights the host's copy is based on, once it has any.
    pub fn base(&self) -> Option<Base> {
        self.base
    }

    /// Steps taken since the last change sent.
    pub fn unsent_steps(&self) -> u32 {
        self.stats.parts()
    }

    /// Takes the learner's `weights`, which must hold every change this host sent (same
    /// incarnation), or starts afresh on them (another incarnation, or the first weights).
    pub fn rebase(&mut self, weights: &bus::Weights) -> Result<Rebase, LocalError> {
        let settings = weights.optimizer.as_ref().ok_or(LocalError::NoSettings)?;
        codec::load_weights(&mut self.scratch, weights)?;
        let same = self
            .base
            .is_some_and(|b| b.incarnation == weights.incarnation);
        let rebase = if same {
            tch::no_grad(|| {
                for (((_, p), r), (_, w)) in self
                    .model
                    .parameters()
                    .iter()
                    .zip(&mut self.reference)
                    .zip(self.scratch.parameters())
                {
                    // θ ← W + (θ − R), R ← W
                    let _ = p.shallow_clone().f_add_(&(w - &*r));
                    r.copy_(w);
                }
            });
            Rebase::Kept {
                unsent_steps: self.stats.parts(),
            }
        } else {
            let dropped_steps = self.stats.parts();
            codec::load_weights(&mut self.model, weights)?;
            self.reference = copies(&self.model);
            self.optimizer = RmsProp::new(&self.model, RmsPropConfig::default());
            self.stats = GradientSum::new();
            Rebase::Fresh { dropped_steps }
        };
        // The learner's schedule and annealing are in its learning rate already.
        self.optimizer.set_config(RmsPropConfig {
            lr: settings.lr,
            alpha: settings.alpha,
            eps: settings.eps,
            max_update_norm: settings.max_update_norm,
            anneal_env_steps: 0,
            ..RmsPropConfig::default()
        });
        self.base = Some(Base {
            version: weights.version,
            env_steps: weights.env_steps,
            incarnation: weights.incarnation,
            incarnation_started_unix_ns: weights.incarnation_started_unix_ns,
        });
        Ok(rebase)
    }

    /// One RMSProp step with a worker's gradients message, computed on weights of the learner
    /// incarnation the host follows.
    pub fn step(&mut self, message: &bus::Gradients) -> Result<UpdateStep, LocalError> {
        let base = self.base.ok_or(LocalError::NoWeights)?;
        if message.incarnation != base.incarnation {
            return Err(LocalError::Incarnation {
                want: base.incarnation,
                got: message.incarnation,
            });
        }
        if message.kind != GradientsKind::Loss as i32 {
            return Err(LocalError::NotGradients);
        }
        let checked = codec::check_gradients(&self.model, message)?;
        let step = self.optimizer.apply_checked(&mut self.model, &checked, 0)?;
        self.stats.add(&without_tensors(message))?;
        Ok(step)
    }

    /// What the steps since the last change changed, as one message in `dtype` for the learner
    /// (`kind` weights change, `base_version` the version the host's copy is based on; sequence
    /// 0: the sender numbers it); `None` when no step was taken.
    pub fn take_change(&mut self, dtype: Dtype) -> Option<bus::Gradients> {
        let base = self.base?;
        let mut message = self.stats.take(dtype)?;
        message.tensors = tch::no_grad(|| {
            self.model
                .parameters()
                .iter()
                .zip(&mut self.reference)
                .map(|((name, p), r)| {
                    let change = encode_tensor(name, &(p - &*r), dtype);
                    r.copy_(p);
                    change
                })
                .collect()
        });
        message.kind = GradientsKind::WeightsChange as i32;
        message.base_version = base.version;
        message.incarnation = base.incarnation;
        Some(message)
    }

    /// The host's weights as a message for its workers: the base's version, incarnation and
    /// env steps, stamped `published_unix_ns` so that a worker sees they changed.
    pub fn weights(&self, published_unix_ns: u64) -> Option<bus::Weights> {
        let base = self.base?;
        let mut weights =
            codec::encode_weights(&self.model, base.version, base.env_steps, Dtype::F32);
        weights.published_unix_ns = published_unix_ns;
        weights.incarnation = base.incarnation;
        weights.incarnation_started_unix_ns = base.incarnation_started_unix_ns;
        Some(weights)
    }
}

fn copies(model: &ActorCritic) -> Vec<Tensor> {
    model
        .parameters()
        .iter()
        .map(|(_, p)| p.detach().copy())
        .collect()
}

/// A message's counts, loss terms and learning sums, without its tensors (no copy of them).
fn without_tensors(m: &bus::Gradients) -> bus::Gradients {
    bus::Gradients {
        base_version: m.base_version,
        actor: m.actor.clone(),
        worker: m.worker,
        model: m.model.clone(),
        env_steps: m.env_steps,
        rollouts: m.rollouts,
        tensors: Vec::new(),
        policy_loss: m.policy_loss,
        value_loss: m.value_loss,
        entropy: m.entropy,
        incarnation: m.incarnation,
        learning: m.learning,
        sequence: 0,
        kind: m.kind,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::a3c::Gradients;
    use crate::codec::GradientsMeta;
    use crate::model::{EncoderKind, HeadKind};

    const INCARNATION: u64 = 0x51;

    fn config() -> ModelConfig {
        ModelConfig {
            image_width: 32,
            image_height: 32,
            lstm_size: 16,
            ..ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete)
        }
    }

    fn settings() -> RmsPropConfig {
        RmsPropConfig {
            lr: 1e-3,
            ..RmsPropConfig::default()
        }
    }

    /// The learner's weights of `model` at `version`, with its optimizer's settings.
    fn weights_of(model: &ActorCritic, version: u64, incarnation: u64) -> bus::Weights {
        let mut w = codec::encode_weights(model, version, 0, Dtype::F32);
        w.incarnation = incarnation;
        let s = settings();
        w.optimizer = Some(bus::OptimizerSettings {
            lr: s.lr,
            alpha: s.alpha,
            eps: s.eps,
            max_update_norm: s.max_update_norm,
        });
        w
    }

    /// A message of random gradients for `model`'s parameters.
    fn gradients(model: &ActorCritic, seed: i64) -> bus::Gradients {
        tch::manual_seed(seed);
        let named = model
            .parameters()
            .iter()
            .map(|(n, p)| (n.clone(), Tensor::randn_like(p)))
            .collect();
        let meta = GradientsMeta {
            model: model.id(),
            env_steps: 120,
            rollouts: 6,
            ..GradientsMeta::default()
        };
        let mut m = codec::encode_gradients(&Gradients::new(named).unwrap(), Dtype::F32, &meta);
        m.incarnation = INCARNATION;
        m
    }

    fn max_diff(a: &ActorCritic, b: &ActorCritic) -> f64 {
        a.parameters()
            .iter()
            .zip(b.parameters())
            .map(|((_, x), (_, y))| (x - y).abs().max().double_value(&[]))
            .fold(0.0, f64::max)
    }

    /// A network holding `weights`.
    fn model_of(weights: &bus::Weights) -> ActorCritic {
        let mut model = ActorCritic::new(&config(), tch::Device::Cpu);
        codec::load_weights(&mut model, weights).unwrap();
        model
    }

    /// The learner adding `change` (any message of the model's tensors) to its weights.
    fn add(learner: &mut ActorCritic, change: &bus::Gradients) -> f64 {
        let checked = codec::check_gradients(learner, change).unwrap();
        crate::optim::add_checked(learner, &checked).unwrap()
    }

    #[test]
    fn a_hosts_change_is_the_learners_own_steps() {
        tch::manual_seed(1);
        let start = ActorCritic::new(&config(), tch::Device::Cpu);
        let weights = weights_of(&start, 7, INCARNATION);
        let messages: Vec<_> = (0..5).map(|i| gradients(&start, 10 + i)).collect();

        // The learner stepping each message itself.
        let mut stepped = model_of(&weights);
        let mut rmsprop = RmsProp::new(&stepped, settings());
        for m in &messages {
            let checked = codec::check_gradients(&stepped, m).unwrap();
            rmsprop.apply_checked(&mut stepped, &checked, 0).unwrap();
        }

        // A host stepping them and the learner adding the change.
        let mut host = LocalSteps::new(&config()).unwrap();
        assert_eq!(
            host.rebase(&weights).unwrap(),
            Rebase::Fresh { dropped_steps: 0 }
        );
        for m in &messages {
            host.step(m).unwrap();
        }
        assert_eq!(host.unsent_steps(), 5);
        let change = host.take_change(Dtype::F32).unwrap();
        assert_eq!(host.unsent_steps(), 0);
        assert_eq!(change.kind, GradientsKind::WeightsChange as i32);
        assert_eq!((change.base_version, change.incarnation), (7, INCARNATION));
        assert_eq!((change.env_steps, change.rollouts), (600, 30));
        let mut learner = model_of(&weights);
        let norm = add(&mut learner, &change);
        assert!(norm > 0.0);
        assert!(
            max_diff(&learner, &stepped) < 1e-6,
            "{}",
            max_diff(&learner, &stepped)
        );
        assert!(
            max_diff(&learner, &start) > 1e-3,
            "the steps moved the weights"
        );
        // Nothing more to send until another step.
        assert!(host.take_change(Dtype::F32).is_none());
    }

    #[test]
    fn a_rebase_keeps_the_steps_not_yet_sent() {
        tch::manual_seed(2);
        let start = ActorCritic::new(&config(), tch::Device::Cpu);
        let mut host = LocalSteps::new(&config()).unwrap();
        host.rebase(&weights_of(&start, 1, INCARNATION)).unwrap();
        host.step(&gradients(&start, 20)).unwrap();
        let sent = host.take_change(Dtype::F32).unwrap();
        host.step(&gradients(&start, 21)).unwrap();
        let theta = copies(&model_of(&host.weights(0).unwrap()));

        // The learner took the host's change and another host's: W = start + sent + other.
        let mut learner = model_of(&weights_of(&start, 1, INCARNATION));
        add(&mut learner, &sent);
        let r = copies(&learner);
        add(&mut learner, &gradients(&start, 22));
        let w = copies(&learner);

        let rebase = host.rebase(&weights_of(&learner, 3, INCARNATION)).unwrap();
        assert_eq!(rebase, Rebase::Kept { unsent_steps: 1 });
        assert_eq!(host.base().unwrap().version, 3);
        let after = model_of(&host.weights(0).unwrap());
        // θ' = W + (θ − R), R the learner's weights with the sent change in them.
        for (((_, a), w), (t, r)) in after.parameters().iter().zip(&w).zip(theta.iter().zip(&r)) {
            let want = w + (t - r);
            assert!((a - want).abs().max().double_value(&[]) < 1e-5);
        }
        // The unsent step goes out next, counted from the new weights.
        let next = host.take_change(Dtype::F32).unwrap();
        assert_eq!((next.env_steps, next.base_version), (120, 3));
    }

    #[test]
    fn another_incarnation_starts_the_host_afresh() {
        tch::manual_seed(3);
        let start = ActorCritic::new(&config(), tch::Device::Cpu);
        let mut host = LocalSteps::new(&config()).unwrap();
        host.rebase(&weights_of(&start, 1, INCARNATION)).unwrap();
        host.step(&gradients(&start, 30)).unwrap();
        let restarted = ActorCritic::new(&config(), tch::Device::Cpu);
        let rebase = host
            .rebase(&weights_of(&restarted, 0, INCARNATION + 1))
            .unwrap();
        assert_eq!(rebase, Rebase::Fresh { dropped_steps: 1 });
        let now = model_of(&host.weights(0).unwrap());
        assert_eq!(max_diff(&now, &restarted), 0.0);
        // Gradients computed for the old learner are refused, and nothing is left to send.
        assert!(matches!(
            host.step(&gradients(&start, 31)),
            Err(LocalError::Incarnation { .. })
        ));
        assert!(host.take_change(Dtype::F32).is_none());
    }

    #[test]
    fn a_host_needs_the_learners_settings_and_loss_gradients() {
        let start = ActorCritic::new(&config(), tch::Device::Cpu);
        let mut host = LocalSteps::new(&config()).unwrap();
        assert!(matches!(
            host.step(&gradients(&start, 40)),
            Err(LocalError::NoWeights)
        ));
        let mut old_learner = weights_of(&start, 1, INCARNATION);
        old_learner.optimizer = None;
        assert!(matches!(
            host.rebase(&old_learner),
            Err(LocalError::NoSettings)
        ));
        host.rebase(&weights_of(&start, 1, INCARNATION)).unwrap();
        let mut change = gradients(&start, 41);
        change.kind = GradientsKind::WeightsChange as i32;
        assert!(matches!(host.step(&change), Err(LocalError::NotGradients)));
        let mut nan = gradients(&start, 42);
        nan.tensors[0].data[..4].copy_from_slice(&f32::NAN.to_le_bytes());
        assert!(matches!(host.step(&nan), Err(LocalError::Codec(_))));
        assert_eq!(host.unsent_steps(), 0);
    }
}

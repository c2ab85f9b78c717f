//! A fixed probe of the network: one batch of rollouts a worker recorded once, run again
//! through each new version of its weights.
//!
//! The learning figures (entropy, value, the features' scales) are means over the states the
//! cars were in, and a dip in the driving changes those states: cars off the road see other
//! images. On the probe the states stay the same, so a change there is the network's own.
//!
//! ```text
//! H_probe   = mean_t H(pi(. | s_t))                      over the probe's N steps
//! V_probe   = mean_t V(s_t)
//! |h|_probe = mean_t mean_i |h_t,i|                      (the LSTM's outputs)
//! KL_probe  = mean_t sum_a pi_prev(a | s_t) (ln pi_prev(a | s_t) - ln pi(a | s_t))
//!             pi_prev: the policy at the previous measurement (discrete head only)
//! ```
//!
//! Each rollout starts from the LSTM state it was recorded with, as in the loss.

use tch::{Kind, Tensor};

use crate::a3c::{concat, unroll_rollouts, Rollout};
use crate::error::AgentError;
use crate::model::{ActorCritic, HeadKind};

/// The recorded rollouts and the policy of the last measurement.
pub struct Probe {
    rollouts: Vec<Rollout>,
    /// Log-probabilities `[N, 32]` at the previous measurement (discrete head).
    previous: Option<Tensor>,
}

/// Sums over the probe's steps of one measurement (means follow from `steps`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ProbeStats {
    pub steps: u32,
    pub entropy_sum: f64,
    pub value_sum: f64,
    pub hidden_abs_sum: f64,
    /// Steps with a KL from the previous measurement: 0 at the first one and for the
    /// continuous head.
    pub kl_steps: u32,
    pub kl_sum: f64,
}

impl Probe {
    /// A probe of the first `steps_per_rollout` steps of each of `rollouts` (their
    /// observations and initial states; rewards and bootstraps are not used). Empty rollouts
    /// are left out.
    pub fn new(rollouts: &[Rollout], steps_per_rollout: usize) -> Result<Self, AgentError> {
        let rollouts: Vec<Rollout> = rollouts
            .iter()
            .filter(|r| !r.steps.is_empty() && steps_per_rollout > 0)
            .map(|r| Rollout {
                initial_state: r.initial_state.detached(),
                steps: r.steps[..r.steps.len().min(steps_per_rollout)].to_vec(),
                bootstrap: None,
            })
            .collect();
        if rollouts.is_empty() {
            return Err(AgentError::Input("a probe needs at least one step".into()));
        }
        Ok(Self {
            rollouts,
            previous: None,
        })
    }

    /// Steps in the probe.
    pub fn steps(&self) -> usize {
        self.rollouts.iter().map(|r| r.steps.len()).sum()
    }

    /// Runs the probe through `model` (no gradients) and remembers its policy for the next
    /// measurement's KL.
    pub fn measure(&mut self, model: &ActorCritic) -> Result<ProbeStats, AgentError> {
        let _no_grad = tch::no_grad_guard();
        let outs = unroll_rollouts(model, &self.rollouts)?;
        let policy = concat(&outs, |o| &o.policy);
        let values = concat(&outs, |o| &o.values);
        let hidden = concat(&outs, |o| &o.hidden);
        let actions: Vec<_> = self
            .rollouts
            .iter()
            .flat_map(|r| r.steps.iter().map(|s| s.action))
            .collect();
        let (_, entropies) = model.log_prob_entropy(&policy, &actions);
        let sum = |t: &Tensor| t.sum(Kind::Double).double_value(&[]);
        let steps = actions.len() as u32;
        let mut stats = ProbeStats {
            steps,
            entropy_sum: sum(&entropies),
            value_sum: sum(&values),
            hidden_abs_sum: sum(&hidden.abs().mean_dim(1, false, Kind::Double)),
            kl_steps: 0,
            kl_sum: 0.0,
        };
        if model.config().head == HeadKind::Discrete {
            let logp = policy.log_softmax(1, Kind::Float);
            if let Some(previous) = &self.previous {
                let kl =
                    (previous.exp() * (previous - &logp)).sum_dim_intlist(1, false, Kind::Double);
                stats.kl_steps = steps;
                stats.kl_sum = sum(&kl);
            }
            self.previous = Some(logp);
        }
        for (what, value) in [
            ("probe entropy", stats.entropy_sum),
            ("probe value", stats.value_sum),
            ("probe |h|", stats.hidden_abs_sum),
            ("probe KL", stats.kl_sum),
        ] {
            if !value.is_finite() {
                return Err(AgentError::NonFinite { what, value });
            }
        }
        Ok(stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::a3c::{compute_batch_gradients, A3cConfig, RolloutStep};
    use crate::model::{EncoderKind, ModelConfig, PolicyInput, Sampling};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use tch::Device;

    fn rollouts(model: &ActorCritic, rng: &mut ChaCha8Rng) -> Vec<Rollout> {
        let cfg = model.config().clone();
        (0..2)
            .map(|_| {
                let initial_state = model.initial_state();
                let mut state = initial_state.clone();
                let mut prev = None;
                let steps = (0..4)
                    .map(|_| {
                        let observation = PolicyInput {
                            image: (0..cfg.image_bytes()).map(|_| rng.random()).collect(),
                            speed_mps: rng.random_range(0.0..30.0),
                            prev_action: prev,
                        };
                        let (action, _, next) = model
                            .act(&observation, &state, Sampling::Sample, rng)
                            .unwrap();
                        state = next;
                        prev = Some(action);
                        RolloutStep {
                            observation,
                            action,
                            reward: 1.0,
                        }
                    })
                    .collect();
                Rollout {
                    initial_state,
                    steps,
                    bootstrap: None,
                }
            })
            .collect()
    }

    /// The probe's means are those of the loss's own unroll of the same rollouts; its KL is 0
    /// for weights that did not change and positive once an update changed them.
    #[test]
    fn the_probe_measures_the_network_on_fixed_states() {
        tch::manual_seed(3);
        let cfg = ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete);
        let mut model = ActorCritic::new(&cfg, Device::Cpu);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let recorded = rollouts(&model, &mut rng);
        assert_eq!(Probe::new(&recorded, 3).unwrap().steps(), 6);
        let mut probe = Probe::new(&recorded, usize::MAX).unwrap();
        assert_eq!(probe.steps(), 8);

        let first = probe.measure(&model).unwrap();
        let (grads, loss, _) =
            compute_batch_gradients(&mut model, &recorded, &A3cConfig::default()).unwrap();
        assert_eq!((first.steps, first.kl_steps), (8, 0));
        assert!(
            (first.entropy_sum - f64::from(loss.entropy)).abs() < 1e-4,
            "{first:?} {loss:?}"
        );
        assert!(
            (first.value_sum - loss.value_sum).abs() < 1e-4,
            "{first:?} {loss:?}"
        );
        assert!(
            (first.hidden_abs_sum - loss.hidden_abs_sum).abs() < 1e-6,
            "{first:?}"
        );

        let same = probe.measure(&model).unwrap();
        assert_eq!(same.kl_steps, 8);
        assert!(same.kl_sum.abs() < 1e-6, "{same:?}");

        let mut rmsprop =
            crate::optim::RmsProp::new(&model, crate::optim::RmsPropConfig::default());
        rmsprop.apply(&mut model, &grads, 0).unwrap();
        let moved = probe.measure(&model).unwrap();
        assert!(moved.kl_sum > 1e-9, "{moved:?}");
        assert!(moved.entropy_sum != first.entropy_sum, "{moved:?}");
    }

    #[test]
    fn an_empty_probe_is_refused() {
        let cfg = ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete);
        let model = ActorCritic::new(&cfg, Device::Cpu);
        let empty = Rollout {
            initial_state: model.initial_state(),
            steps: Vec::new(),
            bootstrap: None,
        };
        assert!(matches!(
            Probe::new(&[empty], 10),
            Err(AgentError::Input(_))
        ));
    }
}

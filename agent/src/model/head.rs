//! The policy head's distributions: log-probabilities and entropies of actions (for the loss),
//! and the probabilities shown to people (for monitoring and evaluation).

use tch::{Device, Kind, Tensor};

use super::architecture::HeadKind;
use super::lstm::LstmState;
use super::network::ActorCritic;
use super::policy_input::PolicyInput;
use crate::actions::{Action, Controls};
use crate::error::AgentError;

/// Bounds of the continuous head's log standard deviations (in the pre-squash space).
pub const LOG_STD_MIN: f64 = -5.0;
pub const LOG_STD_MAX: f64 = 1.0;

/// Bound of the pre-squash value recovered from stored steering and gas (atanh and logit of
/// values saturated to exactly -1, 0 or 1 in f32).
pub const PRE_SQUASH_BOUND: f32 = 7.0;

impl ActorCritic {
    /// The continuous head's log standard deviations, clamped, `[2]`.
    pub(super) fn log_std(&self) -> Tensor {
        self.log_std
            .as_ref()
            .expect("continuous head")
            .clamp(LOG_STD_MIN, LOG_STD_MAX)
    }

    /// Log-probabilities `[T]` of `actions` and entropies `[T]` under policy outputs `[T, P]`.
    ///
    /// Continuous head: steering = tanh(u), gas = sigmoid(u') with u, u' normal; the
    /// log-probability is that of (u, u') recovered from the stored controls (the squashing's
    /// Jacobian does not depend on the parameters and is left out), plus the Bernoulli terms of
    /// brake and hand brake (> 0.5 counts as pressed); the entropy is that of the normals plus the
    /// Bernoullis.
    pub fn log_prob_entropy(&self, policy: &Tensor, actions: &[Action]) -> (Tensor, Tensor) {
        let device = self.device;
        match self.config.head {
            HeadKind::Discrete => {
                let logp = policy.log_softmax(1, Kind::Float);
                let idx: Vec<i64> = actions.iter().map(|a| a.class() as i64).collect();
                let idx = Tensor::from_slice(&idx).to_device(device).unsqueeze(1);
                let chosen = logp.gather(1, &idx, false).squeeze_dim(1);
                let entropy = -(logp.exp() * &logp).sum_dim_intlist(1, false, Kind::Float);
                (chosen, entropy)
            }
            HeadKind::Continuous => {
                let mut v = Vec::with_capacity(actions.len() * 4);
                for a in actions {
                    v.extend_from_slice(&continuous_target(a.controls()));
                }
                let target = Tensor::from_slice(&v)
                    .reshape([actions.len() as i64, 4])
                    .to_device(device);
                let mean = policy.narrow(1, 0, 2);
                let logits = policy.narrow(1, 2, 2);
                let log_std = self.log_std();
                let z = (target.narrow(1, 0, 2) - &mean) * (-&log_std).exp();
                let half_ln_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
                let normal_logp = z.square() * -0.5 - &log_std - half_ln_2pi;
                let b = target.narrow(1, 2, 2);
                // log sigmoid(l) = -softplus(-l); log(1 - sigmoid(l)) = -softplus(l).
                let not_b: Tensor = 1.0 - &b;
                let bern_nll: Tensor = &b * (-&logits).softplus() + not_b * logits.softplus();
                let bern_logp = -bern_nll;
                let logp = normal_logp.sum_dim_intlist(1, false, Kind::Float)
                    + bern_logp.sum_dim_intlist(1, false, Kind::Float);
                let normal_entropy = (&log_std + (0.5 + half_ln_2pi)).sum(Kind::Float);
                let p = logits.sigmoid();
                let not_p: Tensor = 1.0 - &p;
                let bern_entropy: Tensor = &p * (-&logits).softplus() + not_p * logits.softplus();
                let entropy = bern_entropy.sum_dim_intlist(1, false, Kind::Float) + normal_entropy;
                (logp, entropy)
            }
        }
    }

    /// Action probabilities (discrete head; the brake and hand brake probabilities after the two
    /// means for the continuous one) and the value of one observation, under `no_grad`, without
    /// choosing: for monitoring and evaluation.
    pub fn policy_and_value(
        &self,
        obs: &PolicyInput,
        state: &LstmState,
    ) -> Result<(Vec<f32>, f32, LstmState), AgentError> {
        tch::no_grad(|| {
            let u = self.unroll(&[obs], state)?;
            let p = match self.config.head {
                HeadKind::Discrete => u.policy.softmax(1, Kind::Float),
                HeadKind::Continuous => Tensor::cat(
                    &[u.policy.narrow(1, 0, 2), u.policy.narrow(1, 2, 2).sigmoid()],
                    1,
                ),
            };
            let p = Vec::<f32>::try_from(p.to_device(Device::Cpu).flatten(0, -1))?;
            Ok((p, u.values.double_value(&[0]) as f32, u.state))
        })
    }
}

/// Pre-squash targets of the continuous head: (atanh steering, logit gas, brake, hand brake).
pub fn continuous_target(c: Controls) -> [f32; 4] {
    let b = PRE_SQUASH_BOUND;
    let s = c.steering.clamp(-1.0, 1.0);
    let u_s = (0.5 * ((1.0 + s) / (1.0 - s)).ln()).clamp(-b, b);
    let g = c.gas.clamp(0.0, 1.0);
    let u_g = (g / (1.0 - g)).ln().clamp(-b, b);
    let pressed = |x: f32| if x > 0.5 { 1.0 } else { 0.0 };
    let nan_to_zero = |x: f32| if x.is_nan() { 0.0 } else { x };
    [
        nan_to_zero(u_s),
        nan_to_zero(u_g),
        pressed(c.brake),
        pressed(c.hand_brake),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn continuous_targets_invert_the_squashing() {
        let t = continuous_target(Controls::new(
            0.5f32.tanh(),
            1.0 / (1.0 + 0.3f32.exp()),
            1.0,
            0.0,
        ));
        assert!((t[0] - 0.5).abs() < 1e-5 && (t[1] + 0.3).abs() < 1e-5);
        assert_eq!((t[2], t[3]), (1.0, 0.0));
        let sat = continuous_target(Controls::new(1.0, 0.0, 0.0, 1.0));
        assert_eq!(sat, [PRE_SQUASH_BOUND, -PRE_SQUASH_BOUND, 0.0, 1.0]);
    }
}

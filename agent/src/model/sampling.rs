//! Choosing an action from the policy: sampled for training, greedy for evaluation.

use rand::Rng;
use tch::Device;

use super::architecture::HeadKind;
use super::lstm::LstmState;
use super::network::ActorCritic;
use super::policy_input::PolicyInput;
use crate::actions::{Action, Controls};
use crate::error::AgentError;

/// How [`ActorCritic::act`] picks an action.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Sampling {
    /// Sample from the policy (training).
    #[default]
    Sample,
    /// The most likely class, or the means and the likelier brake values (evaluation).
    Greedy,
}

impl ActorCritic {
    /// Picks an action for one step of a game, under `no_grad`: returns the action, the value of
    /// the observation and the LSTM state to pass with the next observation.
    pub fn act<R: Rng + ?Sized>(
        &self,
        obs: &PolicyInput,
        state: &LstmState,
        sampling: Sampling,
        rng: &mut R,
    ) -> Result<(Action, f32, LstmState), AgentError> {
        let (mut actions, values, next) = self.act_batch(&[obs], state, sampling, rng)?;
        Ok((actions.remove(0), values[0], next))
    }

    /// [`act`](Self::act) for N games in one forward pass: game i's observation `obs[i]` with
    /// row i of `state` (`[N, lstm_size]`, e.g. [`LstmState::cat`]). Returns an action and a
    /// value per game and the next state of all of them. Actions are drawn in game order, so the
    /// same rng gives the same actions for the same inputs.
    pub fn act_batch<R: Rng + ?Sized>(
        &self,
        obs: &[&PolicyInput],
        state: &LstmState,
        sampling: Sampling,
        rng: &mut R,
    ) -> Result<(Vec<Action>, Vec<f32>, LstmState), AgentError> {
        let (out, values, next) = tch::no_grad(|| -> Result<_, AgentError> {
            let u = self.step_batch(obs, state)?;
            let out = Vec::<f32>::try_from(u.policy.to_device(Device::Cpu).flatten(0, -1))?;
            let values = Vec::<f32>::try_from(u.values.to_device(Device::Cpu))?;
            Ok((out, values, u.state))
        })?;
        let width = self.config.head.policy_outputs() as usize;
        let log_std = match self.config.head {
            HeadKind::Discrete => Vec::new(),
            HeadKind::Continuous => Vec::<f32>::try_from(self.log_std().to_device(Device::Cpu))?,
        };
        let actions = out
            .chunks(width)
            .map(|row| match self.config.head {
                HeadKind::Discrete => Action::Class(pick_class(row, sampling, rng)),
                HeadKind::Continuous => {
                    Action::Continuous(pick_continuous(row, &log_std, sampling, rng))
                }
            })
            .collect();
        Ok((actions, values, next))
    }
}

fn pick_class<R: Rng + ?Sized>(logits: &[f32], sampling: Sampling, rng: &mut R) -> u32 {
    let argmax = || {
        let mut best = 0;
        for (i, &l) in logits.iter().enumerate() {
            if l > logits[best] {
                best = i;
            }
        }
        best as u32
    };
    match sampling {
        Sampling::Greedy => argmax(),
        Sampling::Sample => {
            let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let weights: Vec<f32> = logits.iter().map(|&l| (l - max).exp()).collect();
            let total: f32 = weights.iter().sum();
            if !total.is_finite() || total <= 0.0 {
                return argmax();
            }
            let mut x = rng.random::<f32>() * total;
            for (i, w) in weights.iter().enumerate() {
                if x < *w {
                    return i as u32;
                }
                x -= w;
            }
            (logits.len() - 1) as u32
        }
    }
}

fn standard_normal<R: Rng + ?Sized>(rng: &mut R) -> f32 {
    // Box-Muller; 1 - u in (0, 1] keeps the logarithm finite.
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    ((-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()) as f32
}

fn pick_continuous<R: Rng + ?Sized>(
    out: &[f32],
    log_std: &[f32],
    sampling: Sampling,
    rng: &mut R,
) -> Controls {
    let sigmoid = |x: f32| 1.0 / (1.0 + (-x).exp());
    let (u_s, u_g, brake, hand) = match sampling {
        Sampling::Greedy => (out[0], out[1], out[2] > 0.0, out[3] > 0.0),
        Sampling::Sample => (
            out[0] + log_std[0].exp() * standard_normal(rng),
            out[1] + log_std[1].exp() * standard_normal(rng),
            rng.random::<f32>() < sigmoid(out[2]),
            rng.random::<f32>() < sigmoid(out[3]),
        ),
    };
    let clean = |x: f32, lo: f32, hi: f32| if x.is_nan() { 0.0 } else { x.clamp(lo, hi) };
    Controls::new(
        clean(u_s.tanh(), -1.0, 1.0),
        clean(sigmoid(u_g), 0.0, 1.0),
        brake as u8 as f32,
        hand as u8 as f32,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{EncoderKind, ModelConfig};
    use rand::SeedableRng;
    use tch::Kind;

    #[test]
    fn act_is_deterministic_given_the_rng_and_carries_state() {
        tch::manual_seed(1);
        for head in [HeadKind::Discrete, HeadKind::Continuous] {
            let cfg = ModelConfig {
                head,
                ..ModelConfig::new(EncoderKind::Mnih, head)
            };
            let m = ActorCritic::new(&cfg, Device::Cpu);
            let obs = PolicyInput {
                image: (0..cfg.image_bytes()).map(|i| (i % 251) as u8).collect(),
                speed_mps: 10.0,
                prev_action: None,
            };
            let s0 = m.initial_state();
            let mut r1 = rand_chacha::ChaCha8Rng::seed_from_u64(3);
            let mut r2 = rand_chacha::ChaCha8Rng::seed_from_u64(3);
            let (a1, v1, s1) = m.act(&obs, &s0, Sampling::Sample, &mut r1).unwrap();
            let (a2, v2, _) = m.act(&obs, &s0, Sampling::Sample, &mut r2).unwrap();
            assert_eq!(a1, a2);
            assert_eq!(v1, v2);
            assert!(a1.controls().validate().is_ok());
            assert!(s1.h.abs().sum(Kind::Float).double_value(&[]) > 0.0);
            let obs2 = PolicyInput {
                prev_action: Some(a1),
                ..obs.clone()
            };
            let (_, v3, _) = m.act(&obs2, &s1, Sampling::Greedy, &mut r1).unwrap();
            assert_ne!(v1, v3);
            let bad = PolicyInput {
                image: vec![0; 10],
                ..obs
            };
            assert!(m.act(&bad, &s0, Sampling::Greedy, &mut r1).is_err());
        }
    }

    #[test]
    fn a_batch_acts_as_its_games_would_one_by_one() {
        tch::manual_seed(2);
        let cfg = ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete);
        let m = ActorCritic::new(&cfg, Device::Cpu);
        let games: Vec<PolicyInput> = (0..3u8)
            .map(|g| PolicyInput {
                image: (0..cfg.image_bytes())
                    .map(|i| (i as u8).wrapping_mul(g + 1))
                    .collect(),
                speed_mps: f32::from(g) * 5.0,
                prev_action: (g > 0).then_some(Action::Class(u32::from(g))),
            })
            .collect();
        // Different states per game: one step from zeros on other inputs.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let states: Vec<LstmState> = games
            .iter()
            .rev()
            .map(|o| {
                m.act(o, &m.initial_state(), Sampling::Greedy, &mut rng)
                    .unwrap()
                    .2
            })
            .collect();
        let refs: Vec<&PolicyInput> = games.iter().collect();
        let state_refs: Vec<&LstmState> = states.iter().collect();
        let (actions, values, next) = m
            .act_batch(
                &refs,
                &LstmState::cat(&state_refs),
                Sampling::Greedy,
                &mut rng,
            )
            .unwrap();
        assert_eq!(next.batch_size(), 3);
        for (g, obs) in games.iter().enumerate() {
            let (a, v, s) = m.act(obs, &states[g], Sampling::Greedy, &mut rng).unwrap();
            assert_eq!(actions[g], a, "game {g}");
            assert!(
                (values[g] - v).abs() < 1e-5,
                "game {g}: {} vs {v}",
                values[g]
            );
            let diff = (&next.row(g).h - &s.h).abs().max().double_value(&[]);
            assert!(diff < 1e-5, "game {g}: state differs by {diff}");
        }
        let wrong = m.act_batch(&refs, &states[0], Sampling::Greedy, &mut rng);
        assert!(wrong.unwrap_err().to_string().contains("3 observations"));
    }

    #[test]
    fn sampling_follows_the_probabilities() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let logits = [0.0, (3.0f32).ln(), f32::NEG_INFINITY];
        let mut counts = [0; 3];
        for _ in 0..4000 {
            counts[pick_class(&logits, Sampling::Sample, &mut rng) as usize] += 1;
        }
        assert_eq!(counts[2], 0);
        let frac = counts[1] as f64 / 4000.0;
        assert!((frac - 0.75).abs() < 0.03, "{frac}");
        assert_eq!(pick_class(&logits, Sampling::Greedy, &mut rng), 1);
    }
}

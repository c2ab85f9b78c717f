//! The learning diagnostics (CleanRL's `losses/*`): every gradients message carries sums over
//! its env steps ([`rally_proto::bus::LearningStats`] and the loss terms); [`LearningSums`] adds
//! them up over any number of messages and [`LearningFigures`] are the means made of them.
//!
//! | figure | formula (sums over the env steps t of the messages) |
//! | --- | --- |
//! | `policy_loss`, `value_loss`, `entropy` | the loss terms' sums / steps (entropy in nats) |
//! | `entropy_rel` | `entropy / ln(classes)`: 1 is the uniform policy, 0 a deterministic one |
//! | `grad_norm_mean`, `grad_norm_max` | over messages, of the norm before clipping |
//! | `clipped_share` | messages whose gradient was clipped / messages |
//! | `return_mean`, `value_mean` | `sum R_t / n`, `sum V_t / n` |
//! | `advantage_mean`, `advantage_std` | of `A_t = R_t - V_t` |
//! | `explained_variance` | `1 - Var(A) / Var(R)`: 1 is a perfect critic, 0 one no better than the mean, below 0 worse |
//! | `features_zero_share` | the share of the encoder's outputs (after its ReLU) that are 0, mean over steps: 1 is features that died |
//! | `lstm_saturated_share` | the share of the LSTM's outputs with \|h\| > 0.95, mean over steps: 1 is an LSTM stuck at its limits |
//! | `features_abs_mean`, `hidden_abs_mean` | the mean \|x\| of the encoder's outputs and of the LSTM's, mean over steps: their scale |
//! | `probe_entropy_rel`, `probe_value_mean`, `probe_hidden_abs_mean` | the same figures on the workers' fixed probes (`rally_agent::probe`), sums over the probes' steps / those steps; `None` in an interval without a measurement |
//! | `probe_kl_mean` | `KL(previous policy \|\| this one)` on the probes, between a worker's consecutive measurements (about a second apart), mean over the steps |

use rally_proto::bus::Gradients;
use serde::{Deserialize, Serialize};

/// Sums over gradients messages; [`LearningSums::figures`] turns them into means.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LearningSums {
    /// Messages that carried learning stats.
    pub updates: u64,
    pub steps: u64,
    policy_loss: f64,
    value_loss: f64,
    entropy: f64,
    grad_norm: f64,
    grad_norm_max: f64,
    clipped: u64,
    returns: f64,
    returns_sq: f64,
    values: f64,
    advantages: f64,
    advantages_sq: f64,
    features_zero: f64,
    lstm_saturated: f64,
    features_abs: f64,
    hidden_abs: f64,
    probe_steps: u64,
    probe_entropy: f64,
    probe_value: f64,
    probe_hidden_abs: f64,
    probe_kl_steps: u64,
    probe_kl: f64,
}

impl LearningSums {
    /// Adds one message; one without learning stats (an older sender) or without steps adds
    /// nothing and returns false.
    pub fn add(&mut self, grads: &Gradients) -> bool {
        let Some(stats) = grads.learning.as_ref().filter(|s| s.steps > 0) else {
            return false;
        };
        self.updates += 1;
        self.steps += u64::from(stats.steps);
        self.policy_loss += f64::from(grads.policy_loss);
        self.value_loss += f64::from(grads.value_loss);
        self.entropy += f64::from(grads.entropy);
        self.grad_norm += f64::from(stats.grad_norm);
        self.grad_norm_max = self.grad_norm_max.max(f64::from(stats.grad_norm));
        self.clipped += u64::from(stats.clipped);
        self.returns += stats.return_sum;
        self.returns_sq += stats.return_sq_sum;
        self.values += stats.value_sum;
        self.advantages += stats.advantage_sum;
        self.advantages_sq += stats.advantage_sq_sum;
        self.features_zero += stats.features_zero_sum;
        self.lstm_saturated += stats.lstm_saturated_sum;
        self.features_abs += stats.features_abs_sum;
        self.hidden_abs += stats.hidden_abs_sum;
        if stats.probe_steps > 0 {
            self.probe_steps += u64::from(stats.probe_steps);
            self.probe_entropy += stats.probe_entropy_sum;
            self.probe_value += stats.probe_value_sum;
            self.probe_hidden_abs += stats.probe_hidden_abs_sum;
        }
        if stats.probe_kl_steps > 0 {
            self.probe_kl_steps += u64::from(stats.probe_kl_steps);
            self.probe_kl += stats.probe_kl_sum;
        }
        true
    }

    /// The means, when at least one message added to them; `classes` is the size of a discrete
    /// policy's action set (None for a continuous head, whose entropy has no maximum).
    pub fn figures(&self, classes: Option<usize>) -> Option<LearningFigures> {
        if self.updates == 0 || self.steps == 0 {
            return None;
        }
        let n = self.steps as f64;
        let entropy = self.entropy / n;
        let variance = |sum: f64, sum_sq: f64| (sum_sq / n - (sum / n).powi(2)).max(0.0);
        let return_var = variance(self.returns, self.returns_sq);
        let advantage_var = variance(self.advantages, self.advantages_sq);
        let probe = |sum: f64| (self.probe_steps > 0).then(|| sum / self.probe_steps as f64);
        let relative = |nats: f64| classes.filter(|&c| c > 1).map(|c| nats / (c as f64).ln());
        Some(LearningFigures {
            updates: self.updates,
            steps: self.steps,
            policy_loss: self.policy_loss / n,
            value_loss: self.value_loss / n,
            entropy,
            entropy_rel: relative(entropy),
            grad_norm_mean: self.grad_norm / self.updates as f64,
            grad_norm_max: self.grad_norm_max,
            clipped_share: self.clipped as f64 / self.updates as f64,
            return_mean: self.returns / n,
            value_mean: self.values / n,
            advantage_mean: self.advantages / n,
            advantage_std: advantage_var.sqrt(),
            // Returns without spread (one step, or all alike) explain nothing either way.
            explained_variance: (return_var > 1e-12).then(|| 1.0 - advantage_var / return_var),
            features_zero_share: self.features_zero / n,
            lstm_saturated_share: self.lstm_saturated / n,
            features_abs_mean: self.features_abs / n,
            hidden_abs_mean: self.hidden_abs / n,
            probe_entropy_rel: probe(self.probe_entropy).and_then(relative),
            probe_value_mean: probe(self.probe_value),
            probe_hidden_abs_mean: probe(self.probe_hidden_abs),
            probe_kl_mean: (self.probe_kl_steps > 0)
                .then(|| self.probe_kl / self.probe_kl_steps as f64),
        })
    }
}

/// The learning diagnostics over a set of gradients messages (the table in the module comment).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LearningFigures {
    pub updates: u64,
    pub steps: u64,
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    pub entropy_rel: Option<f64>,
    pub grad_norm_mean: f64,
    pub grad_norm_max: f64,
    pub clipped_share: f64,
    pub return_mean: f64,
    pub value_mean: f64,
    pub advantage_mean: f64,
    pub advantage_std: f64,
    pub explained_variance: Option<f64>,
    pub features_zero_share: f64,
    pub lstm_saturated_share: f64,
    pub features_abs_mean: f64,
    pub hidden_abs_mean: f64,
    pub probe_entropy_rel: Option<f64>,
    pub probe_value_mean: Option<f64>,
    pub probe_hidden_abs_mean: Option<f64>,
    pub probe_kl_mean: Option<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use rally_proto::bus::LearningStats;

    /// A message of `values` V_t and `returns` R_t, with loss terms as the A3C loss sums them.
    fn message(returns: &[f64], values: &[f64], grad_norm: f32, clipped: bool) -> Gradients {
        let adv: Vec<f64> = returns.iter().zip(values).map(|(r, v)| r - v).collect();
        Gradients {
            policy_loss: 1.0,
            value_loss: adv.iter().map(|a| 0.5 * a * a).sum::<f64>() as f32,
            entropy: returns.len() as f32 * (32f32).ln(),
            learning: Some(LearningStats {
                steps: returns.len() as u32,
                grad_norm,
                clipped,
                return_sum: returns.iter().sum(),
                return_sq_sum: returns.iter().map(|r| r * r).sum(),
                value_sum: values.iter().sum(),
                advantage_sum: adv.iter().sum(),
                advantage_sq_sum: adv.iter().map(|a| a * a).sum(),
                // Every step with half its features at 0, the first one's LSTM saturated.
                features_zero_sum: 0.5 * returns.len() as f64,
                lstm_saturated_sum: 1.0,
                features_abs_sum: 2.0 * returns.len() as f64,
                hidden_abs_sum: 0.25 * returns.len() as f64,
                ..Default::default()
            }),
            ..Default::default()
        }
    }

    #[test]
    fn two_messages_average_as_one_set_of_steps() {
        let mut sums = LearningSums::default();
        assert!(sums.add(&message(&[1.0, 3.0], &[1.0, 3.0], 10.0, false)));
        assert!(sums.add(&message(&[5.0, 7.0], &[4.0, 8.0], 50.0, true)));
        let f = sums.figures(Some(32)).unwrap();
        assert_eq!((f.updates, f.steps), (2, 4));
        assert_eq!(f.return_mean, 4.0);
        assert_eq!(f.value_mean, 4.0);
        assert_eq!(f.advantage_mean, 0.0);
        // Advantages 0, 0, 1, -1: variance 0.5; returns 1, 3, 5, 7: variance 5.
        assert!((f.advantage_std - 0.5f64.sqrt()).abs() < 1e-12);
        assert!((f.explained_variance.unwrap() - 0.9).abs() < 1e-12);
        assert!((f.entropy_rel.unwrap() - 1.0).abs() < 1e-6);
        assert_eq!((f.grad_norm_mean, f.grad_norm_max), (30.0, 50.0));
        assert_eq!(f.clipped_share, 0.5);
        assert_eq!(f.policy_loss, 0.5);
        assert_eq!(f.value_loss, 0.25);
        assert_eq!((f.features_zero_share, f.lstm_saturated_share), (0.5, 0.5));
        assert_eq!((f.features_abs_mean, f.hidden_abs_mean), (2.0, 0.25));
        // No message carried a probe.
        assert_eq!(
            (f.probe_entropy_rel, f.probe_value_mean, f.probe_kl_mean),
            (None, None, None)
        );
    }

    /// The probes' figures are means over their own steps, whatever the messages' steps; the KL
    /// only over the measurements that had a previous one.
    #[test]
    fn the_probes_average_over_their_own_steps() {
        let mut sums = LearningSums::default();
        let with_probe = |kl_steps: u32, kl_sum: f64| {
            let mut m = message(&[1.0, 3.0], &[1.0, 3.0], 10.0, false);
            let stats = m.learning.as_mut().unwrap();
            stats.probe_steps = 10;
            stats.probe_entropy_sum = 10.0 * 0.5 * (32f64).ln();
            stats.probe_value_sum = 40.0;
            stats.probe_hidden_abs_sum = 3.0;
            stats.probe_kl_steps = kl_steps;
            stats.probe_kl_sum = kl_sum;
            m
        };
        sums.add(&with_probe(0, 0.0));
        sums.add(&message(&[1.0, 3.0], &[1.0, 3.0], 10.0, false));
        sums.add(&with_probe(10, 0.02));
        let f = sums.figures(Some(32)).unwrap();
        assert!((f.probe_entropy_rel.unwrap() - 0.5).abs() < 1e-12);
        assert_eq!(f.probe_value_mean, Some(4.0));
        assert_eq!(f.probe_hidden_abs_mean, Some(0.3));
        assert!((f.probe_kl_mean.unwrap() - 0.002).abs() < 1e-15);
    }

    #[test]
    fn a_critic_worse_than_the_mean_explains_a_negative_share() {
        let mut sums = LearningSums::default();
        sums.add(&message(&[1.0, 2.0], &[2.0, 1.0], 1.0, false));
        let f = sums.figures(None).unwrap();
        assert!(f.explained_variance.unwrap() < 0.0);
        assert_eq!(f.entropy_rel, None);
    }

    #[test]
    fn messages_without_stats_add_nothing() {
        let mut sums = LearningSums::default();
        assert!(!sums.add(&Gradients::default()));
        assert_eq!(sums.figures(Some(32)), None);
        // One step: the returns have no spread, so no explained variance.
        sums.add(&message(&[2.0], &[1.0], 1.0, false));
        assert_eq!(sums.figures(Some(32)).unwrap().explained_variance, None);
    }
}

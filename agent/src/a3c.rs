//! The A3C loss over one rollout or a batch of them (Mnih et al. 2016, algorithm S3) and its
//! clipped gradients.
//!
//! For a rollout of T <= t_max steps with rewards r_t, values V_t = V(s_t) and actions a_t:
//!
//! ```text
//! R_T = 0 if the last step ended the episode, else V(s_T) (the bootstrap observation, no grad)
//! R_t = c * r_t + gamma * ((1 - lambda) * V_{t+1} + lambda * R_{t+1})
//!                                   (t = T-1 .. 0; c = reward_scale; V_T = R_T; values detached)
//! A_t = R_t - V_t                                    (advantage, detached)
//! A'_t = (A_t - mean A) / (std A + 1e-8) if normalize_advantages (over the batch), else A_t
//! policy_loss = sum_t -log pi(a_t | s_t) * A'_t
//! entropy     = sum_t H(pi(. | s_t))
//! value_loss  = sum_t 0.5 * (R_t - V_t)^2                       (value_loss = squared)
//!             = sum_t huber_delta(R_t - V_t)                     (value_loss = huber)
//!   huber_d(e) = 0.5 e^2 if |e| <= d, else d (|e| - d / 2)      (PyTorch's huber_loss)
//! total       = policy_loss - entropy_beta * entropy + value_loss_coef * value_loss
//! ```
//!
//! With `critic_trains_features` off, V_t in `value_loss` is the value head on the LSTM output
//! h_t detached: the same numbers, but the critic's gradient stops at its own head, and the
//! encoder and the LSTM learn from the policy's terms alone.
//!
//! A batch of rollouts (a worker's E games, see [`compute_batch_gradients`]) sums `total` over
//! its rollouts, each with its own returns and bootstrap: one gradient, clipped once.
//!
//! With `gae_lambda` = 1 (the default) R_t are the n-step returns `c r_t + gamma R_{t+1}` of
//! Mnih et al.; below 1 they are lambda-returns, and A_t is then the generalised advantage
//! estimate of Schulman et al. 2016 (`sum_k (gamma lambda)^k delta_{t+k}`, `delta_t = c r_t +
//! gamma V_{t+1} - V_t`): less variance from the rewards far ahead, more bias from the critic.
//!
//! Sums over steps, not means (as in Mnih et al.'s accumulated gradients): every env step weighs
//! the same whatever the rollout's length. The gradient of `total` is then clipped to a global
//! L2 norm of `max_grad_norm` (PyTorch's `clip_grad_norm_`: scaled by
//! `max_norm / (norm + 1e-6)` when that is below 1); `max_grad_norm` 0 leaves it as it is.

use tch::{Kind, Tensor};

use crate::actions::Action;
use crate::error::AgentError;
use crate::model::{ActorCritic, LstmState, PolicyInput, Unrolled};

/// A3C hyper-parameters. The defaults are `rally train`'s; where they differ from the paper's
/// plain A3C (configs/paper.toml), docs/training.md, "Why these defaults", says why.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
// Unknown keys are errors: a typo in a config file (`gama`) must not train with the default.
#[serde(default, deny_unknown_fields)]
pub struct A3cConfig {
    pub gamma: f64,
    /// Steps per rollout (the actors' business; here only for the config file).
    pub t_max: usize,
    pub entropy_beta: f64,
    pub value_loss_coef: f64,
    /// Global L2 norm the gradients are clipped to; 0: not clipped, so a gradient's size
    /// reaches the optimizer (RMSProp divides each parameter's by its own running RMS).
    pub max_grad_norm: f64,
    /// A run cut short by a clock (the game's time limit) bootstraps its last rollout from
    /// V(s_T) like any other rollout: the state was not terminal. Off: every end of a run
    /// returns 0 after it (the paper's plain A3C). The actors' business, like `t_max`.
    pub bootstrap_at_time_limit: bool,
    /// Factor on every reward before the returns (the critic then learns scaled returns).
    pub reward_scale: f64,
    /// The policy term uses the batch's advantages standardised (mean 0, std 1): the policy
    /// gradient's scale no longer follows the returns', so `entropy_beta` keeps its weight.
    pub normalize_advantages: bool,
    /// GAE's lambda, 0 to 1: 1 gives the n-step returns (the paper's A3C); lower values weigh
    /// the critic's estimate of the next states more (see the module comment).
    pub gae_lambda: f64,
    /// How the critic's error is charged: `squared` (the paper's) or `huber`, whose gradient
    /// per step is at most `huber_delta`: a return far from the value (a crash the critic did
    /// not see coming) no longer dominates the clipped gradient's direction.
    pub value_loss: ValueLoss,
    /// Where `huber` turns from squared to linear, in (scaled) return units.
    pub huber_delta: f64,
    /// Whether the critic's loss trains the features both heads share (the encoder and the
    /// LSTM), as in the paper's one network. Off: it trains only the value head, so a critic
    /// knocked off by a few bad returns cannot drag the policy's features with it.
    pub critic_trains_features: bool,
}

/// The critic's loss on the error `R_t - V_t` (see the module comment).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ValueLoss {
    #[default]
    Squared,
    Huber,
}

impl Default for A3cConfig {
    fn default() -> Self {
        Self {
            gamma: 0.99,
            // The paper's 5: docs/training.md, "Why these defaults".
            t_max: 20,
            entropy_beta: 0.01,
            // The paper's 0.5: docs/training.md, "Why these defaults".
            value_loss_coef: 0.1,
            max_grad_norm: 40.0,
            // A clock is not a crash (the paper's plain A3C: false).
            bootstrap_at_time_limit: true,
            reward_scale: 1.0,
            normalize_advantages: false,
            gae_lambda: 1.0,
            value_loss: ValueLoss::Squared,
            huber_delta: 10.0,
            critic_trains_features: true,
        }
    }
}

/// A value of the `[a3c]` section that cannot train; the message names the key.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum A3cConfigError {
    #[error("a3c.t_max must be at least 1")]
    NoSteps,
    #[error("a3c.{key} must be {meaning}, got {value}")]
    OutOfRange {
        key: &'static str,
        meaning: &'static str,
        value: f64,
    },
}

impl A3cConfig {
    /// Checks what the loss would only find out as NaNs or nothing learned.
    pub fn validate(&self) -> Result<(), A3cConfigError> {
        if self.t_max == 0 {
            return Err(A3cConfigError::NoSteps);
        }
        // The weights and scales: finite, positive, or 0 where 0 means "off".
        for (key, value, zero_is_off, meaning) in [
            (
                "reward_scale",
                self.reward_scale,
                false,
                "a positive number",
            ),
            (
                "max_grad_norm",
                self.max_grad_norm,
                true,
                "0 (not clipped) or a positive L2 norm",
            ),
            (
                "value_loss_coef",
                self.value_loss_coef,
                false,
                "a positive weight on the critic's loss",
            ),
            (
                "entropy_beta",
                self.entropy_beta,
                true,
                "0 (no bonus) or a positive weight",
            ),
            (
                "huber_delta",
                self.huber_delta,
                false,
                "a positive number of return units",
            ),
        ] {
            if !(value.is_finite() && (value > 0.0 || (zero_is_off && value == 0.0))) {
                return Err(A3cConfigError::OutOfRange {
                    key,
                    meaning,
                    value,
                });
            }
        }
        if !(0.0..=1.0).contains(&self.gae_lambda) {
            return Err(A3cConfigError::OutOfRange {
                key: "gae_lambda",
                meaning: "0 to 1 (1: the paper's n-step returns)",
                value: self.gae_lambda,
            });
        }
        Ok(())
    }
}

/// One step of a rollout: what the policy saw, what it did, what it got.
#[derive(Clone, Debug)]
pub struct RolloutStep {
    pub observation: PolicyInput,
    pub action: Action,
    pub reward: f32,
}

/// Up to t_max consecutive steps of one episode.
#[derive(Clone, Debug)]
pub struct Rollout {
    /// The LSTM state before the first step's observation.
    pub initial_state: LstmState,
    pub steps: Vec<RolloutStep>,
    /// The observation after the last step, to bootstrap the returns from; `None` when the last
    /// step ended the episode.
    pub bootstrap: Option<PolicyInput>,
}

/// The loss terms of one rollout or batch (sums over its steps, before clipping), and the sums
/// the learner's diagnostics are made of (means, standard deviations and the explained variance
/// over any number of updates follow from sums; see `rally_learner`'s learning window).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LossStats {
    pub policy_loss: f32,
    pub value_loss: f32,
    pub entropy: f32,
    pub total: f32,
    /// Global L2 norm of the gradients before clipping.
    pub grad_norm: f32,
    /// Whether that norm was above `max_grad_norm` (the gradient was scaled down).
    pub clipped: bool,
    pub steps: u32,
    /// Sums over the steps of the n-step returns R_t, their squares, the values V_t, the
    /// advantages A_t = R_t - V_t and their squares.
    pub return_sum: f64,
    pub return_sq_sum: f64,
    pub value_sum: f64,
    pub advantage_sum: f64,
    pub advantage_sq_sum: f64,
    /// Sums over the steps of the share of the encoder's outputs that are 0 (after its ReLU)
    /// and of the LSTM's outputs with |h| > [`SATURATED`]: the shared features' health.
    pub features_zero_sum: f64,
    pub lstm_saturated_sum: f64,
    /// Sums over the steps of the mean |x| of the encoder's outputs and of the LSTM's outputs:
    /// their scale (a layer can shrink without any unit reaching 0).
    pub features_abs_sum: f64,
    pub hidden_abs_sum: f64,
}

/// An LSTM output beyond this (in absolute value) counts as saturated: tanh's slope there is
/// under a tenth of its slope at 0.
pub const SATURATED: f64 = 0.95;

/// Named gradient tensors sorted by name (the model's parameter order), detached copies on the
/// model's device.
#[derive(Debug)]
pub struct Gradients {
    names: Vec<String>,
    tensors: Vec<Tensor>,
}

impl Clone for Gradients {
    fn clone(&self) -> Self {
        Self {
            names: self.names.clone(),
            tensors: self.tensors.iter().map(|t| t.copy()).collect(),
        }
    }
}

impl Gradients {
    /// From (name, tensor) pairs; sorts them by name and refuses duplicates.
    pub fn new(mut named: Vec<(String, Tensor)>) -> Result<Self, AgentError> {
        named.sort_by(|a, b| a.0.cmp(&b.0));
        if let Some(w) = named.windows(2).find(|w| w[0].0 == w[1].0) {
            return Err(AgentError::Mismatch(format!(
                "gradient {} given twice",
                w[0].0
            )));
        }
        let (names, tensors) = named.into_iter().unzip();
        Ok(Self { names, tensors })
    }

    /// Zeros shaped like every parameter of `model`.
    pub fn zeros_like(model: &ActorCritic) -> Self {
        let (names, tensors) = model
            .parameters()
            .iter()
            .map(|(n, p)| (n.clone(), p.detach().zeros_like()))
            .unzip();
        Self { names, tensors }
    }

    pub fn names(&self) -> &[String] {
        &self.names
    }

    pub fn tensors(&self) -> &[Tensor] {
        &self.tensors
    }

    pub fn iter(&self) -> impl Iterator<Item = (&str, &Tensor)> {
        self.names.iter().map(String::as_str).zip(&self.tensors)
    }

    pub fn get(&self, name: &str) -> Option<&Tensor> {
        self.names
            .binary_search_by(|n| n.as_str().cmp(name))
            .ok()
            .map(|i| &self.tensors[i])
    }

    pub fn len(&self) -> usize {
        self.names.len()
    }

    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    /// Number of scalar values.
    pub fn numel(&self) -> usize {
        self.tensors.iter().map(Tensor::numel).sum()
    }

    /// Global L2 norm.
    pub fn global_norm(&self) -> f64 {
        let sq: f64 = self
            .tensors
            .iter()
            .map(|t| t.norm().double_value(&[]).powi(2))
            .sum();
        sq.sqrt()
    }

    /// Scales every gradient in place by `factor`.
    pub fn scale_(&mut self, factor: f64) {
        for t in &mut self.tensors {
            let _ = t.g_mul_scalar_(factor);
        }
    }

    /// Clips to a global L2 norm of `max_norm` like PyTorch's `clip_grad_norm_`; returns the norm
    /// before clipping.
    pub fn clip_global_norm_(&mut self, max_norm: f64) -> f64 {
        let norm = self.global_norm();
        let coef = max_norm / (norm + 1e-6);
        if coef < 1.0 {
            self.scale_(coef);
        }
        norm
    }

    /// Adds `other` (same names and shapes), e.g. to sum several rollouts before one publish.
    pub fn add_(&mut self, other: &Gradients) -> Result<(), AgentError> {
        if self.names != other.names {
            return Err(AgentError::Mismatch(
                "gradients of different parameters".into(),
            ));
        }
        for (a, b) in self.tensors.iter_mut().zip(&other.tensors) {
            if a.size() != b.size() {
                return Err(AgentError::Mismatch("gradient shapes differ".into()));
            }
            let _ = a.g_add_(b);
        }
        Ok(())
    }

    /// True when every value is finite.
    pub fn all_finite(&self) -> bool {
        self.tensors
            .iter()
            .all(|t| t.isfinite().all().int64_value(&[]) != 0)
    }
}

/// Computes the A3C loss of `rollout` on `model`, backpropagates it, and returns the global-norm
/// clipped gradients (new tensors; the parameters' own `.grad` is not touched), the loss terms, and the
/// LSTM state after the last step (detached) to start the episode's next rollout with.
pub fn compute_gradients(
    model: &mut ActorCritic,
    rollout: &Rollout,
    config: &A3cConfig,
) -> Result<(Gradients, LossStats, LstmState), AgentError> {
    let (grads, stats, mut states) =
        compute_batch_gradients(model, std::slice::from_ref(rollout), config)?;
    Ok((grads, stats, states.remove(0)))
}

/// [`compute_gradients`] of several rollouts (of one worker's games) as one update: the loss is
/// the sum of the rollouts' losses, so the gradient is the sum of their gradients, clipped once.
/// The forward pass batches them (see [`ActorCritic::unroll_many`]). Returns the state after each
/// rollout, in order.
pub fn compute_batch_gradients(
    model: &mut ActorCritic,
    rollouts: &[Rollout],
    config: &A3cConfig,
) -> Result<(Gradients, LossStats, Vec<LstmState>), AgentError> {
    if rollouts.is_empty() || rollouts.iter().any(|r| r.steps.is_empty()) {
        return Err(AgentError::Input("empty rollout".into()));
    }
    let device = model.device();
    let actions: Vec<Action> = rollouts
        .iter()
        .flat_map(|r| r.steps.iter().map(|s| s.action))
        .collect();

    // Forward through the rollouts, then bootstrap each from the state it ends in.
    let outs = unroll_rollouts(model, rollouts)?;
    let bootstraps = bootstrap_values(model, rollouts, &outs)?;

    // The (lambda-)returns of each rollout, computed backwards in f64.
    let (gamma, lambda) = (config.gamma, config.gae_lambda);
    let mut returns = Vec::with_capacity(actions.len());
    for ((rollout, out), bootstrap) in rollouts.iter().zip(&outs).zip(bootstraps) {
        let values = Vec::<f32>::try_from(out.values.detach().to_device(tch::Device::Cpu))?;
        let mut rollout_returns = vec![0f32; rollout.steps.len()];
        let mut r = bootstrap;
        for t in (0..rollout.steps.len()).rev() {
            let next_value = values.get(t + 1).map_or(bootstrap, |&v| f64::from(v));
            let ahead = (1.0 - lambda) * next_value + lambda * r;
            r = rollout.steps[t].reward as f64 * config.reward_scale + gamma * ahead;
            rollout_returns[t] = r as f32;
        }
        returns.extend(rollout_returns);
    }
    let n = returns.len();
    let returns = Tensor::from_slice(&returns).to_device(device);
    let policy = concat(&outs, |o| &o.policy);
    // The shared features' health, for the diagnostics only: no gradient through these.
    let features = concat(&outs, |o| &o.features).detach();
    let hidden = concat(&outs, |o| &o.hidden).detach();
    let values = if config.critic_trains_features {
        concat(&outs, |o| &o.values)
    } else {
        model.values(&hidden)
    };

    let (log_probs, entropies) = model.log_prob_entropy(&policy, &actions);
    let advantages = (&returns - &values).detach();
    let weights = if config.normalize_advantages && n > 1 {
        (&advantages - advantages.mean(Kind::Float)) / (advantages.std(true) + 1e-8)
    } else {
        advantages.shallow_clone()
    };
    let policy_loss = -(log_probs * weights).sum(Kind::Float);
    let entropy = entropies.sum(Kind::Float);
    let error = &returns - &values;
    let value_loss = match config.value_loss {
        ValueLoss::Squared => (error.square() * 0.5).sum(Kind::Float),
        ValueLoss::Huber => {
            // The squared part up to delta, linear beyond: gradient delta * sign(e) there.
            let abs = error.abs();
            let inner = abs.clamp_max(config.huber_delta);
            (inner.square() * 0.5 + (abs - &inner) * config.huber_delta).sum(Kind::Float)
        }
    };
    let total =
        &policy_loss - &entropy * config.entropy_beta + &value_loss * config.value_loss_coef;

    let total_value = total.double_value(&[]);
    if !total_value.is_finite() {
        return Err(AgentError::NonFinite {
            what: "loss",
            value: total_value,
        });
    }
    // autograd.grad: fresh gradient tensors, nothing accumulated into the parameters' .grad.
    let params: Vec<&Tensor> = model.parameters().iter().map(|(_, p)| p).collect();
    let raw = Tensor::f_run_backward(&[&total], &params, false, false)?;
    let mut grads = Gradients {
        names: model.parameters().iter().map(|(n, _)| n.clone()).collect(),
        tensors: raw
            .into_iter()
            .zip(&params)
            .map(|(g, p)| {
                if g.defined() {
                    g
                } else {
                    p.detach().zeros_like()
                }
            })
            .collect(),
    };
    let clips = config.max_grad_norm > 0.0;
    let grad_norm = if clips {
        grads.clip_global_norm_(config.max_grad_norm)
    } else {
        grads.global_norm()
    };
    if !grad_norm.is_finite() {
        return Err(AgentError::NonFinite {
            what: "gradient norm",
            value: grad_norm,
        });
    }
    let sum = |t: &Tensor| t.sum(Kind::Double).double_value(&[]);
    let hidden_abs = hidden.abs();
    let stats = LossStats {
        policy_loss: policy_loss.double_value(&[]) as f32,
        value_loss: value_loss.double_value(&[]) as f32,
        entropy: entropy.double_value(&[]) as f32,
        total: total_value as f32,
        grad_norm: grad_norm as f32,
        // The same test as `clip_global_norm_`'s.
        clipped: clips && config.max_grad_norm / (grad_norm + 1e-6) < 1.0,
        steps: n as u32,
        return_sum: sum(&returns),
        return_sq_sum: sum(&returns.square()),
        value_sum: sum(&values.detach()),
        advantage_sum: sum(&advantages),
        advantage_sq_sum: sum(&advantages.square()),
        features_zero_sum: sum(&row_shares(&features.eq(0.0))),
        lstm_saturated_sum: sum(&row_shares(&hidden_abs.gt(SATURATED))),
        features_abs_sum: sum(&features.abs().mean_dim(1, false, Kind::Double)),
        hidden_abs_sum: sum(&hidden_abs.mean_dim(1, false, Kind::Double)),
    };
    let states = outs.iter().map(|o| o.state.detached()).collect();
    Ok((grads, stats, states))
}

/// Per row (step) of the boolean `[N, units]` `mask`, the share of its units that are set.
fn row_shares(mask: &Tensor) -> Tensor {
    mask.to_kind(Kind::Double).mean_dim(1, false, Kind::Double)
}

/// V(s_T) of each rollout's bootstrap observation from the state the rollout ends in (no
/// gradient), in one batch; 0 for a rollout that ended its episode.
/// The network over each rollout from its initial state, all in one batched unroll
/// ([`ActorCritic::unroll_many`]): one [`Unrolled`] per rollout, in order.
pub(crate) fn unroll_rollouts(
    model: &ActorCritic,
    rollouts: &[Rollout],
) -> Result<Vec<Unrolled>, AgentError> {
    let sequences: Vec<Vec<&PolicyInput>> = rollouts
        .iter()
        .map(|r| r.steps.iter().map(|s| &s.observation).collect())
        .collect();
    let sequence_refs: Vec<&[&PolicyInput]> = sequences.iter().map(Vec::as_slice).collect();
    let initial: Vec<&LstmState> = rollouts.iter().map(|r| &r.initial_state).collect();
    model.unroll_many(&sequence_refs, &initial)
}

/// One output of every rollout's unroll, concatenated along the steps.
pub(crate) fn concat(outs: &[Unrolled], output: fn(&Unrolled) -> &Tensor) -> Tensor {
    Tensor::cat(&outs.iter().map(output).collect::<Vec<_>>(), 0)
}

fn bootstrap_values(
    model: &ActorCritic,
    rollouts: &[Rollout],
    outs: &[Unrolled],
) -> Result<Vec<f64>, AgentError> {
    let open: Vec<usize> = (0..rollouts.len())
        .filter(|&i| rollouts[i].bootstrap.is_some())
        .collect();
    let mut values = vec![0.0; rollouts.len()];
    if open.is_empty() {
        return Ok(values);
    }
    let obs: Vec<&PolicyInput> = open
        .iter()
        .filter_map(|&i| rollouts[i].bootstrap.as_ref())
        .collect();
    let states: Vec<&LstmState> = open.iter().map(|&i| &outs[i].state).collect();
    let stepped = tch::no_grad(|| model.step_batch(&obs, &LstmState::cat(&states)))?;
    let bootstrapped = Vec::<f32>::try_from(stepped.values.to_device(tch::Device::Cpu))?;
    for (&i, v) in open.iter().zip(bootstrapped) {
        values[i] = f64::from(v);
    }
    Ok(values)
}

//! The actor-critic network: its parameters and the forward pass from images, speeds and
//! previous actions to the policy outputs and values.

use std::collections::BTreeMap;
use std::fmt;

use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use super::architecture::{ConvLayer, EncoderKind, HeadKind, FC_SIZE, POLICY_INIT_SCALE};
use super::config::ModelConfig;
use super::impala::ImpalaConvs;
use super::lstm::{Lstm, LstmState};
use super::policy_input::PolicyInput;
use crate::actions::{Action, NUM_CLASSES};
use crate::error::AgentError;
use crate::reward::SPEED_SCALE_MPS;

/// The policy and value of a run of steps (see [`ActorCritic::unroll`]).
pub struct Unrolled {
    /// `[T, policy_outputs]`: logits, or (steering mean, gas mean, brake logit, hand brake logit).
    pub policy: Tensor,
    /// `[T]`.
    pub values: Tensor,
    /// The state after the last step.
    pub state: LstmState,
    /// `[T, FC_SIZE]`: the encoder's outputs (after its ReLU), the features both heads share.
    pub features: Tensor,
    /// `[T, lstm_size]`: the LSTM's outputs h, what the heads read.
    pub hidden: Tensor,
}

/// The actor-critic network, owning its parameters. One per thread.
pub struct ActorCritic {
    pub(super) config: ModelConfig,
    pub(super) device: Device,
    vs: nn::VarStore,
    /// The paper's or Mnih's convolutions (empty for the IMPALA encoder).
    pub(crate) convs: Vec<(nn::Conv2D, ConvLayer)>,
    /// The IMPALA encoder's residual stacks (only for that encoder).
    pub(crate) impala: Option<ImpalaConvs>,
    pub(crate) fc: nn::Linear,
    lstm: Lstm,
    policy: nn::Linear,
    /// `[2]`, continuous head only: log standard deviations of steering and gas (pre-squash).
    pub(super) log_std: Option<Tensor>,
    value: nn::Linear,
    /// Every parameter, sorted by name (shallow copies sharing the VarStore's storage).
    params: Vec<(String, Tensor)>,
}

impl fmt::Debug for ActorCritic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ActorCritic")
            .field("config", &self.config)
            .field("device", &self.device)
            .field("parameters", &self.num_parameters())
            .finish()
    }
}

impl ActorCritic {
    /// Builds a freshly initialised network (PyTorch's default initialisation, from libtorch's
    /// global generator: `tch::manual_seed` makes it repeatable). Panics on an invalid config;
    /// see [`ActorCritic::try_new`].
    pub fn new(config: &ModelConfig, device: Device) -> Self {
        Self::try_new(config, device).expect("invalid model config")
    }

    pub fn try_new(config: &ModelConfig, device: Device) -> Result<Self, AgentError> {
        config.validate()?;
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let mut convs = Vec::new();
        let mut in_channels = 3;
        for (i, l) in config.encoder.conv_layers().iter().enumerate() {
            let cfg = nn::ConvConfig {
                stride: l.stride,
                ..Default::default()
            };
            let conv = nn::conv2d(
                &root / format!("conv{}", i + 1),
                in_channels,
                l.out_channels,
                l.kernel,
                cfg,
            );
            convs.push((conv, *l));
            in_channels = l.out_channels;
        }
        let impala =
            (config.encoder == EncoderKind::Impala).then(|| ImpalaConvs::new(&root, in_channels));
        let (c, h, w) = config.conv_output()?;
        let fc = nn::linear(&root / "fc", c * h * w, FC_SIZE, Default::default());
        let hidden = config.lstm_size;
        let input = config.lstm_input();
        // PyTorch's LSTMCell initialisation: U(-1/sqrt(hidden), 1/sqrt(hidden)) for everything.
        let k = 1.0 / (hidden as f64).sqrt();
        let init = nn::Init::Uniform { lo: -k, up: k };
        let lp = &root / "lstm";
        let lstm = Lstm {
            weight_ih: lp.var("weight_ih", &[4 * hidden, input], init),
            weight_hh: lp.var("weight_hh", &[4 * hidden, hidden], init),
            bias_ih: lp.var("bias_ih", &[4 * hidden], init),
            bias_hh: lp.var("bias_hh", &[4 * hidden], init),
        };
        let policy = nn::linear(
            &root / "policy",
            hidden,
            config.head.policy_outputs(),
            Default::default(),
        );
        tch::no_grad(|| {
            let _ = policy.ws.shallow_clone().g_mul_scalar_(POLICY_INIT_SCALE);
        });
        let log_std = match config.head {
            HeadKind::Discrete => None,
            HeadKind::Continuous => Some((&root / "policy").zeros("log_std", &[2])),
        };
        let value = nn::linear(&root / "value", hidden, 1, Default::default());
        let mut params: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
        params.sort_by(|a, b| a.0.cmp(&b.0));
        Ok(Self {
            config: config.clone(),
            device,
            vs,
            convs,
            impala,
            fc,
            lstm,
            policy,
            log_std,
            value,
            params,
        })
    }

    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The id that goes into bus messages, e.g. `"paper/discrete"`.
    pub fn id(&self) -> String {
        self.config.id()
    }

    pub fn device(&self) -> Device {
        self.device
    }

    /// Every parameter with its name, sorted by name. The tensors share the model's storage:
    /// changing them in place (under `tch::no_grad`) changes the model; copy to snapshot.
    pub fn parameters(&self) -> &[(String, Tensor)] {
        &self.params
    }

    /// The parameter called `name`.
    pub fn parameter(&self, name: &str) -> Option<&Tensor> {
        self.params
            .binary_search_by(|(n, _)| n.as_str().cmp(name))
            .ok()
            .map(|i| &self.params[i].1)
    }

    /// Number of scalar parameters.
    pub fn num_parameters(&self) -> usize {
        self.params.iter().map(|(_, t)| t.numel()).sum()
    }

    pub fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }

    /// The state at the start of an episode: zeros.
    pub fn initial_state(&self) -> LstmState {
        LstmState::zeros(self.config.lstm_size, self.device)
    }

    /// Clears every parameter's gradient.
    pub fn zero_grad(&mut self) {
        for (_, p) in &mut self.params {
            p.zero_grad();
        }
    }

    /// Copies every parameter of `other` (same config) into this model.
    pub fn copy_from(&mut self, other: &ActorCritic) -> Result<(), AgentError> {
        if other.config != self.config {
            return Err(AgentError::Mismatch(format!(
                "cannot copy {} into {}",
                other.id(),
                self.id()
            )));
        }
        tch::no_grad(|| {
            for ((_, dst), (_, src)) in self.params.iter_mut().zip(&other.params) {
                dst.copy_(src);
            }
        });
        Ok(())
    }

    /// `[N, 3, H, W]` floats, `x / 255 - 0.5`, from N RGB8 HWC images.
    pub fn images_tensor(&self, images: &[&[u8]]) -> Result<Tensor, AgentError> {
        let n = self.config.image_bytes();
        let mut all = Vec::with_capacity(n * images.len());
        for (i, im) in images.iter().enumerate() {
            if im.len() != n {
                return Err(AgentError::Input(format!(
                    "image {i} has {} bytes, expected {n} ({}x{} RGB8)",
                    im.len(),
                    self.config.image_width,
                    self.config.image_height
                )));
            }
            all.extend_from_slice(im);
        }
        let (h, w) = (self.config.image_height, self.config.image_width);
        let t = Tensor::from_data_size(&all, &[images.len() as i64, h, w, 3], Kind::Uint8);
        Ok(t.to_device(self.device)
            .permute([0, 3, 1, 2])
            .to_kind(Kind::Float)
            .g_div_scalar(255.0)
            .g_sub_scalar(0.5)
            .contiguous())
    }

    /// The previous-action input for this model's head.
    pub fn action_input(&self, action: Option<&Action>, out: &mut Vec<f32>) {
        match self.config.head {
            HeadKind::Discrete => {
                let start = out.len();
                out.resize(start + NUM_CLASSES, 0.0);
                if let Some(a) = action {
                    let k = a.class() as usize;
                    if k < NUM_CLASSES {
                        out[start + k] = 1.0;
                    }
                }
            }
            HeadKind::Continuous => {
                let c = action.map(|a| a.controls()).unwrap_or_default();
                out.extend_from_slice(&[c.steering, c.gas, c.brake, c.hand_brake]);
            }
        }
    }

    /// `[N, 1 + action_inputs]`: scaled speed and previous action of each observation.
    pub fn extras_tensor(&self, obs: &[&PolicyInput]) -> Tensor {
        let width = 1 + self.config.head.action_inputs();
        let mut v = Vec::with_capacity(obs.len() * width as usize);
        for o in obs {
            let speed = if o.speed_mps.is_finite() {
                o.speed_mps
            } else {
                0.0
            };
            v.push(speed / SPEED_SCALE_MPS);
            self.action_input(o.prev_action.as_ref(), &mut v);
        }
        Tensor::from_slice(&v)
            .reshape([obs.len() as i64, width])
            .to_device(self.device)
    }

    /// The convolutions and the fully connected layer: `[N, 3, H, W]` -> `[N, FC_SIZE]`.
    pub fn encode(&self, images: &Tensor) -> Tensor {
        let mut x = match &self.impala {
            Some(impala) => impala.forward(images),
            None => images.shallow_clone(),
        };
        for (conv, l) in &self.convs {
            x = conv.forward(&x).relu();
            if l.pool > 1 {
                x = x.max_pool2d([l.pool, l.pool], [l.pool, l.pool], [0, 0], [1, 1], false);
            }
        }
        self.fc.forward(&x.flatten(1, -1)).relu()
    }

    /// One LSTM step (PyTorch's LSTMCell, gates in the order i, f, g, o).
    pub fn lstm_step(&self, input: &Tensor, state: &LstmState) -> LstmState {
        self.lstm.step(input, state)
    }

    /// Policy outputs `[N, P]` and values `[N]` from LSTM outputs `[N, lstm_size]`.
    pub fn heads(&self, h: &Tensor) -> (Tensor, Tensor) {
        (self.policy.forward(h), self.values(h))
    }

    /// Values `[N]` from LSTM outputs `[N, lstm_size]` (the value head alone).
    pub fn values(&self, h: &Tensor) -> Tensor {
        self.value.forward(h).squeeze_dim(1)
    }

    /// Runs the network over consecutive steps of one episode from `state` (with gradients
    /// unless called under `tch::no_grad`): the convolutions in one batch, then the LSTM step
    /// by step.
    pub fn unroll(&self, obs: &[&PolicyInput], state: &LstmState) -> Result<Unrolled, AgentError> {
        let mut one = self.unroll_many(&[obs], &[state])?;
        Ok(one.remove(0))
    }

    /// [`unroll`](Self::unroll) for several episodes at once, `sequences[i]` from `states[i]`:
    /// every image of every sequence through the convolutions in one batch, then the LSTM over
    /// the sequences of equal length together. One [`Unrolled`] per sequence, in order.
    pub fn unroll_many(
        &self,
        sequences: &[&[&PolicyInput]],
        states: &[&LstmState],
    ) -> Result<Vec<Unrolled>, AgentError> {
        if sequences.len() != states.len() {
            return Err(AgentError::Input(format!(
                "{} sequences but {} LSTM states",
                sequences.len(),
                states.len()
            )));
        }
        if sequences.is_empty() || sequences.iter().any(|s| s.is_empty()) {
            return Err(AgentError::Input("no observations to unroll".into()));
        }
        let all: Vec<&PolicyInput> = sequences.iter().flat_map(|s| s.iter().copied()).collect();
        let inputs = self.lstm_inputs(&all)?;
        let mut starts = Vec::with_capacity(sequences.len());
        let mut start = 0i64;
        for s in sequences {
            starts.push(start);
            start += s.len() as i64;
        }
        // Sequences of one length go through the LSTM as one batch of games.
        let mut by_length: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
        for (i, s) in sequences.iter().enumerate() {
            by_length.entry(s.len()).or_default().push(i);
        }
        let mut unrolled: Vec<Option<Unrolled>> = sequences.iter().map(|_| None).collect();
        for (len, members) in by_length {
            let steps: Vec<Tensor> = members
                .iter()
                .map(|&i| inputs.narrow(0, starts[i], len as i64))
                .collect();
            let x = Tensor::stack(&steps, 1); // [T, G, input]
            let group: Vec<&LstmState> = members.iter().map(|&i| states[i]).collect();
            let state = LstmState::cat(&group).to(self.device);
            let (hs, next) = if len == 1 {
                let next = self.lstm_step(&x.squeeze_dim(0), &state);
                (next.h.unsqueeze(0), next)
            } else {
                self.lstm.sequence(&x, &state)
            };
            for (g, &i) in members.iter().enumerate() {
                let hidden = hs.select(1, g as i64);
                let (policy, values) = self.heads(&hidden);
                let pick = |t: &Tensor| t.narrow(0, g as i64, 1);
                unrolled[i] = Some(Unrolled {
                    policy,
                    values,
                    state: LstmState {
                        h: pick(&next.h),
                        c: pick(&next.c),
                    },
                    features: inputs
                        .narrow(0, starts[i], len as i64)
                        .narrow(1, 0, FC_SIZE),
                    hidden,
                });
            }
        }
        Ok(unrolled.into_iter().flatten().collect())
    }

    /// One step of N games at once, game i's observation `obs[i]` from row i of `state`
    /// (`[N, lstm_size]`): policy `[N, P]`, values `[N]` and the next state `[N, lstm_size]`.
    pub fn step_batch(
        &self,
        obs: &[&PolicyInput],
        state: &LstmState,
    ) -> Result<Unrolled, AgentError> {
        if obs.is_empty() {
            return Err(AgentError::Input("no observations to step".into()));
        }
        if state.batch_size() != obs.len() {
            return Err(AgentError::Input(format!(
                "{} observations but an LSTM state of {} games",
                obs.len(),
                state.batch_size()
            )));
        }
        let inputs = self.lstm_inputs(obs)?;
        let next = self.lstm_step(&inputs, &state.to(self.device));
        let (policy, values) = self.heads(&next.h);
        Ok(Unrolled {
            policy,
            values,
            features: inputs.narrow(1, 0, FC_SIZE),
            hidden: next.h.shallow_clone(),
            state: next,
        })
    }

    /// The LSTM's inputs `[N, FC_SIZE + 1 + action_inputs]`: encoded images, speeds, previous
    /// actions.
    fn lstm_inputs(&self, obs: &[&PolicyInput]) -> Result<Tensor, AgentError> {
        let images: Vec<&[u8]> = obs.iter().map(|o| o.image.as_slice()).collect();
        let features = self.encode(&self.images_tensor(&images)?);
        Ok(Tensor::cat(&[features, self.extras_tensor(obs)], 1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::EncoderKind;

    #[test]
    fn sizes() {
        let mnih = ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete);
        let m = ActorCritic::new(&mnih, Device::Cpu);
        // conv 3088 + 8224, fc 663808, lstm 4*256*(289+256) + 2048, policy 8224, value 257.
        assert_eq!(
            m.num_parameters(),
            3088 + 8224 + 663808 + 560128 + 8224 + 257
        );
        let names: Vec<&str> = m.parameters().iter().map(|(n, _)| n.as_str()).collect();
        let mut sorted = names.clone();
        sorted.sort();
        assert_eq!(names, sorted);
        assert!(names.contains(&"lstm.weight_ih"));
        let tiny = ModelConfig {
            image_width: 20,
            image_height: 20,
            ..Default::default()
        };
        assert!(ActorCritic::try_new(&tiny, Device::Cpu).is_err());
    }

    #[test]
    fn impala_sizes() {
        let cfg = ModelConfig::new(EncoderKind::Impala, HeadKind::Discrete);
        let m = ActorCritic::new(&cfg, Device::Cpu);
        // Convolutions: stack 1 448 + 4 * 2320, stack 2 4640 + 4 * 9248, stack 3 5 * 9248;
        // fc 3872 * 256 + 256; lstm, policy and value as Mnih's.
        let convs = 448 + 4 * 2320 + 4640 + 4 * 9248 + 5 * 9248;
        assert_eq!(m.num_parameters(), convs + 991_488 + 560_128 + 8224 + 257);
        let x = Tensor::zeros([3, 3, 84, 84], (Kind::Float, Device::Cpu));
        assert_eq!(m.encode(&x).size(), [3, FC_SIZE]);
    }
}

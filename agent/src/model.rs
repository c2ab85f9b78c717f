//! The actor-critic network: a state encoder (the paper's or Mnih et al.'s convolutions, a fully
//! connected layer, an LSTM whose input also carries the speed and the previous action), a policy
//! head (softmax over the 32 classes, or continuous controls) and a value head.
//!
//! All layer sizes are in this file's constants ([`PAPER_CONVS`], [`MNIH_CONVS`], [`FC_SIZE`]);
//! `docs/agent.md` gives the reasoning. Parameter names (`conv1.weight`, `lstm.weight_ih`, ...)
//! are those of the equivalent PyTorch modules (`nn.Conv2d`, `nn.Linear`, `nn.LSTMCell`), so a
//! checkpoint loads into PyTorch by name.
//!
//! Inputs:
//! - image: RGB8, row-major height x width x 3 (HWC), top row first; fed as `x / 255 - 0.5`;
//! - speed: m/s divided by [`SPEED_SCALE_MPS`](crate::reward::SPEED_SCALE_MPS) (100 km/h);
//! - previous action: one-hot over the 32 classes (discrete head) or the four control values
//!   (continuous head); all zeros at the start of an episode (`prev_action: None`).

use std::fmt;
use std::str::FromStr;

use rand::Rng;
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use crate::actions::{Action, Controls, NUM_CLASSES};
use crate::error::AgentError;
use crate::reward::SPEED_SCALE_MPS;

/// One convolution of an encoder, followed by a ReLU and, when `pool > 1`, a `pool x pool` max
/// pooling of stride `pool`. No padding.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvLayer {
    pub out_channels: i64,
    pub kernel: i64,
    pub stride: i64,
    pub pool: i64,
}

/// The paper's encoder (Jaritz et al. 2018, after Kempka et al.'s ViZDoom network): dense filtering
/// (stride 1), each convolution followed by 2x2 max pooling. On 84x84: 78 -> 39, 35 -> 17,
/// 14 -> 7, so 64 x 7 x 7 = 3136 features into the fully connected layer.
pub const PAPER_CONVS: [ConvLayer; 3] = [
    ConvLayer {
        out_channels: 32,
        kernel: 7,
        stride: 1,
        pool: 2,
    },
    ConvLayer {
        out_channels: 32,
        kernel: 5,
        stride: 1,
        pool: 2,
    },
    ConvLayer {
        out_channels: 64,
        kernel: 4,
        stride: 1,
        pool: 2,
    },
];

/// Mnih et al. 2016's encoder: 16@8x8 stride 4, 32@4x4 stride 2, no pooling. On 84x84: 20, 9,
/// so 32 x 9 x 9 = 2592 features.
pub const MNIH_CONVS: [ConvLayer; 2] = [
    ConvLayer {
        out_channels: 16,
        kernel: 8,
        stride: 4,
        pool: 1,
    },
    ConvLayer {
        out_channels: 32,
        kernel: 4,
        stride: 2,
        pool: 1,
    },
];

/// Width of the fully connected layer after the convolutions (both encoders).
pub const FC_SIZE: i64 = 256;

/// Scale of the policy head's initial weights (PyTorch's default initialisation times this), so
/// that the initial policy is close to uniform.
pub const POLICY_INIT_SCALE: f64 = 0.01;

/// Bounds of the continuous head's log standard deviations (in the pre-squash space).
pub const LOG_STD_MIN: f64 = -5.0;
pub const LOG_STD_MAX: f64 = 1.0;

/// Bound of the pre-squash value recovered from stored steering and gas (atanh and logit of
/// values saturated to exactly -1, 0 or 1 in f32).
pub const PRE_SQUASH_BOUND: f32 = 7.0;

/// Which state encoder.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum EncoderKind {
    /// The paper's: three dense (stride 1) convolutions with max pooling ([`PAPER_CONVS`]).
    #[default]
    Paper,
    /// Mnih et al. 2016's ([`MNIH_CONVS`]).
    Mnih,
}

impl EncoderKind {
    pub fn name(self) -> &'static str {
        match self {
            EncoderKind::Paper => "paper",
            EncoderKind::Mnih => "mnih",
        }
    }

    pub fn conv_layers(self) -> &'static [ConvLayer] {
        match self {
            EncoderKind::Paper => &PAPER_CONVS,
            EncoderKind::Mnih => &MNIH_CONVS,
        }
    }
}

/// Which policy head.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum HeadKind {
    /// Softmax over the 32 control classes.
    #[default]
    Discrete,
    /// Steering and gas from squashed Gaussians (tanh and sigmoid of a normal sample with a
    /// learned, state-independent standard deviation), brake and hand brake from Bernoullis.
    Continuous,
}

impl HeadKind {
    pub fn name(self) -> &'static str {
        match self {
            HeadKind::Discrete => "discrete",
            HeadKind::Continuous => "continuous",
        }
    }

    /// Outputs of the policy layer: 32 logits, or (steering mean, gas mean, brake logit,
    /// hand brake logit).
    pub fn policy_outputs(self) -> i64 {
        match self {
            HeadKind::Discrete => NUM_CLASSES as i64,
            HeadKind::Continuous => 4,
        }
    }

    /// Width of the previous-action input of the LSTM.
    pub fn action_inputs(self) -> i64 {
        match self {
            HeadKind::Discrete => NUM_CLASSES as i64,
            HeadKind::Continuous => 4,
        }
    }
}

macro_rules! name_parse_display {
    ($ty:ty, $what:literal, $expected:literal, [$($v:expr),*]) => {
        impl fmt::Display for $ty {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.name())
            }
        }
        impl FromStr for $ty {
            type Err = AgentError;
            fn from_str(s: &str) -> Result<Self, Self::Err> {
                [$($v),*].into_iter().find(|k: &$ty| k.name() == s).ok_or_else(|| {
                    AgentError::UnknownName { what: $what, value: s.to_string(), expected: $expected }
                })
            }
        }
    };
}
name_parse_display!(
    EncoderKind,
    "encoder",
    "paper, mnih",
    [EncoderKind::Paper, EncoderKind::Mnih]
);
name_parse_display!(
    HeadKind,
    "head",
    "discrete, continuous",
    [HeadKind::Discrete, HeadKind::Continuous]
);

/// What network to build. The id ([`ModelConfig::id`]) goes into every bus message.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct ModelConfig {
    pub encoder: EncoderKind,
    pub head: HeadKind,
    pub image_width: i64,
    pub image_height: i64,
    pub lstm_size: i64,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            encoder: EncoderKind::Paper,
            head: HeadKind::Discrete,
            image_width: 84,
            image_height: 84,
            lstm_size: 256,
        }
    }
}

impl ModelConfig {
    pub fn new(encoder: EncoderKind, head: HeadKind) -> Self {
        Self {
            encoder,
            head,
            ..Self::default()
        }
    }

    /// `"<encoder>/<head>"`, plus `"/<w>x<h>/lstm<n>"` when the image size or LSTM size are not
    /// the defaults: two networks with the same id have the same parameters.
    pub fn id(&self) -> String {
        let mut id = format!("{}/{}", self.encoder, self.head);
        let d = Self::default();
        if (self.image_width, self.image_height, self.lstm_size)
            != (d.image_width, d.image_height, d.lstm_size)
        {
            id.push_str(&format!(
                "/{}x{}/lstm{}",
                self.image_width, self.image_height, self.lstm_size
            ));
        }
        id
    }

    /// Bytes of one RGB8 image.
    pub fn image_bytes(&self) -> usize {
        (self.image_width * self.image_height * 3) as usize
    }

    /// (channels, height, width) after the convolutions, or an error when the image is too small.
    pub fn conv_output(&self) -> Result<(i64, i64, i64), AgentError> {
        let (mut c, mut h, mut w) = (3, self.image_height, self.image_width);
        for (i, l) in self.encoder.conv_layers().iter().enumerate() {
            h = (h - l.kernel) / l.stride + 1;
            w = (w - l.kernel) / l.stride + 1;
            if l.pool > 1 {
                h /= l.pool;
                w /= l.pool;
            }
            c = l.out_channels;
            if h < 1 || w < 1 {
                return Err(AgentError::Input(format!(
                    "image {}x{} too small for the {} encoder (nothing left after conv{})",
                    self.image_width,
                    self.image_height,
                    self.encoder,
                    i + 1
                )));
            }
        }
        Ok((c, h, w))
    }

    /// Width of the LSTM input: FC features, speed, previous action.
    pub fn lstm_input(&self) -> i64 {
        FC_SIZE + 1 + self.head.action_inputs()
    }

    pub fn validate(&self) -> Result<(), AgentError> {
        if self.lstm_size < 1 {
            return Err(AgentError::Input(format!(
                "lstm_size {} < 1",
                self.lstm_size
            )));
        }
        self.conv_output().map(|_| ())
    }
}

/// What the policy sees at one step.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    /// RGB8, height x width x 3, top row first.
    pub image: Vec<u8>,
    /// The car's speed, m/s.
    pub speed_mps: f32,
    /// The action taken at the previous step; `None` at the start of an episode.
    pub prev_action: Option<Action>,
}

/// The LSTM's hidden and cell state, each `[1, lstm_size]`, carried across the rollouts of one
/// episode (reset to [`ActorCritic::initial_state`] when an episode starts). Never part of a
/// graph: [`compute_gradients`](crate::a3c::compute_gradients) returns a detached copy.
#[derive(Debug)]
pub struct LstmState {
    pub h: Tensor,
    pub c: Tensor,
}

impl Clone for LstmState {
    fn clone(&self) -> Self {
        Self {
            h: self.h.detach().copy(),
            c: self.c.detach().copy(),
        }
    }
}

impl LstmState {
    pub fn zeros(lstm_size: i64, device: Device) -> Self {
        let z = || Tensor::zeros([1, lstm_size], (Kind::Float, device));
        Self { h: z(), c: z() }
    }

    /// A copy detached from any graph.
    pub fn detached(&self) -> Self {
        self.clone()
    }

    /// (h, c) as plain vectors (to move the state between threads or save it).
    pub fn to_vecs(&self) -> (Vec<f32>, Vec<f32>) {
        let v = |t: &Tensor| Vec::<f32>::try_from(t.detach().to_device(Device::Cpu).flatten(0, -1));
        (
            v(&self.h).unwrap_or_default(),
            v(&self.c).unwrap_or_default(),
        )
    }

    pub fn from_vecs(h: &[f32], c: &[f32], device: Device) -> Result<Self, AgentError> {
        if h.len() != c.len() || h.is_empty() {
            return Err(AgentError::Input(format!(
                "LSTM state of {} and {} values",
                h.len(),
                c.len()
            )));
        }
        let t = |v: &[f32]| {
            Tensor::from_slice(v)
                .reshape([1, v.len() as i64])
                .to_device(device)
        };
        Ok(Self { h: t(h), c: t(c) })
    }

    fn to(&self, device: Device) -> Self {
        Self {
            h: self.h.to_device(device),
            c: self.c.to_device(device),
        }
    }
}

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

struct Lstm {
    weight_ih: Tensor,
    weight_hh: Tensor,
    bias_ih: Tensor,
    bias_hh: Tensor,
}

/// The policy and value of a run of steps (see [`ActorCritic::unroll`]).
pub struct Unrolled {
    /// `[T, policy_outputs]`: logits, or (steering mean, gas mean, brake logit, hand brake logit).
    pub policy: Tensor,
    /// `[T]`.
    pub values: Tensor,
    /// The state after the last step.
    pub state: LstmState,
}

/// The actor-critic network, owning its parameters. One per thread.
pub struct ActorCritic {
    config: ModelConfig,
    device: Device,
    vs: nn::VarStore,
    pub(crate) convs: Vec<(nn::Conv2D, ConvLayer)>,
    pub(crate) fc: nn::Linear,
    lstm: Lstm,
    policy: nn::Linear,
    /// `[2]`, continuous head only: log standard deviations of steering and gas (pre-squash).
    log_std: Option<Tensor>,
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
    pub fn extras_tensor(&self, obs: &[&Observation]) -> Tensor {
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
        let mut x = images.shallow_clone();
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
        let (h, c) = input.lstm_cell(
            &[&state.h, &state.c],
            &self.lstm.weight_ih,
            &self.lstm.weight_hh,
            Some(&self.lstm.bias_ih),
            Some(&self.lstm.bias_hh),
        );
        LstmState { h, c }
    }

    /// Policy outputs `[N, P]` and values `[N]` from LSTM outputs `[N, lstm_size]`.
    pub fn heads(&self, h: &Tensor) -> (Tensor, Tensor) {
        (self.policy.forward(h), self.value.forward(h).squeeze_dim(1))
    }

    /// Runs the network over consecutive steps of one episode from `state` (with gradients
    /// unless called under `tch::no_grad`): the convolutions in one batch, then the LSTM step
    /// by step.
    pub fn unroll(&self, obs: &[&Observation], state: &LstmState) -> Result<Unrolled, AgentError> {
        if obs.is_empty() {
            return Err(AgentError::Input("no observations to unroll".into()));
        }
        let images: Vec<&[u8]> = obs.iter().map(|o| o.image.as_slice()).collect();
        let features = self.encode(&self.images_tensor(&images)?);
        let inputs = Tensor::cat(&[features, self.extras_tensor(obs)], 1);
        let state = state.to(self.device);
        let (hs, state) = if obs.len() == 1 {
            let next = self.lstm_step(&inputs, &state);
            (next.h.shallow_clone(), next)
        } else {
            // The whole sequence in one call: on the CPU libtorch computes the input projection
            // of all steps in one matrix product, then steps the recurrence.
            let params = [
                &self.lstm.weight_ih,
                &self.lstm.weight_hh,
                &self.lstm.bias_ih,
                &self.lstm.bias_hh,
            ];
            let (out, h, c) = inputs.unsqueeze(1).lstm(
                &[&state.h.unsqueeze(0), &state.c.unsqueeze(0)],
                &params,
                true,
                1,
                0.0,
                false,
                false,
                false,
            );
            (
                out.squeeze_dim(1),
                LstmState {
                    h: h.squeeze_dim(0),
                    c: c.squeeze_dim(0),
                },
            )
        };
        let (policy, values) = self.heads(&hs);
        Ok(Unrolled {
            policy,
            values,
            state,
        })
    }

    /// The continuous head's log standard deviations, clamped, `[2]`.
    fn log_std(&self) -> Tensor {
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

    /// Picks an action for one step of a game, under `no_grad`: returns the action, the value of
    /// the observation and the LSTM state to pass with the next observation.
    pub fn act<R: Rng + ?Sized>(
        &self,
        obs: &Observation,
        state: &LstmState,
        sampling: Sampling,
        rng: &mut R,
    ) -> Result<(Action, f32, LstmState), AgentError> {
        let (out, value, next) = tch::no_grad(|| -> Result<_, AgentError> {
            let u = self.unroll(&[obs], state)?;
            let out = Vec::<f32>::try_from(u.policy.to_device(Device::Cpu).flatten(0, -1))?;
            Ok((out, u.values.double_value(&[0]) as f32, u.state))
        })?;
        let action = match self.config.head {
            HeadKind::Discrete => Action::Class(pick_class(&out, sampling, rng)),
            HeadKind::Continuous => {
                let log_std: Vec<f32> =
                    Vec::<f32>::try_from(self.log_std().to_device(Device::Cpu))?;
                Action::Continuous(pick_continuous(&out, &log_std, sampling, rng))
            }
        };
        Ok((action, value, next))
    }

    /// Action probabilities (discrete head; the brake and hand brake probabilities after the two
    /// means for the continuous one) and the value of one observation, under `no_grad`, without
    /// choosing: for monitoring and evaluation.
    pub fn policy_and_value(
        &self,
        obs: &Observation,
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
    use rand::SeedableRng;

    #[test]
    fn names_and_ids() {
        assert_eq!("paper".parse::<EncoderKind>().unwrap(), EncoderKind::Paper);
        assert_eq!("mnih".parse::<EncoderKind>().unwrap(), EncoderKind::Mnih);
        assert_eq!(
            "continuous".parse::<HeadKind>().unwrap(),
            HeadKind::Continuous
        );
        assert!("lstm".parse::<EncoderKind>().is_err());
        assert_eq!(ModelConfig::default().id(), "paper/discrete");
        assert_eq!(
            ModelConfig::new(EncoderKind::Mnih, HeadKind::Continuous).id(),
            "mnih/continuous"
        );
        let small = ModelConfig {
            image_width: 64,
            lstm_size: 32,
            ..Default::default()
        };
        assert_eq!(small.id(), "paper/discrete/64x84/lstm32");
        let back: ModelConfig = serde_json::from_str(r#"{"encoder":"mnih"}"#).unwrap();
        assert_eq!(
            back,
            ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete)
        );
    }

    #[test]
    fn sizes() {
        let paper = ModelConfig::default();
        assert_eq!(paper.conv_output().unwrap(), (64, 7, 7));
        let mnih = ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete);
        assert_eq!(mnih.conv_output().unwrap(), (32, 9, 9));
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
        assert!(tiny.validate().is_err());
    }

    #[test]
    fn act_is_deterministic_given_the_rng_and_carries_state() {
        tch::manual_seed(1);
        for head in [HeadKind::Discrete, HeadKind::Continuous] {
            let cfg = ModelConfig {
                head,
                ..ModelConfig::new(EncoderKind::Mnih, head)
            };
            let m = ActorCritic::new(&cfg, Device::Cpu);
            let obs = Observation {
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
            let obs2 = Observation {
                prev_action: Some(a1),
                ..obs.clone()
            };
            let (_, v3, _) = m.act(&obs2, &s1, Sampling::Greedy, &mut r1).unwrap();
            assert_ne!(v1, v3);
            let bad = Observation {
                image: vec![0; 10],
                ..obs
            };
            assert!(m.act(&bad, &s0, Sampling::Greedy, &mut r1).is_err());
        }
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

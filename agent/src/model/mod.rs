//! The actor-critic network: a state encoder (the paper's or Mnih et al.'s convolutions, or the
//! IMPALA residual stacks; then a fully connected layer and an LSTM whose input also carries the
//! speed and the previous action), a policy head (softmax over the 32 classes, or continuous
//! controls) and a value head.
//!
//! - [`architecture`]: the layer tables of the encoders and heads, and their names;
//! - [`impala`]: the IMPALA encoder's residual stacks;
//! - [`config`]: [`ModelConfig`], what network to build and its id on the bus;
//! - [`policy_input`]: [`PolicyInput`], what the policy sees at one step;
//! - [`lstm`]: [`LstmState`], the recurrent state carried across rollouts;
//! - [`network`]: [`ActorCritic`], the parameters and the forward pass;
//! - [`head`]: the policy head's distributions (log-probabilities, entropies, probabilities);
//! - [`sampling`]: [`ActorCritic::act`], choosing an action.
//!
//! Parameter names (`conv1.weight`, `lstm.weight_ih`, ...) are those of the equivalent PyTorch
//! modules (`nn.Conv2d`, `nn.Linear`, `nn.LSTMCell`), so a checkpoint loads into PyTorch by name.
//!
//! Inputs:
//! - image: RGB8, row-major height x width x 3 (HWC), top row first; fed as `x / 255 - 0.5`;
//! - speed: m/s divided by [`SPEED_SCALE_MPS`](crate::reward::SPEED_SCALE_MPS) (100 km/h);
//! - previous action: one-hot over the 32 classes (discrete head) or the four control values
//!   (continuous head); all zeros at the start of an episode (`prev_action: None`).

pub mod architecture;
pub mod config;
pub mod head;
pub mod impala;
pub mod lstm;
pub mod network;
pub mod policy_input;
pub mod sampling;

pub use architecture::{
    ConvLayer, EncoderKind, HeadKind, FC_SIZE, IMPALA_RESIDUAL_BLOCKS, IMPALA_STACKS, MNIH_CONVS,
    PAPER_CONVS, POLICY_INIT_SCALE,
};
pub use config::ModelConfig;
pub use head::{continuous_target, LOG_STD_MAX, LOG_STD_MIN, PRE_SQUASH_BOUND};
pub use lstm::LstmState;
pub use network::{ActorCritic, Unrolled};
pub use policy_input::PolicyInput;
pub use sampling::Sampling;

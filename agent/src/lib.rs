//! The learning core shared by learner and actors: networks, control classes, rewards, the A3C
//! loss, RMSProp, weight/gradient codecs and checkpoints, on libtorch through tch.
//!
//! - [`actions`]: the paper's 32 control classes (from `rally-sim`) and [`Action`].
//! - [`reward`]: the paper's four rewards, with their units and scaling.
//! - [`reward_source`]: [`RewardSource`], one of those or the game's own reward.
//! - [`model`]: the state encoders (the paper's, Mnih et al.'s, IMPALA's), the discrete and
//!   continuous policy heads, the value head, [`ActorCritic::act`] for stepping a game.
//! - [`a3c`]: the A3C loss over one rollout and its clipped gradients.
//! - [`optim`]: RMSProp with shared statistics and a learning rate that follows a schedule.
//! - [`codec`]: weights and gradients to and from the bus messages (f32 or bf16).
//! - [`checkpoint`]: safetensors checkpoints that PyTorch loads.
//! - [`local`]: an actor host's own RMSProp steps, sent to the learner as weights changes.
//! - [`device`]: [`DeviceChoice`], CPU or CUDA.
//! - [`saliency`]: guided backpropagation of a policy output to the input image.
//! - [`probe`]: a fixed batch of recorded states run through each new version of the weights.
//! - [`augment`]: random shifts of the images a training policy sees ([`Augment`]).
//!
//! A model is one [`tch::nn::VarStore`]: keep one per thread and move bytes (the codecs) between
//! threads, not tensors. Set `tch::set_num_threads(1)` in each worker thread.
//! See `docs/agent.md` for the choices behind the numbers.

pub mod a3c;
pub mod actions;
pub mod augment;
pub mod checkpoint;
pub mod codec;
pub mod device;
pub mod error;
pub mod input;
pub mod local;
pub mod model;
pub mod optim;
pub mod probe;
pub mod reduce;
pub mod reward;
pub mod reward_source;
pub mod saliency;

pub use a3c::{
    compute_batch_gradients, compute_gradients, A3cConfig, A3cConfigError, Gradients, LossStats,
    Rollout, RolloutStep, ValueLoss,
};
pub use actions::{Action, Controls, CONTROL_CLASSES, NUM_CLASSES};
pub use augment::Augment;
pub use checkpoint::Counters;
pub use codec::{CodecError, GradientsMeta};
pub use device::DeviceChoice;
pub use error::AgentError;
pub use model::{
    ActorCritic, EncoderKind, HeadKind, LstmState, ModelConfig, PolicyInput, Sampling,
};
pub use optim::{LrSchedule, RmsProp, RmsPropConfig, UpdateStep};
pub use probe::{Probe, ProbeStats};
pub use reward::RewardKind;
pub use reward_source::RewardSource;

/// The bus dtype (re-exported so that users need not name `rally_proto`).
pub use rally_proto::bus::Dtype;

#[cfg(test)]
mod tests {
    /// Models, states, gradients and optimizers can move to another thread (one owner at a time).
    #[test]
    fn types_are_send() {
        fn send<T: Send>() {}
        send::<crate::ActorCritic>();
        send::<crate::LstmState>();
        send::<crate::Gradients>();
        send::<crate::RmsProp>();
        send::<crate::Rollout>();
        send::<crate::AgentError>();
    }
}

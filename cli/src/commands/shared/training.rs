//! The network's and the driving flags, as overrides of the config file's `[model]`,
//! `[actor]` and `[learner]` keys.

use super::RespawnArg;
use crate::commands::values::{at_least_one, at_least_one_u32, serde_name};
use clap::Args;
use rally_actor::GradDtype;
use rally_agent::{Augment, DeviceChoice, EncoderKind, HeadKind, RewardSource};
use rally_cluster::Overrides;
use rally_runner::RepeatOn;

/// The network's flags: what every command that builds the run's network takes (`rally
/// learner` and `rally evaluator` take these, not the driving ones).
#[derive(Args, Debug, Clone, Default)]
pub struct ModelArgs {
    /// State encoder: paper, mnih or impala.
    #[arg(long)]
    pub encoder: Option<EncoderKind>,
    /// Policy head: discrete or continuous.
    #[arg(long)]
    pub head: Option<HeadKind>,
    /// Square camera image side in pixels (the network's input).
    #[arg(long, value_name = "PIXELS", value_parser = at_least_one_u32, allow_negative_numbers = true)]
    pub image_size: Option<u32>,
}

impl ModelArgs {
    pub fn add_to(&self, o: &mut Overrides) {
        let side = self.image_size.map(i64::from);
        o.set("model.encoder", self.encoder)
            .set("model.head", self.head)
            .set_all(&["model.image_width", "model.image_height"], side);
    }
}

/// The network, the driving and the devices: what training commands take.
#[derive(Args, Debug, Clone, Default)]
pub struct TrainingArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Reward: mnih, ours, ours-margin, ours-sigmoid (the paper's formulas of the telemetry),
    /// or game (the game's own reward, Observation.reward: for games that send one, e.g. a
    /// Gymnasium env served by rally_gym.serve).
    #[arg(long, value_name = "NAME")]
    pub reward: Option<RewardSource>,
    /// Subtracted from the reward of a decision that ends its run in a crash (0: none).
    #[arg(long, value_name = "REWARD")]
    pub crash_penalty: Option<f32>,
    /// Image augmentation of what training workers see: none or random-shift (up to 4 px).
    #[arg(long)]
    pub augment: Option<Augment>,
    /// Where runs restart.
    #[arg(long, value_enum)]
    pub respawn: Option<RespawnArg>,
    /// Precision of the gradients on the bus: f32 or bf16.
    #[arg(long, value_parser = serde_name::<GradDtype>)]
    pub grad_dtype: Option<GradDtype>,
    /// Stages the games drive: a built-in name or file, a comma list (games spread over
    /// them), `training` (coast,mountain,snow), or a generated pool (`generated` is
    /// `generated:0..100`; a fresh stage every run).
    #[arg(long, value_name = "SPEC")]
    pub track: Option<String>,
    /// Game frames each action is held for, at least 1 (1: decide every frame).
    #[arg(long, value_name = "FRAMES", value_parser = at_least_one_u32, allow_negative_numbers = true)]
    pub action_repeat: Option<u32>,
    /// Seed of the initial network, the workers' policies and the games.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Games each actor worker drives (one batched forward pass for all per decision).
    #[arg(long, value_name = "GAMES", value_parser = at_least_one, allow_negative_numbers = true)]
    pub envs_per_worker: Option<usize>,
    /// Worker messages each actor sums into one gradients message (1: each sent as it is);
    /// the learner applies one update per sum.
    #[arg(long, value_name = "MESSAGES", value_parser = at_least_one_u32, allow_negative_numbers = true)]
    pub reduce_parts: Option<u32>,
    /// Worker messages each actor takes its own RMSProp steps with before it sends the learner
    /// what they changed (1: off); the learner adds one change per that many.
    #[arg(long, value_name = "MESSAGES", value_parser = at_least_one_u32, allow_negative_numbers = true)]
    pub local_steps: Option<u32>,
    /// Where the networks run: auto (CUDA when libtorch sees it), cpu or cuda.
    #[arg(long)]
    pub device: Option<DeviceChoice>,
    /// Who runs an action's repeated frames: game (one request, last frame rendered) or
    /// client (one request per frame, for game servers older than Step.repeat).
    #[arg(long)]
    pub repeat_on: Option<RepeatOn>,
}

impl TrainingArgs {
    pub fn add_to(&self, o: &mut Overrides) {
        self.model.add_to(o);
        o.set("actor.reward", self.reward)
            .set("actor.crash_penalty", self.crash_penalty)
            .set("actor.augment", self.augment)
            .set("actor.respawn", self.respawn.map(RespawnArg::strategy))
            .set("actor.grad_dtype", self.grad_dtype)
            .set("actor.stage", self.track.as_ref())
            .set("actor.action_repeat", self.action_repeat)
            .set_all(&["actor.seed", "learner.seed"], self.seed)
            .set("actor.envs_per_worker", self.envs_per_worker)
            .set("actor.reduce_parts", self.reduce_parts)
            .set("actor.local_steps", self.local_steps)
            .set_all(&["actor.device", "learner.device"], self.device)
            .set("actor.repeat_on", self.repeat_on);
    }
}

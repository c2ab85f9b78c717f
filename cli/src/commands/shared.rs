//! What several commands share at the command line: the run configuration's flags, as
//! overrides of the config file (the bus ones, the training ones, both).

use anyhow::Result;
use clap::Args;
use rally_actor::GradDtype;
use rally_agent::{Augment, DeviceChoice, EncoderKind, HeadKind, RewardSource};
use rally_cluster::{Overrides, RunConfig};
use rally_runner::RepeatOn;
use std::path::PathBuf;

// The values' parsers and spellings live in `values`; the commands take them from here too.
use super::values::{at_least_one, at_least_one_u32};
pub use super::values::{positive_minutes, serde_name, RespawnArg};

/// The bus flags: what every command on the bus takes (`rally monitor` takes only these,
/// and --config); each one given overrides the config file.
#[derive(Args, Debug, Clone, Default)]
pub struct BusArgs {
    /// Run name: bus keys live under rally/<run>/. In `rally train` the same as --name (the
    /// run folder's name), which it may stand for.
    #[arg(long)]
    pub run: Option<String>,
    /// zenoh endpoint to listen on (repeatable), e.g. tcp/0.0.0.0:7447.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// zenoh endpoint of a peer to connect to (repeatable), e.g. tcp/10.0.0.5:7447. `rally
    /// train` ends with an error when one does not accept a connection within 10 s.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Turn zenoh multicast scouting on (finds peers on the LAN).
    #[arg(long)]
    pub scouting: bool,
    /// zenoh config file (json5), used as the base of the session's configuration.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
}

impl BusArgs {
    /// The flags given, as the config keys they set.
    pub fn overrides(&self) -> Overrides {
        let mut o = Overrides::default();
        self.add_to(&mut o);
        o
    }

    fn add_to(&self, o: &mut Overrides) {
        o.set("run", self.run.as_ref())
            .set("bus.listen", Some(&self.listen).filter(|l| !l.is_empty()))
            .set("bus.connect", Some(&self.connect).filter(|c| !c.is_empty()))
            .set("bus.scouting", self.scouting.then_some(true))
            .set("bus.zenoh_config", self.zenoh_config.as_ref());
    }
}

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
    /// Where the networks run: auto (CUDA when libtorch sees it), cpu or cuda.
    #[arg(long)]
    pub device: Option<DeviceChoice>,
    /// Who runs an action's repeated frames: game (one request, last frame rendered) or
    /// client (one request per frame, for game servers older than Step.repeat).
    #[arg(long)]
    pub repeat_on: Option<RepeatOn>,
}

impl TrainingArgs {
    fn add_to(&self, o: &mut Overrides) {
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
            .set_all(&["actor.device", "learner.device"], self.device)
            .set("actor.repeat_on", self.repeat_on);
    }
}

/// The config file, the bus flags and the training flags: what `rally train`, `learner` and
/// `actor` take; each flag given overrides the config file.
#[derive(Args, Debug, Clone, Default)]
pub struct CommonArgs {
    /// TOML config file (see docs/training.md); flags override its values.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub bus: BusArgs,
    #[command(flatten)]
    pub training: TrainingArgs,
}

impl CommonArgs {
    /// The flags given, as the config keys they set.
    pub fn overrides(&self) -> Overrides {
        let mut o = self.bus.overrides();
        self.training.add_to(&mut o);
        o
    }

    /// The `rally train` defaults, the config file, then these flags.
    pub fn resolve(&self) -> Result<RunConfig> {
        Ok(RunConfig::resolve(
            self.config.as_deref(),
            &self.overrides(),
        )?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_become_overrides_of_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("config.toml");
        std::fs::write(&path, "[learner]\nmax_staleness = 7\n").unwrap();
        let args = CommonArgs {
            config: Some(path),
            bus: BusArgs::default(),
            training: TrainingArgs {
                model: ModelArgs {
                    image_size: Some(48),
                    ..Default::default()
                },
                grad_dtype: Some(GradDtype::F32),
                respawn: Some(RespawnArg::Start),
                seed: Some(9),
                ..Default::default()
            },
        };
        let c = args.resolve().unwrap();
        assert_eq!((c.learner.max_staleness, c.model.image_height), (7, 48));
        assert_eq!(
            (c.actor.grad_dtype, c.actor.respawn),
            (GradDtype::F32, rally_actor::Respawn::Start)
        );
        assert_eq!((c.actor.seed, c.learner.seed), (9, 9));
        assert!(serde_name::<GradDtype>("f16").unwrap_err().contains("bf16"));
    }
}

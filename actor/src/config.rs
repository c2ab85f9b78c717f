//! The actor's own settings (the network and the A3C loss have theirs in the agent crate).

use rally_agent::{Augment, DeviceChoice, RewardSource};
use rally_bus::Dtype;
use rally_proto::game::RespawnStrategy;
use rally_runner::RepeatOn;
use rally_sim::{TrackSpec, TrackSpecError};
use serde::{Deserialize, Serialize};

/// Games per worker by default: where decisions/s stopped growing on a 2-core machine
/// (docs/training.md, Throughput: 3.3x one game per worker stepped frame by frame).
pub const DEFAULT_ENVS_PER_WORKER: usize = 6;

/// The most games one worker may drive.
pub const MAX_ENVS_PER_WORKER: usize = 64;

/// The most worker messages one reduced message may sum.
pub const MAX_REDUCE_PARTS: u32 = 1024;

/// Where a run starts after a reset.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Respawn {
    /// Always the start line.
    Start,
    /// A checkpoint drawn at random (the paper's choice: the agent sees the whole stage).
    #[default]
    RandomCheckpoint,
}

impl Respawn {
    pub fn to_proto(self) -> RespawnStrategy {
        match self {
            Respawn::Start => RespawnStrategy::Start,
            Respawn::RandomCheckpoint => RespawnStrategy::RandomCheckpoint,
        }
    }
}

/// The precision of gradients on the wire.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GradDtype {
    F32,
    /// Half the bytes of f32; the learner accumulates in f32.
    #[default]
    Bf16,
}

impl GradDtype {
    pub fn to_proto(self) -> Dtype {
        match self {
            GradDtype::F32 => Dtype::F32,
            GradDtype::Bf16 => Dtype::Bf16,
        }
    }
}

/// The actor's own settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActorConfig {
    /// This actor's name on the bus (one key chunk); unique per process.
    pub name: String,
    /// Worker threads.
    pub workers: usize,
    /// Games each worker drives, one forward pass for all of them per decision and one
    /// gradient over their rollouts per update. Game k of worker i is
    /// `games[(i * envs_per_worker + k) % games.len()]` (a game server serves several sessions).
    pub envs_per_worker: usize,
    /// Where the workers' networks run.
    pub device: DeviceChoice,
    /// Who runs a decision's repeated frames: the game (one Step with the repeat; only the
    /// last frame rendered) or the client (one Step per frame, for older game servers).
    pub repeat_on: RepeatOn,
    /// Game server addresses (`host:port`).
    pub games: Vec<String>,
    /// The stages the games drive, a track spec ([`rally_sim::TrackSpec`]): a stage name or
    /// file, a comma list (game g of the actor on part g mod k), `training`, or a generated
    /// pool `generated:A..B` (a fresh draw every run); empty: the servers' default stage.
    pub stage: String,
    pub respawn: Respawn,
    /// Where rewards come from: one of the paper's formulas on the telemetry (`mnih`, `ours`,
    /// `ours-margin`, `ours-sigmoid`), or `game`, the game's own reward (`Observation.reward`;
    /// a game that sends none stops the actor with an error naming it).
    pub reward: RewardSource,
    /// Subtracted from the reward of a decision that ends its run in a crash (see
    /// `rally_runner::RunnerConfig::crash_penalty`); 0: the paper's rewards alone.
    pub crash_penalty: f32,
    /// How the images a worker's policy sees are changed (`none`, `random-shift`; see
    /// `rally_runner::RunnerConfig::augment`); evaluation never augments.
    pub augment: Augment,
    pub grad_dtype: GradDtype,
    /// Worker messages the host sums into one gradients message (`reducer`; docs/scaling.md):
    /// the learner applies one update per that many. 1: each worker's message goes out as it
    /// is.
    pub reduce_parts: u32,
    /// Worker messages the host takes its own RMSProp steps with (`local_steps`; docs/scaling.md)
    /// before it sends the learner what they changed, which the learner adds: one update per
    /// that many, each message still a step. 1: off. Not with `reduce_parts` above 1.
    pub local_steps: u32,
    /// Seeds the workers' policies and games (worker i uses seed + i).
    pub seed: u64,
    /// Timeout of every game request, ms.
    pub game_timeout_ms: u64,
    /// Game frames each action is held for (Mnih et al.'s action repeat): the policy decides at
    /// 30 / action_repeat Hz and its rewards are summed over the frames. One env step is one
    /// decision.
    pub action_repeat: u32,
    /// On shutdown, how long the actor waits (seconds) before it leaves the bus until the
    /// learner's status counts the last gradients it sent (`sequences_by_worker`): what is
    /// still queued on the way arrives instead of being dropped with the session. It gives up
    /// sooner when no status comes for 3 s (the learner is gone). 0 leaves at once (an
    /// embedded actor whose learner stops with it).
    pub drain_s: f64,
    /// Gradients messages each worker may have on their way without the learner's receipt
    /// (`GradientsAck`) before it waits for one: a slow learner then holds the workers back in
    /// their own loop, not in a zenoh queue that closes its link when full for 5 s. 0: no
    /// limit (the learner's bounded queue and zenoh's Block are the only brakes).
    pub gradients_in_flight: u64,
    /// Seconds a gradient may go without any answer from a learner whose liveliness token is
    /// present (no receipt, no weights) before the actor calls its bus session stuck and ends
    /// with `ActorError::LinkStuck` (`rally actor` then opens a fresh session). Well above the
    /// 10 s receipt patience; 0 turns the watchdog off.
    pub link_patience_s: f64,
    /// Seconds between a worker's measurements of its probe (rally_agent::probe: the rollouts
    /// of its 20th gradient, their first 10 steps each, run again through the weights it acts
    /// with), whose figures ride in the next gradient's learning stats; 0 turns the probe off.
    pub probe_every_s: f64,
}

impl Default for ActorConfig {
    fn default() -> Self {
        ActorConfig {
            name: default_actor_name(),
            workers: 2,
            envs_per_worker: DEFAULT_ENVS_PER_WORKER,
            device: DeviceChoice::default(),
            repeat_on: RepeatOn::default(),
            games: Vec::new(),
            // The paper's three stages plus the generated pool: over 2 seeds x 30 min it drove
            // both those stages and the held-out ones further than the pool alone
            // (docs/results.md, "The default set-up").
            stage: "training,generated".into(),
            respawn: Respawn::default(),
            reward: RewardSource::default(),
            crash_penalty: 0.0,
            augment: Augment::None,
            grad_dtype: GradDtype::default(),
            reduce_parts: 1,
            local_steps: 1,
            seed: 0,
            game_timeout_ms: 10_000,
            action_repeat: 4,
            drain_s: 10.0,
            gradients_in_flight: 2,
            link_patience_s: 20.0,
            probe_every_s: 1.0,
        }
    }
}

/// `<host>-<pid>`, a name unique enough for one bus (`actor-<pid>` when the host name is not
/// one key chunk).
pub fn default_actor_name() -> String {
    let host = hostname::get()
        .ok()
        .and_then(|name| name.into_string().ok())
        .filter(|name| rally_bus::is_key_chunk(name))
        .unwrap_or_else(|| "actor".into());
    format!("{host}-{}", std::process::id())
}

impl ActorConfig {
    /// The parsed track spec; `None` when `stage` is empty (the servers' default).
    pub fn track(&self) -> Result<Option<TrackSpec>, TrackSpecError> {
        if self.stage.is_empty() {
            return Ok(None);
        }
        TrackSpec::parse(&self.stage).map(Some)
    }

    /// The game server address of game `env` of worker `worker`.
    pub fn game_addr(&self, worker: usize, env: usize) -> &str {
        &self.games[(worker * self.envs_per_worker + env) % self.games.len()]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_worker_spreads_its_games_over_the_servers() {
        let config = ActorConfig {
            games: vec!["a:1".into(), "b:1".into(), "c:1".into()],
            envs_per_worker: 2,
            ..ActorConfig::default()
        };
        let of = |w| (config.game_addr(w, 0), config.game_addr(w, 1));
        assert_eq!(of(0), ("a:1", "b:1"));
        assert_eq!(of(1), ("c:1", "a:1"));
    }

    #[test]
    fn the_default_name_is_one_key_chunk_ending_in_the_pid() {
        let name = default_actor_name();
        assert!(rally_bus::is_key_chunk(&name), "{name}");
        assert!(
            name.ends_with(&format!("-{}", std::process::id())),
            "{name}"
        );
    }
}

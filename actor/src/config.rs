//! The actor's own settings (the network and the A3C loss have theirs in the agent crate).

use rally_agent::RewardKind;
use rally_bus::Dtype;
use rally_proto::game::RespawnStrategy;
use serde::{Deserialize, Serialize};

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
    /// Worker threads; worker i drives `games[i % games.len()]`.
    pub workers: usize,
    /// Game server addresses (`host:port`).
    pub games: Vec<String>,
    /// Stage name or file asked of the game servers; empty: the server's default.
    pub stage: String,
    pub respawn: Respawn,
    pub reward: RewardKind,
    pub grad_dtype: GradDtype,
    /// Seeds the workers' policies and games (worker i uses seed + i).
    pub seed: u64,
    /// Timeout of every game request, ms.
    pub game_timeout_ms: u64,
    /// Game frames each action is held for (Mnih et al.'s action repeat): the policy decides at
    /// 30 / action_repeat Hz and its rewards are summed over the frames. One env step is one
    /// decision.
    pub action_repeat: u32,
}

impl Default for ActorConfig {
    fn default() -> Self {
        ActorConfig {
            name: default_actor_name(),
            workers: 2,
            games: Vec::new(),
            stage: "coast".into(),
            respawn: Respawn::default(),
            reward: RewardKind::default(),
            grad_dtype: GradDtype::default(),
            seed: 0,
            game_timeout_ms: 10_000,
            action_repeat: 4,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_name_is_one_key_chunk_ending_in_the_pid() {
        let name = default_actor_name();
        assert!(rally_bus::is_key_chunk(&name), "{name}");
        assert!(name.ends_with(&format!("-{}", std::process::id())), "{name}");
    }
}

//! Where an actor's rewards come from ([`RewardSource`]): one of the paper's formulas on the
//! game's telemetry ([`RewardKind`]), or the game's own reward (`Observation.reward` of the
//! game-bridge protocol, for games that are not rally's). One name for the command line and
//! configs: `mnih`, `ours`, `ours-margin`, `ours-sigmoid` or `game`.
//!
//! [`RewardKind`] stays the paper's four formulas alone (the experiments compare them, the
//! figures plot them); the game's reward is not a formula of the telemetry, so it is a source
//! of its own here rather than a fifth kind.

use crate::error::AgentError;
use crate::reward::RewardKind;
use std::fmt;
use std::str::FromStr;

/// Every name [`RewardSource`] parses, in help order.
pub const REWARD_SOURCE_NAMES: [&str; 5] = ["mnih", "ours", "ours-margin", "ours-sigmoid", "game"];

/// The name of [`RewardSource::Game`].
pub const GAME_REWARD_NAME: &str = "game";

/// Where each decision's reward comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum RewardSource {
    /// A formula of the paper on every frame's telemetry, summed over the action repeat.
    Telemetry(RewardKind),
    /// The game's own reward (`Observation.reward`, already summed over the frames of a Step by
    /// the server). A game that sends none is an error, not a reward of 0.
    Game,
}

impl Default for RewardSource {
    /// The paper's reward on the telemetry, as before the game's reward existed.
    fn default() -> Self {
        RewardSource::Telemetry(RewardKind::default())
    }
}

impl From<RewardKind> for RewardSource {
    fn from(kind: RewardKind) -> Self {
        RewardSource::Telemetry(kind)
    }
}

impl RewardSource {
    /// The name used on the command line and in configs.
    pub fn name(self) -> &'static str {
        match self {
            RewardSource::Telemetry(kind) => kind.name(),
            RewardSource::Game => GAME_REWARD_NAME,
        }
    }

    /// The formula, when the reward is computed from the telemetry.
    pub fn formula(self) -> Option<RewardKind> {
        match self {
            RewardSource::Telemetry(kind) => Some(kind),
            RewardSource::Game => None,
        }
    }
}

impl fmt::Display for RewardSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for RewardSource {
    type Err = AgentError;

    fn from_str(name: &str) -> Result<Self, Self::Err> {
        if name == GAME_REWARD_NAME {
            return Ok(RewardSource::Game);
        }
        name.parse::<RewardKind>()
            .map(RewardSource::Telemetry)
            .map_err(|_| AgentError::UnknownName {
                what: "reward",
                value: name.to_string(),
                expected: &REWARD_SOURCE_NAMES,
            })
    }
}

impl serde::Serialize for RewardSource {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(self.name())
    }
}

impl<'de> serde::Deserialize<'de> for RewardSource {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let name = String::deserialize(deserializer)?;
        name.parse().map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn five_names_round_trip_and_an_unknown_one_lists_them() {
        let parsed: Vec<RewardSource> = REWARD_SOURCE_NAMES
            .iter()
            .map(|name| name.parse().unwrap())
            .collect();
        for (source, name) in parsed.iter().zip(REWARD_SOURCE_NAMES) {
            assert_eq!(source.to_string(), name);
        }
        assert_eq!(parsed[4], RewardSource::Game);
        assert_eq!(parsed[1], RewardSource::Telemetry(RewardKind::Ours));
        assert_eq!(RewardSource::default().name(), "ours");
        let err = "gam".parse::<RewardSource>().unwrap_err().to_string();
        assert_eq!(
            err,
            r#"unknown reward "gam" (expected one of mnih, ours, ours-margin, ours-sigmoid, game)"#
        );
    }

    #[test]
    fn configs_spell_it_as_a_plain_string() {
        #[derive(serde::Serialize, serde::Deserialize, PartialEq, Debug)]
        struct Actor {
            reward: RewardSource,
        }
        let game = Actor {
            reward: RewardSource::Game,
        };
        let json = serde_json::to_string(&game).unwrap();
        assert_eq!(json, r#"{"reward":"game"}"#);
        assert_eq!(serde_json::from_str::<Actor>(&json).unwrap(), game);
        let margin: Actor = serde_json::from_str(r#"{"reward":"ours-margin"}"#).unwrap();
        assert_eq!(margin.reward.formula(), Some(RewardKind::OursMargin));
        let err = serde_json::from_str::<Actor>(r#"{"reward":"points"}"#)
            .unwrap_err()
            .to_string();
        assert!(err.contains("points") && err.contains("game"), "{err}");
    }
}

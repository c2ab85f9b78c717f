//! The one drive loop: an [`Episode`] drives any game [`Environment`] with a policy, owning the
//! action repeat, the previous action, the LSTM state, the rewards and the run's figures.
//!
//! The actor's workers, `rally eval` and `rally explain` all drive games through
//! [`decide_batch`]: one forward pass for the current step of every episode given, then each
//! game steps (all started before any is waited for, so games on other threads or hosts step
//! at the same time). Figures of a finished run ([`FinishedRun`]) have one definition here.
//! A decision's reward is a formula of the telemetry, or the game's own (`Observation.reward`,
//! [`RewardSource::Game`](rally_agent::RewardSource::Game)); a game that sends none then fails
//! with [`RunnerError::NoGameReward`].

mod episode;
mod figures;
#[cfg(test)]
mod game_reward_tests;

pub use episode::{decide_batch, Decision, Episode, RepeatOn, RunnerConfig, RunnerError};
pub use figures::{end_of, FinishedRun, RunFigures};
pub use rally_game_bridge::{Environment, ResetTo};

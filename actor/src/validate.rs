//! The rules an actor's settings meet: [`ActorConfig::validate`] for the `[actor]` section
//! (checked with the whole run's config), [`check_to_run`] for what the service needs on top.

use crate::config::{ActorConfig, MAX_ENVS_PER_WORKER, MAX_REDUCE_PARTS};
use crate::ActorError;

/// A value of the `[actor]` section that cannot drive; the message names the key.
#[derive(Debug, thiserror::Error)]
pub enum ActorConfigError {
    #[error("actor.action_repeat must be at least 1")]
    NoActionRepeat,
    #[error("actor.workers (--workers) must be at least 1")]
    NoWorkers,
    #[error(
        "actor.envs_per_worker (--envs-per-worker) must be 1 to {MAX_ENVS_PER_WORKER}, got {0}"
    )]
    EnvsPerWorker(usize),
    #[error("actor.reduce_parts (--reduce-parts) must be 1 to {MAX_REDUCE_PARTS}, got {0}")]
    ReduceParts(u32),
    #[error("actor.local_steps (--local-steps) must be 1 to {MAX_REDUCE_PARTS}, got {0}")]
    LocalSteps(u32),
    #[error(
        "actor.local_steps and actor.reduce_parts are two ways to send fewer updates; set one \
         of them above 1, not both"
    )]
    LocalStepsAndReduce,
    #[error("actor.probe_every_s must be 0 (off) or more seconds, got {0}")]
    ProbeEvery(f64),
    #[error("actor.crash_penalty must be 0 or more (a negative one rewards crashing), got {0}")]
    CrashPenalty(f32),
    #[error("actor.stage (--track): {0}")]
    Track(#[from] rally_sim::TrackSpecError),
}

impl ActorConfig {
    /// Checks what the workers would only find out while driving.
    pub fn validate(&self) -> Result<(), ActorConfigError> {
        if self.action_repeat == 0 {
            return Err(ActorConfigError::NoActionRepeat);
        }
        if self.workers == 0 {
            return Err(ActorConfigError::NoWorkers);
        }
        if !(1..=MAX_ENVS_PER_WORKER).contains(&self.envs_per_worker) {
            return Err(ActorConfigError::EnvsPerWorker(self.envs_per_worker));
        }
        if !(1..=MAX_REDUCE_PARTS).contains(&self.reduce_parts) {
            return Err(ActorConfigError::ReduceParts(self.reduce_parts));
        }
        if !(1..=MAX_REDUCE_PARTS).contains(&self.local_steps) {
            return Err(ActorConfigError::LocalSteps(self.local_steps));
        }
        if self.local_steps > 1 && self.reduce_parts > 1 {
            return Err(ActorConfigError::LocalStepsAndReduce);
        }
        let every = self.probe_every_s;
        if !(every.is_finite() && every >= 0.0) {
            return Err(ActorConfigError::ProbeEvery(every));
        }
        let penalty = self.crash_penalty;
        if !(penalty.is_finite() && penalty >= 0.0) {
            return Err(ActorConfigError::CrashPenalty(penalty));
        }
        self.track()?;
        Ok(())
    }
}

/// The section's rules, then what only the service needs: game servers to drive, an action
/// repeat the game can serve, waits that are durations, a name that is one bus key chunk.
pub fn check_to_run(config: &ActorConfig) -> Result<(), ActorError> {
    let bad = |reason: String| Err(ActorError::Config(reason));
    if config.games.is_empty() {
        return bad("no game server addresses".into());
    }
    config
        .validate()
        .map_err(|err| ActorError::Config(err.to_string()))?;
    if config.action_repeat as usize > rally_game_bridge::MAX_STEP_REPEAT as usize {
        return bad(format!(
            "action_repeat must be at most {} (the game's cap), got {}",
            rally_game_bridge::MAX_STEP_REPEAT,
            config.action_repeat
        ));
    }
    for (key, value) in [
        ("drain_s", config.drain_s),
        ("link_patience_s", config.link_patience_s),
    ] {
        if !(value.is_finite() && value >= 0.0) {
            return bad(format!("{key} must be 0 or more seconds, got {value}"));
        }
    }
    if !rally_bus::is_key_chunk(&config.name) {
        return bad(format!("actor name {:?} is not one key chunk", config.name));
    }
    Ok(())
}

//! The rollout collector: up to t_max decisions of every game in play (one forward pass for
//! all of them per decision), cut into the rollouts one gradient is computed over.

use crate::pool::{is_fatal, GamePool};
use crate::run_stats::RunPublisher;
use rally_agent::{ActorCritic, LstmState, Rollout, RolloutStep, Sampling};
use rally_game_bridge::GameClient;
use rally_runner::{decide_batch, Episode, RunnerError};
use rand_chacha::ChaCha8Rng;
use tokio_util::sync::CancellationToken;

/// The steps of one game since the rollout began or its run restarted.
struct Segment {
    initial_state: LstmState,
    steps: Vec<RolloutStep>,
}

impl Segment {
    fn new(episode: &Episode<GameClient>) -> Self {
        Self {
            initial_state: episode.state().detached(),
            steps: Vec::new(),
        }
    }

    /// The rollout of these steps; `bootstrap` is the observation to bootstrap the return from
    /// (none after a terminal step: return 0).
    fn into_rollout(self, bootstrap: Option<rally_agent::PolicyInput>) -> Rollout {
        Rollout {
            initial_state: self.initial_state,
            steps: self.steps,
            bootstrap,
        }
    }
}

/// Drives a worker's games for one rollout at a time.
pub struct Collector {
    pub worker: u32,
    /// Decisions per rollout (the A3C `t_max`, at least 1).
    pub t_max: usize,
    /// Whether a run cut by a clock bootstraps its return (`A3cConfig`).
    pub bootstrap_at_time_limit: bool,
    /// The policy's samples.
    pub policy_rng: ChaCha8Rng,
    pub runs: RunPublisher,
    pub shutdown: CancellationToken,
}

impl Collector {
    /// Up to t_max decisions of every game, as rollouts: a game whose run ends resets at once
    /// and goes on in a new rollout (its finished run published, driven with weights
    /// `version`); a game that fails is dropped (its unfinished rollout with it) and
    /// reconnected later. `None` when the rollout was abandoned (shutdown, no game left, a
    /// network that cannot act); an error when a game cannot serve the run ([`is_fatal`]).
    pub fn collect(
        &mut self,
        model: &ActorCritic,
        pool: &mut GamePool,
        version: Option<u64>,
    ) -> Result<Option<Vec<Rollout>>, RunnerError> {
        // Side by side with the pool's games.
        let mut segments: Vec<Segment> = pool.episodes().iter().map(Segment::new).collect();
        let mut rollouts = Vec::new();
        for _ in 0..self.t_max {
            if self.shutdown.is_cancelled() || pool.is_empty() {
                return Ok(None);
            }
            let decisions = match decide_batch(
                model,
                pool.episodes_mut(),
                Sampling::Sample,
                &mut self.policy_rng,
            ) {
                Ok(decisions) => decisions,
                Err(err) => {
                    // A network that cannot act: drop the games, start again from fresh ones.
                    tracing::warn!(worker = self.worker, "policy failed: {err}");
                    pool.drop_all();
                    return Ok(None);
                }
            };
            let (slots, episodes) = pool.take();
            let played = slots
                .into_iter()
                .zip(episodes)
                .zip(std::mem::take(&mut segments));
            for (((slot, mut episode), mut segment), decision) in played.zip(decisions) {
                let decision = match decision {
                    Ok(decision) => decision,
                    Err(err) if is_fatal(&err) => return Err(err),
                    Err(err) => {
                        pool.lost(slot, "", &err);
                        continue;
                    }
                };
                segment.steps.push(RolloutStep {
                    observation: decision.observation,
                    action: decision.action,
                    reward: decision.reward,
                });
                if let Some(run) = decision.finished {
                    self.runs.publish(&run, &episode, version);
                    // A crash, the finish or a game's own end (game over) is terminal (return 0
                    // after it); a clock is not.
                    let bootstrap = (self.bootstrap_at_time_limit && run.end.is_truncation())
                        .then(|| episode.observation());
                    rollouts.push(segment.into_rollout(bootstrap));
                    match pool.next_run(model, slot, episode)? {
                        Some(next) => episode = next,
                        None => continue,
                    }
                    segment = Segment::new(&episode);
                }
                pool.keep(slot, episode);
                segments.push(segment);
            }
        }
        // The games still running bootstrap from where they are.
        for (segment, episode) in segments.into_iter().zip(pool.episodes()) {
            if !segment.steps.is_empty() {
                rollouts.push(segment.into_rollout(Some(episode.observation())));
            }
        }
        Ok(Some(rollouts))
    }
}

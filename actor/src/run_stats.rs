//! One finished run as the worker publishes it in `RunStats`, for the learner's runs.csv.

use crate::counters::ActorCounters;
use prost::Message;
use rally_bus::{put_reliable, Keys, RunStats, Session};
use rally_game_bridge::GameClient;
use rally_proto::game::Welcome;
use rally_runner::{Episode, FinishedRun};
use std::sync::atomic::Ordering;
use std::sync::Arc;

/// The bus message of a run the runner finished on the game `welcome` describes, driven with
/// weights `version` (0 when none were loaded).
pub fn run_stats(run: &FinishedRun, welcome: &Welcome, version: Option<u64>) -> RunStats {
    RunStats {
        stage: welcome.stage.clone(),
        start_m: run.start_m,
        end_m: run.end_m,
        distance_m: run.distance_m,
        avg_speed_kmh: run.avg_speed_kmh,
        hits: run.hits,
        end_reason: run.end.to_string(),
        end_x_m: run.end_x_m,
        end_y_m: run.end_y_m,
        steps: run.frames,
        weights_version: version.unwrap_or(0),
        total_reward: run.total_reward,
        stage_length_m: welcome.stage_length_m,
        ..Default::default()
    }
}

/// Puts the finished runs of one worker on its stats key.
pub struct RunPublisher {
    pub actor: String,
    pub worker: u32,
    pub session: Session,
    pub keys: Keys,
    pub counters: Arc<ActorCounters>,
}

impl RunPublisher {
    /// Publishes `run`, driven on `episode`'s game with weights `version`; a failed put is
    /// only logged (the run is lost to the records, not to learning).
    pub fn publish(&self, run: &FinishedRun, episode: &Episode<GameClient>, version: Option<u64>) {
        let mut stats = run_stats(run, episode.env().welcome(), version);
        stats.actor = self.actor.clone();
        stats.worker = self.worker;
        self.counters.runs.fetch_add(1, Ordering::Relaxed);
        let key = self.keys.stats(&self.actor, self.worker);
        if let Err(err) = put_reliable(&self.session, &key, stats.encode_to_vec()) {
            tracing::warn!(worker = self.worker, "cannot publish run stats: {err}");
        }
    }
}

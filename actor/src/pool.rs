//! A worker's E games: the ones in play, and the lost ones waiting to be reconnected. A game on
//! a pool of stages (generated ones) opens a fresh session on the next draw after every run.

use crate::config::ActorConfig;
use crate::counters::ActorCounters;
use rally_agent::{ActorCritic, ModelConfig};
use rally_game_bridge::{Backoff, GameClient, ResetTo, SessionOptions};
use rally_runner::{Episode, RunnerConfig, RunnerError};
use rally_sim::TrackPart;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio_util::sync::CancellationToken;

/// Between reconnect attempts of a lost game while the worker's other games are driven.
const RECONNECT_EVERY: Duration = Duration::from_secs(1);

/// Mixed into the worker's seed for its stage draws.
const STAGE_STREAM: u64 = 0x5354_4147_4553; // "STAGES"

/// Whether a game's failure is one a reconnect cannot mend: a setting to change.
pub fn is_fatal(err: &RunnerError) -> bool {
    matches!(err, RunnerError::NoGameReward { .. })
}

/// The games of worker `worker`. The games in play are kept as two lists side by side (slot,
/// episode), since `decide_batch` wants the episodes in one slice.
pub struct GamePool {
    worker: u32,
    /// One game server address per slot (`envs_per_worker` of them).
    addrs: Vec<String>,
    /// The part of the track spec each slot drives.
    tracks: Vec<TrackPart>,
    config: ActorConfig,
    image_width: u32,
    image_height: u32,
    /// The stages drawn from pools come from their own stream, so that drawing them does not
    /// change the policy's samples.
    stages: ChaCha8Rng,
    counters: Arc<ActorCounters>,
    shutdown: CancellationToken,
    slots: Vec<usize>,
    episodes: Vec<Episode<GameClient>>,
    /// When each lost game may be tried next.
    missing: Vec<(usize, Instant)>,
}

impl GamePool {
    /// A pool with every game still to connect.
    pub fn new(
        worker: u32,
        addrs: Vec<String>,
        tracks: Vec<TrackPart>,
        config: &ActorConfig,
        model_cfg: &ModelConfig,
        counters: Arc<ActorCounters>,
        shutdown: CancellationToken,
    ) -> Self {
        let stages =
            ChaCha8Rng::seed_from_u64(config.seed.wrapping_add(u64::from(worker)) ^ STAGE_STREAM);
        let now = Instant::now();
        Self {
            worker,
            missing: (0..addrs.len()).map(|slot| (slot, now)).collect(),
            addrs,
            tracks,
            config: config.clone(),
            image_width: model_cfg.image_width as u32,
            image_height: model_cfg.image_height as u32,
            stages,
            counters,
            shutdown,
            slots: Vec::new(),
            episodes: Vec::new(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }

    /// The episodes of the games in play, in the order [`GamePool::take`] returns them.
    pub fn episodes(&self) -> &[Episode<GameClient>] {
        &self.episodes
    }

    pub fn episodes_mut(&mut self) -> &mut [Episode<GameClient>] {
        &mut self.episodes
    }

    /// Moves the games in play out (slots and episodes, side by side); [`GamePool::keep`] puts
    /// back each that goes on.
    pub fn take(&mut self) -> (Vec<usize>, Vec<Episode<GameClient>>) {
        (
            std::mem::take(&mut self.slots),
            std::mem::take(&mut self.episodes),
        )
    }

    /// Game `slot` plays on with `episode`.
    pub fn keep(&mut self, slot: usize, episode: Episode<GameClient>) {
        self.slots.push(slot);
        self.episodes.push(episode);
    }

    /// Drops every game in play, to be reconnected from now on (a network that cannot act).
    pub fn drop_all(&mut self) {
        let now = Instant::now();
        self.missing
            .extend(self.slots.drain(..).map(|slot| (slot, now)));
        self.episodes.clear();
    }

    /// Closes the sessions of the games in play (at shutdown).
    pub fn close(self) {
        for episode in self.episodes {
            let _ = episode.into_env().close();
        }
    }

    /// Tries the missing games whose turn it is. With no game left the worker has nothing else
    /// to do, so it waits on one with backoff; otherwise each gets one quick try. Fails only
    /// with a game that cannot serve the run ([`is_fatal`]).
    pub fn reconnect(&mut self, model: &ActorCritic) -> Result<(), RunnerError> {
        let now = Instant::now();
        let mut i = 0;
        while i < self.missing.len() {
            let (slot, due) = self.missing[i];
            if due > now || self.shutdown.is_cancelled() {
                i += 1;
                continue;
            }
            match self.connect(model, slot, self.is_empty())? {
                Some(episode) => {
                    self.missing.swap_remove(i);
                    self.keep(slot, episode);
                }
                None => {
                    self.missing[i].1 = Instant::now() + RECONNECT_EVERY;
                    i += 1;
                }
            }
        }
        if self.is_empty() {
            pause(&self.shutdown, RECONNECT_EVERY);
        }
        Ok(())
    }

    /// The episode game `slot` goes on with after its run ended: a fresh session on the next
    /// stage for a pool (a fresh stage for every run), else the same game reset. `None` when
    /// the game is lost (queued for reconnecting); an error only when it cannot serve the run.
    pub fn next_run(
        &mut self,
        model: &ActorCritic,
        slot: usize,
        mut episode: Episode<GameClient>,
    ) -> Result<Option<Episode<GameClient>>, RunnerError> {
        if self.tracks[slot].is_pool() {
            let _ = episode.into_env().close();
            let next = self.connect(model, slot, false)?;
            if next.is_none() {
                self.missing.push((slot, Instant::now() + RECONNECT_EVERY));
            }
            return Ok(next);
        }
        match episode.reset(ResetTo::Default) {
            Ok(()) => Ok(Some(episode)),
            Err(err) if is_fatal(&err) => Err(err),
            Err(err) => {
                self.lost(slot, " at reset", &err);
                Ok(None)
            }
        }
    }

    /// Game `slot` failed (`when`, e.g. " at reset"): counted, and reconnected from now on.
    pub fn lost(&mut self, slot: usize, when: &str, err: &dyn std::fmt::Display) {
        tracing::warn!(
            worker = self.worker,
            "game {} lost{when} ({err}); reconnecting",
            self.addrs[slot]
        );
        self.counters
            .game_reconnects
            .fetch_add(1, Ordering::Relaxed);
        self.missing.push((slot, Instant::now()));
    }

    /// A new game session on game `slot`, on its part's next stage, reset for its first run;
    /// `None` when it failed and may be tried again later.
    fn connect(
        &mut self,
        model: &ActorCritic,
        slot: usize,
        patient: bool,
    ) -> Result<Option<Episode<GameClient>>, RunnerError> {
        let addr = self.addrs[slot].as_str();
        let envs = self.addrs.len() as u64;
        // One seed per game of the actor: worker i's games are i * E .. i * E + E - 1. A pool
        // opens a session per run: each gets a seed of its own, or every run would start at
        // the same first draw of the respawn (the same share of each stage).
        let game_seed = self
            .config
            .seed
            .wrapping_add(u64::from(self.worker) * envs + slot as u64);
        let part = &self.tracks[slot];
        let seed = if part.is_pool() {
            game_seed ^ self.stages.random::<u64>()
        } else {
            game_seed
        };
        let options = SessionOptions {
            stage: part.next_stage(&mut self.stages),
            image_width: self.image_width,
            image_height: self.image_height,
            respawn: self.config.respawn.to_proto(),
            seed,
            client_name: format!("{}/{}/{slot}", self.config.name, self.worker),
        };
        let timeout = Duration::from_millis(self.config.game_timeout_ms);
        let connected = if patient {
            // Short attempts, so that a shutdown is noticed between them.
            let backoff = Backoff {
                give_up_after: Some(Duration::from_secs(5)),
                ..Backoff::default()
            };
            GameClient::connect_with_backoff(addr, &options, timeout, &backoff)
        } else {
            // One attempt; the timeout also bounds every later request of the session, so it
            // stays the configured one (a refused connection fails at once anyway).
            GameClient::connect(addr, &options, timeout)
        };
        let runner = RunnerConfig {
            action_repeat: self.config.action_repeat,
            reward: Some(self.config.reward),
            max_frames_per_run: 0,
            repeat_on: self.config.repeat_on,
            crash_penalty: self.config.crash_penalty,
            augment: self.config.augment,
            augment_seed: options.seed,
        };
        let started = connected
            .map_err(rally_game_bridge::EnvError::from)
            .map_err(RunnerError::from)
            .and_then(|(client, _welcome)| Episode::start(client, runner, model, ResetTo::Default));
        match started {
            Ok(episode) => Ok(Some(episode)),
            Err(err) if is_fatal(&err) => Err(err),
            Err(err) => {
                tracing::warn!(worker = self.worker, "cannot start a game on {addr}: {err}");
                Ok(None)
            }
        }
    }
}

/// Sleeps up to `duration`, waking at once on shutdown.
pub fn pause(shutdown: &CancellationToken, duration: Duration) {
    let step = Duration::from_millis(20);
    let mut left = duration;
    while !left.is_zero() && !shutdown.is_cancelled() {
        let nap = left.min(step);
        std::thread::sleep(nap);
        left -= nap;
    }
}

//! One actor-learner: its own network copy and E game connections; one forward pass for the
//! E games per decision, one gradient over their rollouts per update.

use crate::config::ActorConfig;
use crate::counters::ActorCounters;
use crate::credit::{Credit, Receipts, Window};
use crate::run_stats::run_stats;
use crate::weights::LatestWeights;
use prost::Message;
use rally_agent::codec::{self, GradientsMeta};
use rally_agent::{
    compute_batch_gradients, A3cConfig, ActorCritic, AgentError, LstmState, ModelConfig, Probe,
    ProbeStats, Rollout, RolloutStep, Sampling,
};
use rally_bus::{put_reliable, Incarnation, Keys, Session};
use rally_game_bridge::{Backoff, GameClient, ResetTo, SessionOptions};
use rally_runner::{decide_batch, Episode, FinishedRun, RunnerConfig, RunnerError};
use rally_sim::TrackPart;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio_util::sync::CancellationToken;

/// Everything one worker thread needs.
pub struct Worker {
    pub index: u32,
    /// One game server address per game this worker drives (`envs_per_worker` of them).
    pub game_addrs: Vec<String>,
    /// The part of the track spec each game drives (same order as `game_addrs`).
    pub tracks: Vec<TrackPart>,
    pub session: Session,
    pub keys: Keys,
    pub model_cfg: ModelConfig,
    pub a3c: A3cConfig,
    pub config: ActorConfig,
    pub device: tch::Device,
    pub latest: Arc<LatestWeights>,
    pub counters: Arc<ActorCounters>,
    /// The learner's receipts for this actor's gradients (the workers' credit to send).
    pub receipts: Arc<Receipts>,
    /// Where this worker's window of unacknowledged messages begins (set by `learn`).
    pub window: std::cell::Cell<Option<Window>>,
    pub shutdown: CancellationToken,
}

/// The weights a worker's network holds: which learner incarnation, which version.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Loaded {
    incarnation: u64,
    version: u64,
}

/// One game being driven: its episode, which of the worker's games it is, and the part of the
/// current rollout it has driven so far.
struct Driven {
    slot: usize,
    episode: Episode<GameClient>,
    segment: Segment,
}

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
}

/// Why a worker stopped before its shutdown.
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    /// The network cannot be built.
    #[error(transparent)]
    Agent(#[from] AgentError),
    /// A game cannot serve this run's settings (reconnecting would not help).
    #[error(transparent)]
    Game(RunnerError),
}

/// Whether a game's failure is one a reconnect cannot mend: a setting to change.
fn is_fatal(err: &RunnerError) -> bool {
    matches!(err, RunnerError::NoGameReward { .. })
}

/// Between reconnect attempts of a lost game while the worker's other games are driven.
const RECONNECT_EVERY: Duration = Duration::from_secs(1);

/// How long a worker waits for a receipt before it sends on: a learner this silent is gone or
/// cut off (one under load answers within a few seconds: it has at most workers x
/// `gradients_in_flight` messages to take).
const RECEIPT_PATIENCE: Duration = Duration::from_secs(10);

/// Mixed into the worker's seed for its stage draws.
const STAGE_STREAM: u64 = 0x5354_4147_4553; // "STAGES"

/// The gradient whose rollouts become the worker's probe: within seconds of its start, so that
/// every run has one, and after the first few (while games may still be connecting).
const PROBE_AT_GRADIENT: u64 = 20;

/// Steps kept of each of that gradient's rollouts: 10 of 20 halves a measurement's cost (a
/// measurement of 6 x 20 steps took 58 ms, nearly half an update over them, `encoders` bench).
const PROBE_STEPS_PER_ROLLOUT: usize = 10;

/// The worker's probe ([`Probe`]): recorded once from one gradient's rollouts, then measured
/// at most once per `every` with the weights the worker acts with.
struct Probing {
    every: Option<Duration>,
    gradients: u64,
    probe: Option<Probe>,
    last: Option<Instant>,
}

impl Probing {
    fn new(every_s: f64) -> Self {
        Self {
            every: (every_s > 0.0).then(|| Duration::from_secs_f64(every_s)),
            gradients: 0,
            probe: None,
            last: None,
        }
    }

    /// The probe's figures to send with the gradient of `rollouts`, when their turn has come
    /// (the probe recorded first, from the `PROBE_AT_GRADIENT`-th gradient's rollouts).
    fn measure(
        &mut self,
        model: &ActorCritic,
        rollouts: &[Rollout],
        worker: u32,
    ) -> Option<ProbeStats> {
        let every = self.every?;
        self.gradients += 1;
        if self.probe.is_none() {
            if self.gradients < PROBE_AT_GRADIENT {
                return None;
            }
            self.probe = Probe::new(rollouts, PROBE_STEPS_PER_ROLLOUT).ok();
        }
        if self.last.is_some_and(|last| last.elapsed() < every) {
            return None;
        }
        self.last = Some(Instant::now());
        match self.probe.as_mut()?.measure(model) {
            Ok(stats) => Some(stats),
            Err(err) => {
                tracing::warn!(worker, "probe not measured: {err}");
                None
            }
        }
    }
}

/// The worker's two random streams: the policy's samples and the stages drawn from pools.
struct Rngs<'a> {
    policy: &'a mut ChaCha8Rng,
    stages: &'a mut ChaCha8Rng,
}

impl Worker {
    /// Drives the games until shutdown. Only a network that cannot be built, or a game that
    /// cannot serve the run's settings ([`RunnerError::NoGameReward`]), ends it early.
    pub fn run(self) -> Result<(), WorkerError> {
        let mut model = ActorCritic::try_new(&self.model_cfg, self.device)?;
        let mut rng =
            ChaCha8Rng::seed_from_u64(self.config.seed.wrapping_add(u64::from(self.index)));
        // The stages of generated pools come from their own stream, so that drawing them does
        // not change the policy's samples.
        let mut stages = ChaCha8Rng::seed_from_u64(
            self.config.seed.wrapping_add(u64::from(self.index)) ^ STAGE_STREAM,
        );
        let mut loaded: Option<Loaded> = None;
        let mut probing = Probing::new(self.config.probe_every_s);
        let mut games: Vec<Driven> = Vec::new();
        // When each missing game may be tried next.
        let mut missing: Vec<(usize, Instant)> = (0..self.game_addrs.len())
            .map(|slot| (slot, Instant::now()))
            .collect();
        while !self.shutdown.is_cancelled() {
            if !self.load_newest(&mut model, &mut loaded) {
                self.pause(Duration::from_millis(100));
                continue;
            }
            self.reconnect(&model, &mut games, &mut missing, &mut stages)
                .map_err(WorkerError::Game)?;
            if games.is_empty() {
                continue;
            }
            let mut rngs = Rngs {
                policy: &mut rng,
                stages: &mut stages,
            };
            self.rollout(
                &mut model,
                &mut games,
                &mut missing,
                &mut loaded,
                &mut rngs,
                &mut probing,
            )
            .map_err(WorkerError::Game)?;
        }
        for game in games {
            let _ = game.episode.into_env().close();
        }
        Ok(())
    }

    /// Loads the newest weights if they differ from `loaded` (another learner incarnation or
    /// version); false while none came.
    fn load_newest(&self, model: &mut ActorCritic, loaded: &mut Option<Loaded>) -> bool {
        let Some(weights) = self.latest.get() else {
            return loaded.is_some();
        };
        let newest = Loaded {
            incarnation: weights.incarnation,
            version: weights.version,
        };
        if *loaded == Some(newest) {
            return true;
        }
        match codec::load_weights(model, &weights) {
            Ok(()) => {
                *loaded = Some(newest);
                true
            }
            Err(err) => {
                tracing::warn!(
                    worker = self.index,
                    "weights version {} refused: {err}",
                    weights.version
                );
                loaded.is_some()
            }
        }
    }

    /// Tries the missing games whose turn it is. With no game left the worker has nothing else
    /// to do, so it waits on one with backoff; otherwise each gets one quick try. Fails only
    /// with a game that cannot serve the run ([`is_fatal`]).
    fn reconnect(
        &self,
        model: &ActorCritic,
        games: &mut Vec<Driven>,
        missing: &mut Vec<(usize, Instant)>,
        stages: &mut ChaCha8Rng,
    ) -> Result<(), RunnerError> {
        let now = Instant::now();
        let mut i = 0;
        while i < missing.len() {
            let (slot, due) = missing[i];
            if due > now || self.shutdown.is_cancelled() {
                i += 1;
                continue;
            }
            match self.connect(model, slot, games.is_empty(), stages)? {
                Some(episode) => {
                    missing.swap_remove(i);
                    games.push(Driven {
                        slot,
                        segment: Segment::new(&episode),
                        episode,
                    });
                }
                None => {
                    missing[i].1 = Instant::now() + RECONNECT_EVERY;
                    i += 1;
                }
            }
        }
        if games.is_empty() {
            self.pause(RECONNECT_EVERY);
        }
        Ok(())
    }

    /// A new game session on game `slot`, on its part's next stage, reset for its first run;
    /// `None` when it failed and may be tried again later.
    fn connect(
        &self,
        model: &ActorCritic,
        slot: usize,
        patient: bool,
        stages: &mut ChaCha8Rng,
    ) -> Result<Option<Episode<GameClient>>, RunnerError> {
        let addr = self.game_addrs[slot].as_str();
        let envs = self.game_addrs.len() as u64;
        // One seed per game of the actor: worker i's games are i * E .. i * E + E - 1. A pool
        // opens a session per run: each gets a seed of its own, or every run would start at
        // the same first draw of the respawn (the same share of each stage).
        let game_seed = self
            .config
            .seed
            .wrapping_add(u64::from(self.index) * envs + slot as u64);
        let part = &self.tracks[slot];
        let seed = if part.is_pool() {
            game_seed ^ stages.random::<u64>()
        } else {
            game_seed
        };
        let options = SessionOptions {
            stage: part.next_stage(stages),
            image_width: self.model_cfg.image_width as u32,
            image_height: self.model_cfg.image_height as u32,
            respawn: self.config.respawn.to_proto(),
            seed,
            client_name: format!("{}/{}/{slot}", self.config.name, self.index),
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
            .map_err(rally_runner::RunnerError::from)
            .and_then(|(client, _welcome)| Episode::start(client, runner, model, ResetTo::Default));
        match started {
            Ok(episode) => Ok(Some(episode)),
            Err(err) if is_fatal(&err) => Err(err),
            Err(err) => {
                tracing::warn!(worker = self.index, "cannot start a game on {addr}: {err}");
                Ok(None)
            }
        }
    }

    /// Up to t_max decisions of every game, then one gradient over their rollouts. A game whose
    /// run ends resets at once and goes on in a new rollout; a game that fails is dropped (its
    /// unfinished rollout with it) and reconnected later, unless it cannot serve the run at
    /// all ([`is_fatal`]): that ends the worker.
    fn rollout(
        &self,
        model: &mut ActorCritic,
        games: &mut Vec<Driven>,
        missing: &mut Vec<(usize, Instant)>,
        loaded: &mut Option<Loaded>,
        rngs: &mut Rngs,
        probing: &mut Probing,
    ) -> Result<(), RunnerError> {
        self.load_newest(model, loaded);
        // The gradients name the weights the rollouts were driven with, even if newer ones come
        // meanwhile; the learner drops them if those were another incarnation's. (Rollouts start
        // only once weights are loaded; an incarnation of 0 would be dropped.)
        let base = loaded.unwrap_or(Loaded {
            incarnation: 0,
            version: 0,
        });
        // Every game's segment starts here: made at connect, replaced at each rollout's end.
        let mut rollouts = Vec::new();
        for _ in 0..self.a3c.t_max.max(1) {
            if self.shutdown.is_cancelled() || games.is_empty() {
                return Ok(());
            }
            let mut episodes: Vec<Episode<GameClient>> = Vec::new();
            // decide_batch wants the episodes side by side; move them out and back.
            let (slots, segments): (Vec<usize>, Vec<Segment>) = games
                .drain(..)
                .map(|game| {
                    episodes.push(game.episode);
                    (game.slot, game.segment)
                })
                .unzip();
            let decisions = match decide_batch(model, &mut episodes, Sampling::Sample, rngs.policy)
            {
                Ok(decisions) => decisions,
                Err(err) => {
                    // A network that cannot act: drop the games, start again from fresh ones.
                    tracing::warn!(worker = self.index, "policy failed: {err}");
                    missing.extend(slots.iter().map(|&slot| (slot, Instant::now())));
                    return Ok(());
                }
            };
            for (((episode, slot), mut segment), decision) in
                episodes.into_iter().zip(slots).zip(segments).zip(decisions)
            {
                let decision = match decision {
                    Ok(decision) => decision,
                    Err(err) if is_fatal(&err) => return Err(err),
                    Err(err) => {
                        self.lost(slot, "", &err, missing);
                        continue;
                    }
                };
                segment.steps.push(RolloutStep {
                    observation: decision.observation,
                    action: decision.action,
                    reward: decision.reward,
                });
                let mut episode = episode;
                if let Some(run) = decision.finished {
                    self.publish_run(&run, &episode, loaded.map(|l| l.version));
                    // A crash, the finish or a game's own end (game over) is terminal (return 0
                    // after it); a clock is not.
                    let bootstrap = (self.a3c.bootstrap_at_time_limit && run.end.is_truncation())
                        .then(|| episode.observation());
                    rollouts.push(Rollout {
                        initial_state: segment.initial_state,
                        steps: segment.steps,
                        bootstrap,
                    });
                    if self.tracks[slot].is_pool() {
                        // A fresh stage for every run: a new session on the next draw.
                        let _ = episode.into_env().close();
                        match self.connect(model, slot, false, rngs.stages)? {
                            Some(next) => episode = next,
                            None => {
                                missing.push((slot, Instant::now() + RECONNECT_EVERY));
                                continue;
                            }
                        }
                    } else if let Err(err) = episode.reset(ResetTo::Default) {
                        if is_fatal(&err) {
                            return Err(err);
                        }
                        self.lost(slot, " at reset", &err, missing);
                        continue;
                    }
                    segment = Segment::new(&episode);
                }
                games.push(Driven {
                    slot,
                    episode,
                    segment,
                });
            }
        }
        for game in games.iter_mut() {
            let segment = std::mem::replace(&mut game.segment, Segment::new(&game.episode));
            if !segment.steps.is_empty() {
                rollouts.push(Rollout {
                    initial_state: segment.initial_state,
                    steps: segment.steps,
                    bootstrap: Some(game.episode.observation()),
                });
            }
        }
        if !rollouts.is_empty() {
            self.learn(model, &rollouts, base, probing);
        }
        Ok(())
    }

    /// Game `slot` failed (`when`, e.g. " at reset"): counted, and reconnected from now on.
    fn lost(
        &self,
        slot: usize,
        when: &str,
        err: &dyn std::fmt::Display,
        missing: &mut Vec<(usize, Instant)>,
    ) {
        tracing::warn!(
            worker = self.index,
            "game {} lost{when} ({err}); reconnecting",
            self.game_addrs[slot]
        );
        self.counters
            .game_reconnects
            .fetch_add(1, Ordering::Relaxed);
        missing.push((slot, Instant::now()));
    }

    /// Computes and publishes the rollouts' gradients, summed into one message (with the probe's
    /// figures when their turn has come).
    fn learn(
        &self,
        model: &mut ActorCritic,
        rollouts: &[Rollout],
        base: Loaded,
        probing: &mut Probing,
    ) {
        let probe = probing.measure(model, rollouts, self.index);
        let (grads, stats, _states) = match compute_batch_gradients(model, rollouts, &self.a3c) {
            Ok(computed) => computed,
            Err(err) => {
                tracing::warn!(
                    worker = self.index,
                    "no gradients for these rollouts: {err}"
                );
                return;
            }
        };
        let steps: u32 = rollouts.iter().map(|r| r.steps.len() as u32).sum();
        let meta = GradientsMeta {
            base_version: base.version,
            actor: self.config.name.clone(),
            worker: self.index,
            model: model.id(),
            env_steps: steps,
            rollouts: rollouts.len() as u32,
            stats,
            probe,
        };
        let mut message = codec::encode_gradients(&grads, self.config.grad_dtype.to_proto(), &meta);
        message.incarnation = base.incarnation;
        let sequence = self.counters.next_sequence(self.index);
        message.sequence = sequence;
        let bytes = message.encode_to_vec();
        let key = self.keys.grads(&self.config.name, self.index);
        self.counters
            .env_steps
            .fetch_add(u64::from(steps), Ordering::Relaxed);
        let window = Window::next(self.window.get(), base.incarnation, sequence);
        self.window.set(Some(window));
        // A restarted learner never acknowledges what was sent to the old one: stop waiting
        // once the actor follows the new one.
        let superseded = || {
            self.latest
                .get()
                .and_then(|weights| Incarnation::of_weights(&weights))
                .is_some_and(|followed| followed.id != window.incarnation)
        };
        let credit = self.receipts.wait_for_credit(
            self.index,
            window,
            sequence,
            self.config.gradients_in_flight,
            RECEIPT_PATIENCE,
            &self.shutdown,
            superseded,
        );
        if credit == Credit::GaveUp {
            tracing::warn!(
                worker = self.index,
                "no receipt from the learner for {} s; sending gradients {sequence} anyway",
                RECEIPT_PATIENCE.as_secs()
            );
        }
        match put_reliable(&self.session, &key, bytes) {
            Ok(()) => {
                self.counters.sent(self.index, sequence);
                self.receipts.link.sent(Instant::now());
            }
            Err(err) => tracing::warn!(
                worker = self.index,
                "cannot publish gradients {sequence}: {err}"
            ),
        }
    }

    fn publish_run(&self, run: &FinishedRun, episode: &Episode<GameClient>, version: Option<u64>) {
        let mut stats = run_stats(run, episode.env().welcome(), version);
        stats.actor = self.config.name.clone();
        stats.worker = self.index;
        self.counters.runs.fetch_add(1, Ordering::Relaxed);
        let key = self.keys.stats(&self.config.name, self.index);
        if let Err(err) = put_reliable(&self.session, &key, stats.encode_to_vec()) {
            tracing::warn!(worker = self.index, "cannot publish run stats: {err}");
        }
    }

    /// Sleeps up to `duration`, waking at once on shutdown.
    fn pause(&self, duration: Duration) {
        let step = Duration::from_millis(20);
        let mut left = duration;
        while !left.is_zero() && !self.shutdown.is_cancelled() {
            let nap = left.min(step);
            std::thread::sleep(nap);
            left -= nap;
        }
    }
}

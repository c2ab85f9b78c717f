//! One actor-learner: its own network copy and game connection; rollouts in, gradients out.

use crate::config::ActorConfig;
use crate::counters::ActorCounters;
use crate::run_stats::RunTracker;
use crate::weights::LatestWeights;
use prost::Message;
use rally_agent::codec::{self, GradientsMeta};
use rally_agent::{
    compute_gradients, A3cConfig, Action, ActorCritic, AgentError, LstmState, ModelConfig,
    Observation, Rollout, RolloutStep, Sampling,
};
use rally_bus::{put_reliable, Keys, RunStats, Session};
use rally_game_bridge::{Backoff, ClientError, GameClient, ResetTo, SessionOptions};
use rally_proto::game::Welcome;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;
use tokio_util::sync::CancellationToken;

/// Everything one worker thread needs.
pub struct Worker {
    pub index: u32,
    pub game_addr: String,
    pub session: Session,
    pub keys: Keys,
    pub model_cfg: ModelConfig,
    pub a3c: A3cConfig,
    pub config: ActorConfig,
    pub latest: Arc<LatestWeights>,
    pub counters: Arc<ActorCounters>,
    pub shutdown: CancellationToken,
}

/// The weights a worker's network holds: which learner incarnation, which version.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Loaded {
    incarnation: u64,
    version: u64,
}

/// Why the current game session ended early.
enum Interrupt {
    /// The game connection failed: reconnect and start a new run.
    Game(ClientError),
    Shutdown,
}

impl Worker {
    /// Drives the game until shutdown. Only a network that cannot be built ends it early.
    pub fn run(self) -> Result<(), AgentError> {
        let mut model = ActorCritic::try_new(&self.model_cfg, tch::Device::Cpu)?;
        let seed = self.config.seed.wrapping_add(u64::from(self.index));
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut loaded: Option<Loaded> = None;
        while !self.shutdown.is_cancelled() {
            if !self.load_newest(&mut model, &mut loaded) {
                self.pause(Duration::from_millis(100));
                continue;
            }
            let Some((client, welcome)) = self.connect(seed) else {
                continue;
            };
            match self.drive(client, &welcome, &mut model, &mut loaded, &mut rng) {
                Interrupt::Shutdown => break,
                Interrupt::Game(err) => {
                    tracing::warn!(
                        worker = self.index,
                        "game {} lost ({err}); reconnecting",
                        self.game_addr
                    );
                    self.counters
                        .game_reconnects
                        .fetch_add(1, Ordering::Relaxed);
                }
            }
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

    fn connect(&self, seed: u64) -> Option<(GameClient, Welcome)> {
        let options = SessionOptions {
            stage: self.config.stage.clone(),
            image_width: self.model_cfg.image_width as u32,
            image_height: self.model_cfg.image_height as u32,
            respawn: self.config.respawn.to_proto(),
            seed,
            client_name: format!("{}/{}", self.config.name, self.index),
        };
        let timeout = Duration::from_millis(self.config.game_timeout_ms);
        match GameClient::connect_with_backoff(
            self.game_addr.as_str(),
            &options,
            timeout,
            // Short attempts, so that a shutdown is noticed between them.
            &Backoff {
                give_up_after: Some(Duration::from_secs(5)),
                ..Backoff::default()
            },
        ) {
            Ok(connected) => Some(connected),
            Err(err) => {
                tracing::warn!(
                    worker = self.index,
                    "cannot reach game {}: {err}",
                    self.game_addr
                );
                self.pause(Duration::from_secs(1));
                None
            }
        }
    }

    /// Runs after runs on one game connection, a rollout of t_max steps at a time.
    fn drive(
        &self,
        mut client: GameClient,
        welcome: &Welcome,
        model: &mut ActorCritic,
        loaded: &mut Option<Loaded>,
        rng: &mut ChaCha8Rng,
    ) -> Interrupt {
        let t_max = self.a3c.t_max.max(1);
        let mut frame = match client.reset(ResetTo::Default) {
            Ok(frame) => frame,
            Err(err) => return Interrupt::Game(err),
        };
        let mut run = RunTracker::new(&frame.telemetry);
        let mut state = model.initial_state();
        let mut prev_action: Option<Action> = None;
        loop {
            if self.shutdown.is_cancelled() {
                let _ = client.close();
                return Interrupt::Shutdown;
            }
            self.load_newest(model, loaded);
            // The rollout's gradients name the weights it starts on, even if newer ones come
            // meanwhile; the learner drops them if those were another incarnation's.
            // (`drive` starts only once weights are loaded; an incarnation of 0 would be dropped.)
            let base = loaded.unwrap_or(Loaded {
                incarnation: 0,
                version: 0,
            });
            let initial_state = state.detached();
            let mut steps = Vec::with_capacity(t_max);
            let mut policy_state = state;
            for _ in 0..t_max {
                let observation = Observation {
                    image: std::mem::take(&mut frame.image),
                    speed_mps: frame.telemetry.speed_mps,
                    prev_action,
                };
                let (action, _value, next_state) =
                    match model.act(&observation, &policy_state, Sampling::Sample, rng) {
                        Ok(acted) => acted,
                        Err(err) => {
                            tracing::warn!(worker = self.index, "policy failed: {err}");
                            return Interrupt::Game(ClientError::Broken);
                        }
                    };
                // The action holds for action_repeat frames (fewer if the run ends); the
                // rewards of those frames add up to the step's.
                let mut reward = 0.0;
                for _ in 0..self.config.action_repeat.max(1) {
                    let stepped = match action {
                        Action::Class(class) => client.step_class(class),
                        Action::Continuous(controls) => client.step(controls),
                    };
                    frame = match stepped {
                        Ok(next) => next,
                        Err(err) => return Interrupt::Game(err),
                    };
                    let t = &frame.telemetry;
                    let frame_reward = self.config.reward.reward(
                        t.speed_mps,
                        t.heading_error_rad,
                        t.lateral_offset_m,
                        t.road_width_m,
                    );
                    run.step(t, frame_reward);
                    reward += frame_reward;
                    if frame.done {
                        break;
                    }
                }
                steps.push(RolloutStep {
                    observation,
                    action,
                    reward,
                });
                policy_state = next_state;
                prev_action = Some(action);
                if frame.done {
                    break;
                }
            }
            let done = frame.done;
            let rollout = Rollout {
                initial_state,
                steps,
                bootstrap: (!done).then(|| Observation {
                    image: frame.image.clone(),
                    speed_mps: frame.telemetry.speed_mps,
                    prev_action,
                }),
            };
            state = match self.learn(model, &rollout, base) {
                Some(next_state) => next_state,
                None => policy_state.detached(),
            };
            if done {
                self.publish_run(run.finish(&frame, welcome, loaded.map(|l| l.version)));
                frame = match client.reset(ResetTo::Default) {
                    Ok(first) => first,
                    Err(err) => return Interrupt::Game(err),
                };
                run = RunTracker::new(&frame.telemetry);
                state = model.initial_state();
                prev_action = None;
            }
        }
    }

    /// Computes and publishes the rollout's gradients; returns the LSTM state to carry on with.
    fn learn(
        &self,
        model: &mut ActorCritic,
        rollout: &Rollout,
        base: Loaded,
    ) -> Option<LstmState> {
        let (grads, stats, next_state) = match compute_gradients(model, rollout, &self.a3c) {
            Ok(computed) => computed,
            Err(err) => {
                tracing::warn!(worker = self.index, "no gradients for this rollout: {err}");
                return None;
            }
        };
        let steps = rollout.steps.len() as u32;
        let meta = GradientsMeta {
            base_version: base.version,
            actor: self.config.name.clone(),
            worker: self.index,
            model: model.id(),
            env_steps: steps,
            rollouts: 1,
            stats,
        };
        let mut message =
            codec::encode_gradients(&grads, self.config.grad_dtype.to_proto(), &meta);
        message.incarnation = base.incarnation;
        let bytes = message.encode_to_vec();
        let key = self.keys.grads(&self.config.name, self.index);
        self.counters
            .env_steps
            .fetch_add(u64::from(steps), Ordering::Relaxed);
        match put_reliable(&self.session, &key, bytes) {
            Ok(()) => {
                self.counters.gradients_sent.fetch_add(1, Ordering::Relaxed);
            }
            Err(err) => tracing::warn!(worker = self.index, "cannot publish gradients: {err}"),
        }
        Some(next_state)
    }

    fn publish_run(&self, mut stats: RunStats) {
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

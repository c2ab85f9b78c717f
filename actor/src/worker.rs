//! One actor-learner: its own network copy and E games. The A3C loop: take the newest weights,
//! collect rollouts from the games (`collector`, over the `pool`), compute one gradient over
//! them, send it (`sender`).

use crate::collector::Collector;
use crate::config::ActorConfig;
use crate::counters::ActorCounters;
use crate::credit::Receipts;
use crate::local_steps::HostSteps;
use crate::pool::{pause, GamePool};
use crate::probing::Probing;
use crate::reducer::HostReducer;
use crate::run_stats::RunPublisher;
use crate::sender::GradientSender;
use crate::weights::LatestWeights;
use rally_agent::codec::{self, GradientsMeta};
use rally_agent::{
    compute_batch_gradients, A3cConfig, ActorCritic, AgentError, ModelConfig, Rollout,
};
use rally_bus::{Gradients, Keys, Session};
use rally_runner::RunnerError;
use rally_sim::TrackPart;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;
use std::time::Duration;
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
    /// Where the worker's gradients go instead of the bus: the host's reducer
    /// (`reduce_parts` > 1) or its own steps (`local_steps` > 1, and then `latest` holds the
    /// host's weights).
    pub host: Option<HostOutlet>,
    pub shutdown: CancellationToken,
}

/// What takes a worker's gradients on its host, when the bus does not.
#[derive(Clone)]
pub enum HostOutlet {
    Reducer(Arc<HostReducer>),
    Steps(Arc<HostSteps>),
}

/// Where a worker's gradients go: the bus, or the host.
enum Outlet {
    Bus(GradientSender),
    Host(HostOutlet),
}

/// The weights a worker's network holds: which learner incarnation, which version, and when
/// they were published (a host taking its own steps publishes each version many times).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Loaded {
    incarnation: u64,
    version: u64,
    published_unix_ns: u64,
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

impl Worker {
    /// Drives the games until shutdown. Only a network that cannot be built, or a game that
    /// cannot serve the run's settings ([`RunnerError::NoGameReward`]), ends it early.
    pub fn run(self) -> Result<(), WorkerError> {
        let mut model = ActorCritic::try_new(&self.model_cfg, self.device)?;
        let mut pool = GamePool::new(
            self.index,
            self.game_addrs.clone(),
            self.tracks.clone(),
            &self.config,
            &self.model_cfg,
            self.counters.clone(),
            self.shutdown.clone(),
        );
        let mut collector = self.collector();
        let mut outlet = match &self.host {
            Some(host) => Outlet::Host(host.clone()),
            None => Outlet::Bus(self.sender()),
        };
        let mut probing = Probing::new(self.config.probe_every_s);
        let mut loaded: Option<Loaded> = None;
        while !self.shutdown.is_cancelled() {
            if !self.load_newest(&mut model, &mut loaded) {
                pause(&self.shutdown, Duration::from_millis(100));
                continue;
            }
            pool.reconnect(&model).map_err(WorkerError::Game)?;
            if pool.is_empty() {
                continue;
            }
            self.load_newest(&mut model, &mut loaded);
            // The gradients name the weights the rollouts were driven with, even if newer ones
            // come meanwhile; the learner drops them if those were another incarnation's.
            // (Rollouts start only once weights are loaded; an incarnation of 0 would be
            // dropped.)
            let base = loaded.unwrap_or(Loaded {
                incarnation: 0,
                version: 0,
                published_unix_ns: 0,
            });
            let collected = collector
                .collect(&model, &mut pool, loaded.map(|l| l.version))
                .map_err(WorkerError::Game)?;
            let Some(rollouts) = collected.filter(|rollouts| !rollouts.is_empty()) else {
                continue;
            };
            if let Some((message, env_steps)) =
                self.compute(&mut model, &rollouts, base, &mut probing)
            {
                match &mut outlet {
                    Outlet::Bus(sender) => {
                        sender.send(message, env_steps);
                    }
                    Outlet::Host(HostOutlet::Reducer(reducer)) => {
                        reducer.add(&message, &self.shutdown)
                    }
                    Outlet::Host(HostOutlet::Steps(steps)) => steps.add(&message, &self.shutdown),
                }
            }
        }
        pool.close();
        Ok(())
    }

    fn collector(&self) -> Collector {
        Collector {
            worker: self.index,
            t_max: self.a3c.t_max.max(1),
            bootstrap_at_time_limit: self.a3c.bootstrap_at_time_limit,
            policy_rng: ChaCha8Rng::seed_from_u64(
                self.config.seed.wrapping_add(u64::from(self.index)),
            ),
            runs: RunPublisher {
                actor: self.config.name.clone(),
                worker: self.index,
                session: self.session.clone(),
                keys: self.keys.clone(),
                counters: self.counters.clone(),
            },
            shutdown: self.shutdown.clone(),
        }
    }

    fn sender(&self) -> GradientSender {
        GradientSender {
            actor: self.config.name.clone(),
            worker: self.index,
            session: self.session.clone(),
            keys: self.keys.clone(),
            gradients_in_flight: self.config.gradients_in_flight,
            counters: self.counters.clone(),
            receipts: self.receipts.clone(),
            latest: self.latest.clone(),
            window: None,
            shutdown: self.shutdown.clone(),
        }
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
            published_unix_ns: weights.published_unix_ns,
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

    /// The rollouts' gradients, summed into one message for the weights `base` (with the
    /// probe's figures when their turn has come), and the env steps they cover.
    fn compute(
        &self,
        model: &mut ActorCritic,
        rollouts: &[Rollout],
        base: Loaded,
        probing: &mut Probing,
    ) -> Option<(Gradients, u32)> {
        let probe = probing.measure(model, rollouts, self.index);
        let (grads, stats, _states) = match compute_batch_gradients(model, rollouts, &self.a3c) {
            Ok(computed) => computed,
            Err(err) => {
                tracing::warn!(
                    worker = self.index,
                    "no gradients for these rollouts: {err}"
                );
                return None;
            }
        };
        let env_steps: u32 = rollouts.iter().map(|r| r.steps.len() as u32).sum();
        let meta = GradientsMeta {
            base_version: base.version,
            actor: self.config.name.clone(),
            worker: self.index,
            model: model.id(),
            env_steps,
            rollouts: rollouts.len() as u32,
            stats,
            probe,
        };
        let mut message = codec::encode_gradients(&grads, self.config.grad_dtype.to_proto(), &meta);
        message.incarnation = base.incarnation;
        Some((message, env_steps))
    }
}

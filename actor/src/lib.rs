//! The actor service: N workers, each with a local copy of the network and its own game,
//! that take the newest weights, drive rollouts and publish A3C gradients.
//!
//! [`run`] declares the actor's liveliness token, subscribes to the weights (and asks for the
//! latest once, for a late start), runs the workers on OS threads and joins them on shutdown.

mod weights;
mod worker;

pub use weights::LatestWeights;
pub use worker::end_reason_name;

use prost::Message;
use rally_agent::{A3cConfig, ModelConfig, RewardKind};
use rally_bus::zenoh::handlers::RingChannel;
use rally_bus::zenoh::Wait;
use rally_bus::{query_latest_weights, zenoh_error, Dtype, Keys, Session, Weights};
use rally_proto::game::RespawnStrategy;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio_util::sync::CancellationToken;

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

/// The actor's own settings (the network and the A3C loss have theirs in the agent crate).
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

/// `<host>-<pid>`, a name unique enough for one bus.
pub fn default_actor_name() -> String {
    let host = std::fs::read_to_string("/etc/hostname")
        .ok()
        .map(|h| h.trim().to_string())
        .filter(|h| rally_bus::is_key_chunk(h))
        .unwrap_or_else(|| "actor".into());
    format!("{host}-{}", std::process::id())
}

/// What the workers have done so far (shared, lock-free).
#[derive(Debug, Default)]
pub struct ActorCounters {
    pub env_steps: AtomicU64,
    pub gradients_sent: AtomicU64,
    pub runs: AtomicU64,
    pub game_reconnects: AtomicU64,
    /// Weights messages taken from the subscription, and their delivery latency (publish to
    /// decoded here; same-host clocks, or synchronised ones, make it meaningful).
    pub weights_received: AtomicU64,
    pub weights_latency_us_sum: AtomicU64,
    pub weights_latency_us_max: AtomicU64,
}

impl ActorCounters {
    fn record_weights_latency(&self, published_unix_ns: u64) {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        if published_unix_ns == 0 || now < published_unix_ns {
            return;
        }
        let us = (now - published_unix_ns) / 1000;
        self.weights_received.fetch_add(1, Ordering::Relaxed);
        self.weights_latency_us_sum.fetch_add(us, Ordering::Relaxed);
        self.weights_latency_us_max.fetch_max(us, Ordering::Relaxed);
    }

    /// Mean weights delivery latency so far, ms.
    pub fn mean_weights_latency_ms(&self) -> Option<f64> {
        let n = self.weights_received.load(Ordering::Relaxed);
        (n > 0)
            .then(|| self.weights_latency_us_sum.load(Ordering::Relaxed) as f64 / n as f64 / 1000.0)
    }
}

/// Totals when an actor stops.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ActorReport {
    pub env_steps: u64,
    pub gradients_sent: u64,
    pub runs: u64,
    pub game_reconnects: u64,
}

/// What stops an actor.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    #[error("actor config: {0}")]
    Config(String),
    #[error(transparent)]
    Bus(#[from] rally_bus::BusError),
    #[error("worker {worker}: {reason}")]
    Worker { worker: usize, reason: String },
}

/// Runs the actor until `shutdown` is cancelled. `counters` lets a caller watch progress.
pub fn run(
    session: &Session,
    keys: &Keys,
    model_cfg: &ModelConfig,
    a3c: &A3cConfig,
    config: &ActorConfig,
    counters: Arc<ActorCounters>,
    shutdown: &CancellationToken,
) -> Result<ActorReport, ActorError> {
    if config.games.is_empty() {
        return Err(ActorError::Config("no game server addresses".into()));
    }
    if config.workers == 0 {
        return Err(ActorError::Config("workers must be at least 1".into()));
    }
    if config.action_repeat == 0 {
        return Err(ActorError::Config(
            "action_repeat must be at least 1".into(),
        ));
    }
    if !rally_bus::is_key_chunk(&config.name) {
        return Err(ActorError::Config(format!(
            "actor name {:?} is not one key chunk",
            config.name
        )));
    }
    // Each worker is one intra-op thread: the workers are the parallelism (process-wide in tch).
    tch::set_num_threads(1);

    let latest = Arc::new(LatestWeights::default());
    let expected_model = model_cfg.id();
    let subscribed = latest.clone();
    let weights_key = keys.weights();
    let model_for_sub = expected_model.clone();
    let pump_counters = counters.clone();
    let _weights_sub = session
        .declare_subscriber(&weights_key)
        .with(RingChannel::new(1))
        .wait()
        .map_err(|err| zenoh_error("declare_subscriber", &weights_key, err))?;
    // The ring of 1 keeps only the newest sample; a small thread moves it into the slot so that
    // decoding never blocks zenoh's network threads.
    let weights_pump = {
        let shutdown = shutdown.clone();
        let subscriber = _weights_sub;
        std::thread::Builder::new()
            .name("weights".into())
            .spawn(move || {
                while !shutdown.is_cancelled() {
                    match subscriber.recv_timeout(Duration::from_millis(100)) {
                        Ok(Some(sample)) => {
                            let bytes = sample.payload().to_bytes();
                            if let Some(weights) = decode_weights(&bytes, &model_for_sub) {
                                pump_counters.record_weights_latency(weights.published_unix_ns);
                                subscribed.publish(weights);
                            }
                        }
                        Ok(None) => {}
                        Err(_) => break,
                    }
                }
            })
            .map_err(|err| ActorError::Config(format!("cannot start a thread: {err}")))?
    };

    let _token = session
        .liveliness()
        .declare_token(keys.alive_actor(&config.name))
        .wait()
        .map_err(|err| {
            zenoh_error(
                "declare liveliness token",
                &keys.alive_actor(&config.name),
                err,
            )
        })?;

    let mut handles = Vec::with_capacity(config.workers);
    for index in 0..config.workers {
        let worker = worker::Worker {
            index: index as u32,
            game_addr: config.games[index % config.games.len()].clone(),
            session: session.clone(),
            keys: keys.clone(),
            model_cfg: model_cfg.clone(),
            a3c: a3c.clone(),
            config: config.clone(),
            latest: latest.clone(),
            counters: counters.clone(),
            shutdown: shutdown.clone(),
        };
        let handle = std::thread::Builder::new()
            .name(format!("worker-{index}"))
            .spawn(move || worker.run())
            .map_err(|err| ActorError::Worker {
                worker: index,
                reason: format!("cannot start its thread: {err}"),
            })?;
        handles.push(handle);
    }
    tracing::info!(
        actor = config.name,
        workers = config.workers,
        model = expected_model,
        "actor started"
    );

    // Ask for the latest weights until some arrive (a learner may start after us).
    let mut last_query: Option<Instant> = None;
    while !shutdown.is_cancelled() {
        if latest.get().is_none()
            && last_query.is_none_or(|at| at.elapsed() > Duration::from_secs(2))
        {
            last_query = Some(Instant::now());
            match query_latest_weights(session, keys, Duration::from_secs(1)) {
                Ok(Some(bytes)) => {
                    if let Some(weights) = decode_weights(&bytes, &expected_model) {
                        latest.offer(weights);
                    }
                }
                Ok(None) => tracing::info!("waiting for the learner's weights"),
                Err(err) => tracing::warn!("weights query failed: {err}"),
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }

    let mut first_error = None;
    for (index, handle) in handles.into_iter().enumerate() {
        let outcome = match handle.join() {
            Ok(Ok(())) => continue,
            Ok(Err(err)) => err.to_string(),
            Err(_) => "panicked".to_string(),
        };
        tracing::error!(worker = index, "worker ended: {outcome}");
        first_error.get_or_insert(ActorError::Worker {
            worker: index,
            reason: outcome,
        });
    }
    let _ = weights_pump.join();
    if let Some(err) = first_error {
        return Err(err);
    }
    Ok(ActorReport {
        env_steps: counters.env_steps.load(Ordering::Relaxed),
        gradients_sent: counters.gradients_sent.load(Ordering::Relaxed),
        runs: counters.runs.load(Ordering::Relaxed),
        game_reconnects: counters.game_reconnects.load(Ordering::Relaxed),
    })
}

/// Decodes weights for `model`; logs and skips anything else.
fn decode_weights(bytes: &[u8], model: &str) -> Option<Weights> {
    match Weights::decode(bytes) {
        Ok(weights) if weights.model == model => Some(weights),
        Ok(weights) => {
            tracing::warn!(
                "ignoring weights for model {:?} (this actor runs {model:?})",
                weights.model
            );
            None
        }
        Err(err) => {
            tracing::warn!("undecodable weights: {err}");
            None
        }
    }
}

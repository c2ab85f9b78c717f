//! The learner's loop: one OS thread owns the network; zenoh hands it raw gradient bytes.

use crate::metrics::MetricsWriter;
use crate::runs::TrainingRuns;
use crate::trainer::{self, ApplyError, Trainer};
use crate::validate::{check_finite, DropLog, DropReason};
use crate::{LearnerConfig, LearnerError};
use prost::Message;
use rally_agent::{ModelConfig, RmsPropConfig};
use rally_bus::zenoh::handlers::FifoChannel;
use rally_bus::zenoh::sample::SampleKind;
use rally_bus::zenoh::Wait;
use rally_bus::{put_lossy, put_reliable, zenoh_error, DrivingFigures, Gradients, Keys, RunStats};
use rally_bus::{Session, Status};
use std::collections::{BTreeSet, VecDeque};
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio_util::sync::CancellationToken;

/// What a learner did, returned when it stops.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnerReport {
    pub version: u64,
    pub env_steps: u64,
    pub updates_applied: u64,
    pub gradients_received: u64,
    pub dropped: std::collections::BTreeMap<String, u64>,
    /// The checkpoint written on shutdown.
    pub checkpoint: Option<std::path::PathBuf>,
}

/// Runs the learner until `shutdown` is cancelled, on the calling thread (which then owns the
/// network: call it from a dedicated OS thread). Resumes from the newest checkpoint in
/// `run_dir` if there is one, and writes a last checkpoint before returning.
pub fn run(
    session: &Session,
    keys: &Keys,
    model_cfg: &ModelConfig,
    optim_cfg: &RmsPropConfig,
    config: &LearnerConfig,
    run_dir: &Path,
    shutdown: &CancellationToken,
) -> Result<LearnerReport, LearnerError> {
    let mut trainer = match trainer::latest_checkpoint(run_dir) {
        Some((_, path)) => {
            let trainer = Trainer::resume(model_cfg, optim_cfg, &path).map_err(|source| {
                LearnerError::Checkpoint {
                    path: path.clone(),
                    reason: source.to_string(),
                }
            })?;
            tracing::info!(
                version = trainer.version(),
                env_steps = trainer.env_steps(),
                "resumed from {}",
                path.display()
            );
            trainer
        }
        None => {
            tch::manual_seed(config.seed as i64);
            Trainer::new(model_cfg, optim_cfg).map_err(LearnerError::Agent)?
        }
    };
    tracing::info!(
        model = trainer.model_id(),
        run = keys.prefix(),
        "learner starting"
    );

    // The newest encoded weights, shared with the queryable that answers late joiners.
    let latest_weights: Arc<Mutex<Vec<u8>>> = Arc::new(Mutex::new(Vec::new()));
    let queryable_weights = latest_weights.clone();
    let weights_key = keys.weights();
    let _queryable = session
        .declare_queryable(&weights_key)
        .callback(move |query| {
            let payload = queryable_weights
                .lock()
                .map(|w| w.clone())
                .unwrap_or_default();
            if payload.is_empty() {
                return;
            }
            if let Err(err) = query.reply(query.key_expr().clone(), payload).wait() {
                tracing::warn!("cannot answer a weights query: {err}");
            }
        })
        .wait()
        .map_err(|err| zenoh_error("declare_queryable", &weights_key, err))?;

    let actors_alive: Arc<Mutex<BTreeSet<String>>> = Arc::default();
    let alive_keys = keys.clone();
    let alive_set = actors_alive.clone();
    let _alive_sub = session
        .liveliness()
        .declare_subscriber(keys.all_alive_actors())
        .history(true)
        .callback(move |sample| {
            let Some(actor) = alive_keys.actor_of_alive_key(sample.key_expr().as_str()) else {
                return;
            };
            let Ok(mut set) = alive_set.lock() else {
                return;
            };
            match sample.kind() {
                SampleKind::Put => {
                    if set.insert(actor.clone()) {
                        tracing::info!("actor {actor} joined");
                    }
                }
                SampleKind::Delete => {
                    if set.remove(&actor) {
                        tracing::info!("actor {actor} left");
                    }
                }
            }
        })
        .wait()
        .map_err(|err| {
            zenoh_error(
                "declare liveliness subscriber",
                &keys.all_alive_actors(),
                err,
            )
        })?;

    let recent_runs: Arc<Mutex<RecentRuns>> =
        Arc::new(Mutex::new(RecentRuns::new(config.stats_window.max(1))));
    let stats_runs = recent_runs.clone();
    let _stats_sub = session
        .declare_subscriber(keys.all_stats())
        .callback(move |sample| {
            let bytes = sample.payload().to_bytes();
            match RunStats::decode(bytes.as_ref()) {
                Ok(run) => {
                    if let Ok(mut runs) = stats_runs.lock() {
                        runs.push(run);
                    }
                }
                Err(err) => {
                    tracing::debug!("undecodable run stats on {}: {err}", sample.key_expr())
                }
            }
        })
        .wait()
        .map_err(|err| zenoh_error("declare_subscriber", &keys.all_stats(), err))?;

    // A bounded FIFO: when the model thread falls behind, zenoh stops reading from the network,
    // and Block congestion control makes the actors wait rather than drop gradients.
    let grads_sub = session
        .declare_subscriber(keys.all_grads())
        .with(FifoChannel::new(config.gradient_queue.max(1)))
        .wait()
        .map_err(|err| zenoh_error("declare_subscriber", &keys.all_grads(), err))?;

    let _token = session
        .liveliness()
        .declare_token(keys.alive_learner())
        .wait()
        .map_err(|err| zenoh_error("declare liveliness token", &keys.alive_learner(), err))?;

    let io_error = |source| LearnerError::Io {
        path: run_dir.to_path_buf(),
        source,
    };
    let mut metrics = MetricsWriter::open(run_dir).map_err(io_error)?;
    let mut training_runs = TrainingRuns::open(run_dir).map_err(io_error)?;

    let mut drops = DropLog::new(Duration::from_secs(5));
    let started = Instant::now();
    let mut window = Window::new(trainer.version(), trainer.env_steps());
    let mut updates_applied = 0u64;
    let mut gradients_received = 0u64;
    let mut applied_by_worker = std::collections::BTreeMap::<String, u64>::new();
    let mut published_version = None;
    let mut last_weights_put = Instant::now() - Duration::from_secs(3600);
    let mut last_status = Instant::now();
    let mut last_checkpoint = Instant::now();
    let weights_interval = Duration::from_millis(config.weights_interval_ms);
    let status_interval = Duration::from_millis(config.status_interval_ms.max(1));
    let checkpoint_interval = Duration::from_secs_f64(config.checkpoint_minutes.max(0.0) * 60.0);
    let poll = Duration::from_millis(20).min(weights_interval.max(Duration::from_millis(1)));

    while !shutdown.is_cancelled() {
        let sample = grads_sub
            .recv_timeout(poll)
            .map_err(|err| zenoh_error("receive", &keys.all_grads(), err))?;
        if config.anneal_minutes > 0.0 {
            let spent = started.elapsed().as_secs_f64() / (config.anneal_minutes * 60.0);
            trainer.set_lr_scale(1.0 - spent);
        }
        if let Some(sample) = sample {
            gradients_received += 1;
            let bytes = sample.payload().to_bytes();
            window.bytes += bytes.len() as u64;
            let source = sample.key_expr().as_str();
            match handle_gradients(&mut trainer, bytes.as_ref(), config.max_staleness) {
                Ok(staleness) => {
                    updates_applied += 1;
                    let worker = keys.worker_of_grads_key(source).unwrap_or(source);
                    *applied_by_worker.entry(worker.to_string()).or_default() += 1;
                    window.staleness_sum += staleness;
                    window.applied += 1;
                }
                Err((reason, detail)) => drops.record(reason, source, &detail),
            }
        }

        if published_version != Some(trainer.version())
            && last_weights_put.elapsed() >= weights_interval
        {
            publish_weights(session, keys, &trainer, &latest_weights)?;
            published_version = Some(trainer.version());
            last_weights_put = Instant::now();
        }

        if last_status.elapsed() >= status_interval {
            let status = window.status(&trainer, &drops, &actors_alive, &recent_runs, started);
            window = Window::new(trainer.version(), trainer.env_steps());
            let status = Status {
                updates_applied,
                gradients_received,
                applied_by_worker: applied_by_worker.clone(),
                ..status
            };
            if let Err(err) = put_lossy(session, &keys.status(), status.to_json()) {
                tracing::warn!("cannot publish the status: {err}");
            }
            let finished = recent_runs
                .lock()
                .map(|mut runs| std::mem::take(&mut runs.pending))
                .unwrap_or_default();
            for run in &finished {
                let recorded =
                    training_runs.record(run, status.uptime_s, status.version, status.env_steps);
                if let Err(err) = recorded {
                    tracing::warn!("cannot write runs.csv: {err}");
                }
            }
            if let Err(err) = training_runs.flush() {
                tracing::warn!("cannot write runs.csv: {err}");
            }
            if let Err(err) = metrics.write(&status, &training_runs) {
                tracing::warn!("cannot write metrics: {err}");
            }
            last_status = Instant::now();
        }

        if !checkpoint_interval.is_zero() && last_checkpoint.elapsed() >= checkpoint_interval {
            save_checkpoint(&trainer, run_dir, config.keep_checkpoints)?;
            last_checkpoint = Instant::now();
        }
    }

    let checkpoint = save_checkpoint(&trainer, run_dir, config.keep_checkpoints)?;
    // The final weights go out so actors and a restarted learner agree on where we stopped.
    publish_weights(session, keys, &trainer, &latest_weights)?;
    tracing::info!(
        version = trainer.version(),
        updates_applied,
        "learner stopped; checkpoint {}",
        checkpoint.display()
    );
    Ok(LearnerReport {
        version: trainer.version(),
        env_steps: trainer.env_steps(),
        updates_applied,
        gradients_received,
        dropped: drops.counts(),
        checkpoint: Some(checkpoint),
    })
}

/// Validates and applies one message; returns its staleness, or why it was dropped.
fn handle_gradients(
    trainer: &mut Trainer,
    bytes: &[u8],
    max_staleness: u64,
) -> Result<u64, (DropReason, String)> {
    let grads = Gradients::decode(bytes).map_err(|err| (DropReason::Malformed, err.to_string()))?;
    if grads.model != trainer.model_id() {
        return Err((
            DropReason::WrongModel,
            format!(
                "model {:?}, learner has {:?}",
                grads.model,
                trainer.model_id()
            ),
        ));
    }
    let version = trainer.version();
    if grads.base_version > version {
        return Err((
            DropReason::FutureVersion,
            format!("base version {} ahead of {version}", grads.base_version),
        ));
    }
    let staleness = version - grads.base_version;
    if staleness > max_staleness {
        return Err((
            DropReason::Stale,
            format!("staleness {staleness} > {max_staleness}"),
        ));
    }
    check_finite(&grads).map_err(|detail| (DropReason::NonFinite, detail))?;
    trainer.apply(&grads).map_err(|err| match err {
        ApplyError::Mismatch(err) => (DropReason::Mismatch, err.to_string()),
        ApplyError::Optimizer(err) => (DropReason::ApplyFailed, err.to_string()),
    })?;
    Ok(staleness)
}

fn publish_weights(
    session: &Session,
    keys: &Keys,
    trainer: &Trainer,
    latest: &Mutex<Vec<u8>>,
) -> Result<(), LearnerError> {
    let mut weights = trainer.weights();
    weights.published_unix_ns = unix_ns();
    let bytes = weights.encode_to_vec();
    if let Ok(mut slot) = latest.lock() {
        slot.clone_from(&bytes);
    }
    put_reliable(session, &keys.weights(), bytes)?;
    Ok(())
}

/// Now as Unix time in ns (0 if the clock is before 1970).
fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

fn save_checkpoint(
    trainer: &Trainer,
    run_dir: &Path,
    keep: usize,
) -> Result<std::path::PathBuf, LearnerError> {
    let path = trainer::checkpoint_path(run_dir, trainer.version());
    let dir = trainer::checkpoint_dir(run_dir);
    std::fs::create_dir_all(&dir).map_err(|source| LearnerError::Io {
        path: dir.clone(),
        source,
    })?;
    trainer
        .save(&path)
        .map_err(|source| LearnerError::Checkpoint {
            path: path.clone(),
            reason: source.to_string(),
        })?;
    if let Err(err) = trainer::prune_checkpoints(run_dir, keep.max(1)) {
        tracing::warn!("cannot prune old checkpoints in {}: {err}", dir.display());
    }
    tracing::debug!("checkpoint {}", path.display());
    Ok(path)
}

/// The last finished runs reported on the bus.
struct RecentRuns {
    runs: VecDeque<RunStats>,
    /// Runs not yet written to runs.csv.
    pending: Vec<RunStats>,
    capacity: usize,
    total: u64,
}

impl RecentRuns {
    fn new(capacity: usize) -> RecentRuns {
        RecentRuns {
            runs: VecDeque::with_capacity(capacity),
            pending: Vec::new(),
            capacity,
            total: 0,
        }
    }

    fn push(&mut self, run: RunStats) {
        if self.runs.len() == self.capacity {
            self.runs.pop_front();
        }
        self.runs.push_back(run.clone());
        self.pending.push(run);
        self.total += 1;
    }

    fn figures(&self) -> DrivingFigures {
        DrivingFigures::from_runs(&self.runs, self.total)
    }
}

/// Counters over one status interval.
struct Window {
    started: Instant,
    version: u64,
    env_steps: u64,
    applied: u64,
    staleness_sum: u64,
    bytes: u64,
}

impl Window {
    fn new(version: u64, env_steps: u64) -> Window {
        Window {
            started: Instant::now(),
            version,
            env_steps,
            applied: 0,
            staleness_sum: 0,
            bytes: 0,
        }
    }

    fn status(
        &self,
        trainer: &Trainer,
        drops: &DropLog,
        actors_alive: &Mutex<BTreeSet<String>>,
        recent_runs: &Mutex<RecentRuns>,
        started: Instant,
    ) -> Status {
        let seconds = self.started.elapsed().as_secs_f64().max(1e-9);
        let per_update = |total: u64| {
            if self.applied == 0 {
                0.0
            } else {
                total as f64 / self.applied as f64
            }
        };
        Status {
            version: trainer.version(),
            model: trainer.model_id().to_string(),
            env_steps: trainer.env_steps(),
            updates_per_s: (trainer.version() - self.version) as f64 / seconds,
            env_steps_per_s: (trainer.env_steps() - self.env_steps) as f64 / seconds,
            bytes_per_update: per_update(self.bytes),
            mean_staleness: per_update(self.staleness_sum),
            actors_alive: actors_alive
                .lock()
                .map(|set| set.iter().cloned().collect())
                .unwrap_or_default(),
            dropped: drops.counts(),
            recent: recent_runs
                .lock()
                .map(|runs| runs.figures())
                .unwrap_or_default(),
            uptime_s: started.elapsed().as_secs_f64(),
            ..Status::default()
        }
    }
}

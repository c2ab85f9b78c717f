//! The learner's loop: one OS thread owns the network; zenoh hands it raw gradient bytes.
//!
//! [`run`] resumes or creates the trainer, declares the bus side ([`Listeners`]), then turns
//! the [`Learner`] one step at a time until the shutdown token is cancelled, and finishes with a
//! last checkpoint and the last weights.

use crate::checkpoints;
use crate::gradients;
use crate::kl_control::KlControl;
use crate::listeners::Listeners;
use crate::metrics::MetricsWriter;
use crate::progress::{StepRate, Totals, Window};
use crate::publisher::WeightsPublisher;
use crate::runs::TrainingRuns;
use crate::sequences::Sequences;
use crate::trainer::Trainer;
use crate::validate::DropReason;
use crate::{LearnerConfig, LearnerError};
use prost::Message;
use rally_agent::{ModelConfig, RmsPropConfig};
use rally_bus::zenoh::sample::Sample;
use rally_bus::{
    put_lossy, put_urgent, zenoh_error, DropLog, GradientsAck, Incarnation, Keys, Session, Status,
};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use tokio_util::sync::CancellationToken;

/// How long a worker stays in the status's `following_other_incarnation` after its last
/// gradient of another incarnation.
const FOLLOWING_OTHER_FOR: Duration = Duration::from_secs(30);

/// What a learner did, returned when it stops.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnerReport {
    pub version: u64,
    pub env_steps: u64,
    pub updates_applied: u64,
    pub gradients_received: u64,
    pub dropped: BTreeMap<String, u64>,
    /// The checkpoint written on shutdown.
    pub checkpoint: Option<PathBuf>,
    /// This process's incarnation (in its weights and status).
    pub incarnation: Incarnation,
    /// Whether it stopped because the run's budget was spent (`stop_at_budget`), not because
    /// it was told to.
    pub budget_spent: bool,
}

/// Runs the learner until `shutdown` is cancelled, on the calling thread (which then owns the
/// network: call it from a dedicated OS thread). Resumes from the newest readable checkpoint in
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
    let device = config.device.resolve().map_err(LearnerError::Agent)?;
    tracing::info!(device = ?device, "the learner's network runs on {device:?}");
    let trainer = match checkpoints::resume_newest(model_cfg, optim_cfg, device, run_dir)? {
        Some(trainer) => trainer,
        None => {
            tch::manual_seed(config.seed as i64);
            Trainer::new(model_cfg, optim_cfg, device).map_err(LearnerError::Agent)?
        }
    };
    let mut learner = Learner::start(session, keys, trainer, config, run_dir)?;
    let mut budget_spent = false;
    while !shutdown.is_cancelled() && !budget_spent {
        learner.step()?;
        budget_spent = config.stop_at_budget && learner.budget_spent();
    }
    if budget_spent {
        tracing::info!("the run's budget is spent");
    }
    learner.finish(budget_spent)
}

/// The learner between start and shutdown.
struct Learner<'a> {
    session: &'a Session,
    keys: &'a Keys,
    config: &'a LearnerConfig,
    run_dir: &'a Path,
    incarnation: Incarnation,
    trainer: Trainer,
    listeners: Listeners,
    weights: WeightsPublisher,
    records: Records,
    drops: DropLog<DropReason>,
    sequences: Sequences,
    totals: Totals,
    window: Window,
    step_rate: StepRate,
    /// Workers whose latest gradients were of another incarnation: which, and when the last
    /// came (the status's `following_other_incarnation`).
    following_other: BTreeMap<String, (u64, Instant)>,
    started: Instant,
    /// Training time of the run's earlier sessions (from the checkpoint resumed), ms.
    earlier_train_ms: u64,
    last_status: Instant,
    /// The learning rate's scale from the workers' probes (off unless `kl_target` is set).
    kl_control: KlControl,
    last_checkpoint: (Instant, u64),
    poll: Duration,
}

impl<'a> Learner<'a> {
    fn start(
        session: &'a Session,
        keys: &'a Keys,
        trainer: Trainer,
        config: &'a LearnerConfig,
        run_dir: &'a Path,
    ) -> Result<Learner<'a>, LearnerError> {
        let incarnation = Incarnation::draw();
        let weights_interval = Duration::from_millis(config.weights_interval_ms);
        let weights = WeightsPublisher::new(
            keys,
            incarnation,
            weights_interval,
            config.weights_dtype.to_proto(),
            &trainer,
        );
        let listeners = Listeners::declare(session, keys, config, incarnation, weights.latest())?;
        let records = Records::open(run_dir)?;
        tracing::info!(
            model = trainer.model_id(),
            run = keys.prefix(),
            version = trainer.version(),
            %incarnation,
            "learner starting"
        );
        Ok(Learner {
            session,
            keys,
            config,
            run_dir,
            incarnation,
            window: Window::new(&trainer),
            step_rate: StepRate::new(Instant::now(), trainer.env_steps()),
            last_checkpoint: (Instant::now(), trainer.version()),
            earlier_train_ms: trainer.train_ms(),
            trainer,
            listeners,
            weights,
            records,
            drops: DropLog::new("gradients", Duration::from_secs(5)),
            sequences: Sequences::default(),
            totals: Totals::default(),
            following_other: BTreeMap::new(),
            started: Instant::now(),
            last_status: Instant::now(),
            kl_control: KlControl::new(config.kl_target),
            poll: Duration::from_millis(20).min(weights_interval.max(Duration::from_millis(1))),
        })
    }

    /// Takes at most one gradient message (waiting up to the poll interval), then does what is
    /// due: weights, status, checkpoint.
    fn step(&mut self) -> Result<(), LearnerError> {
        let sample = self
            .listeners
            .grads
            .recv_timeout(self.poll)
            .map_err(|err| zenoh_error("receive", &self.keys.all_grads(), err))?;
        self.anneal();
        if let Some(sample) = sample {
            let taking = Instant::now();
            self.take_gradients(&sample);
            crate::timing::record(crate::timing::Span::Update, taking);
        }
        self.weights.publish_if_due(self.session, &self.trainer)?;
        if self.last_status.elapsed()
            >= Duration::from_millis(self.config.status_interval_ms.max(1))
        {
            self.publish_status();
        }
        self.checkpoint_if_due()
    }

    /// Time-based learning-rate annealing over `anneal_minutes` of training, times the KL
    /// control's scale.
    fn anneal(&mut self) {
        let mut scale = self.kl_control.scale();
        if self.config.anneal_minutes > 0.0 {
            let spent = self.train_seconds() / (self.config.anneal_minutes * 60.0);
            scale *= self.trainer.lr_schedule().factor(spent);
        }
        self.trainer.set_lr_scale(scale);
    }

    /// Whether the budget the learning rate is annealed over (`anneal_minutes` of training,
    /// the optimizer's `anneal_env_steps`) is spent; never without one.
    fn budget_spent(&self) -> bool {
        let minutes = self.config.anneal_minutes;
        let steps = self.trainer.step_budget();
        (minutes > 0.0 && self.train_seconds() >= minutes * 60.0)
            || (steps > 0 && self.trainer.env_steps() >= steps)
    }

    /// Seconds trained over the run's sessions: this one's and those before a resume.
    fn train_seconds(&self) -> f64 {
        self.earlier_train_ms as f64 / 1000.0 + self.started.elapsed().as_secs_f64()
    }

    fn take_gradients(&mut self, sample: &Sample) {
        self.totals.gradients_received += 1;
        let bytes = sample.payload().to_bytes();
        self.window.bytes += bytes.len() as u64;
        let source = sample.key_expr().as_str();
        let worker = self.keys.worker_of_grads_key(source).unwrap_or(source);
        let result = gradients::check_and_apply(
            &mut self.trainer,
            self.incarnation,
            bytes.as_ref(),
            self.config.max_staleness,
        );
        let sequence = match &result {
            Ok(applied) => applied.message.sequence,
            Err(dropped) => dropped.sequence,
        };
        let missing = self.sequences.record(worker, sequence);
        if missing > 0 {
            tracing::warn!(
                "{missing} gradients messages of {worker} never came (before its message {sequence})"
            );
        }
        self.acknowledge(source, sequence);
        match result {
            Ok(applied) => {
                self.following_other.remove(worker);
                self.totals.updates_applied += 1;
                *self
                    .totals
                    .applied_by_worker
                    .entry(worker.to_string())
                    .or_default() += 1;
                self.window.applied(worker, &applied);
            }
            Err(dropped) => {
                if matches!(
                    dropped.reason,
                    DropReason::OtherIncarnation | DropReason::Stale
                ) {
                    // The sender has not seen our weights, or not the newest: put them again.
                    // Once an interval at most, and a put of its own only when no update
                    // changed them since (else every sender stalls on one missed push).
                    self.weights.want();
                }
                if dropped.reason == DropReason::OtherIncarnation {
                    let first = self
                        .following_other
                        .insert(worker.to_string(), (dropped.incarnation, Instant::now()))
                        .is_none_or(|(before, _)| before != dropped.incarnation);
                    if first {
                        tracing::warn!(
                            "{worker} follows learner incarnation {:016x}, not this one ({}): \
                             its gradients are dropped until it takes this learner's weights",
                            dropped.incarnation,
                            self.incarnation
                        );
                    }
                }
                self.drops.record(dropped.reason, source, &dropped.detail);
            }
        }
    }

    /// The receipt for message `sequence` on `grads_key`: the sender's credit to send another
    /// (actor/src/credit.rs). Messages without a sequence, or from keys not of this run, get
    /// none.
    fn acknowledge(&self, grads_key: &str, sequence: u64) {
        let Some(key) = self.keys.ack_for_grads_key(grads_key) else {
            return;
        };
        if sequence == 0 {
            return;
        }
        let ack = GradientsAck {
            sequence,
            incarnation: self.incarnation.id,
            version: self.trainer.version(),
        };
        if let Err(err) = put_urgent(self.session, &key, ack.encode_to_vec()) {
            tracing::warn!("cannot put the receipt on {key}: {err}");
        }
    }

    fn status(&self) -> Status {
        let rates = self.window.rates(&self.trainer);
        Status {
            version: self.trainer.version(),
            model: self.trainer.model_id().to_string(),
            incarnation: self.incarnation.to_string(),
            started_unix_ns: self.incarnation.started_unix_ns,
            updates_applied: self.totals.updates_applied,
            gradients_received: self.totals.gradients_received,
            env_steps: self.trainer.env_steps(),
            updates_per_s: rates.updates_per_s,
            env_steps_per_s: self.step_rate.per_second(),
            bytes_per_update: rates.bytes_per_update,
            mean_staleness: rates.mean_staleness,
            actors_alive: self
                .listeners
                .actors_alive
                .lock()
                .map(|set| set.iter().cloned().collect())
                .unwrap_or_default(),
            applied_by_worker: self.totals.applied_by_worker.clone(),
            dropped: self.drops.counts(),
            recent: self
                .listeners
                .recent_runs
                .lock()
                .map(|runs| runs.figures())
                .unwrap_or_default(),
            by_stage: self
                .listeners
                .recent_runs
                .lock()
                .map(|runs| runs.figures_by_stage())
                .unwrap_or_default(),
            uptime_s: self.train_seconds(),
            learning: self.window.learning(self.trainer.action_classes()),
            learning_rate: self.trainer.learning_rate(),
            max_staleness: rates.max_staleness,
            learning_by_worker: self.window.by_worker(self.trainer.action_classes()),
            sequences_by_worker: self.sequences.by_worker().clone(),
            gradients_missing: self.sequences.missing(),
            update_norm_mean: rates.update_norm_mean,
            update_norm_max: rates.update_norm_max,
            update_capped_share: rates.update_capped_share,
            following_other_incarnation: self
                .following_other
                .iter()
                .map(|(worker, (id, _))| (worker.clone(), format!("{id:016x}")))
                .collect(),
            other_learners_alive: self
                .listeners
                .learners_alive
                .ids()
                .into_iter()
                .filter(|&id| id != self.incarnation.id)
                .map(|id| format!("{id:016x}"))
                .collect(),
        }
    }

    /// The status on the bus, and the run folder's records of the interval.
    fn publish_status(&mut self) {
        // A worker that went quiet (its actor stopped) follows nobody any more.
        self.following_other
            .retain(|_, (_, last)| last.elapsed() < FOLLOWING_OTHER_FOR);
        self.step_rate
            .sample(Instant::now(), self.trainer.env_steps());
        let status = self.status();
        self.kl_control
            .observe(status.learning.as_ref().and_then(|l| l.probe_kl_mean));
        let window = std::mem::replace(&mut self.window, Window::new(&self.trainer));
        if let Err(err) = put_lossy(self.session, &self.keys.status(), status.to_json()) {
            tracing::warn!("cannot publish the status: {err}");
        }
        let finished = self
            .listeners
            .recent_runs
            .lock()
            .map(|mut runs| runs.take_pending())
            .unwrap_or_default();
        self.records.write(&status, &finished, &window.stalenesses);
        self.last_status = Instant::now();
    }

    /// A checkpoint every `checkpoint_minutes`, when the version moved since the last one.
    fn checkpoint_if_due(&mut self) -> Result<(), LearnerError> {
        let interval = Duration::from_secs_f64(self.config.checkpoint_minutes.max(0.0) * 60.0);
        let (at, version) = self.last_checkpoint;
        if interval.is_zero() || at.elapsed() < interval {
            return Ok(());
        }
        if version != self.trainer.version() {
            self.checkpoint()?;
        }
        self.last_checkpoint = (Instant::now(), self.trainer.version());
        Ok(())
    }

    fn checkpoint(&mut self) -> Result<PathBuf, LearnerError> {
        self.trainer
            .set_train_ms((self.train_seconds() * 1000.0) as u64);
        let saved = checkpoints::save(&self.trainer, self.run_dir, self.config.keep_checkpoints)?;
        tracing::info!(
            version = saved.version,
            bytes = saved.bytes,
            ms = saved.took.as_secs_f64() * 1e3,
            "checkpoint {}",
            saved.path.display()
        );
        Ok(saved.path)
    }

    /// The last checkpoint and, after it, the last weights, so actors and a restarted learner
    /// agree on where this one stopped.
    fn finish(mut self, budget_spent: bool) -> Result<LearnerReport, LearnerError> {
        // A last status, so the runs finished since the previous one reach runs.csv and the
        // metrics end where training did (a short budget may end within one interval).
        self.publish_status();
        let checkpoint = self.checkpoint()?;
        self.weights.publish_last(self.session, &self.trainer)?;
        tracing::info!(
            version = self.trainer.version(),
            updates_applied = self.totals.updates_applied,
            "learner stopped; checkpoint {}",
            checkpoint.display()
        );
        Ok(LearnerReport {
            version: self.trainer.version(),
            env_steps: self.trainer.env_steps(),
            updates_applied: self.totals.updates_applied,
            gradients_received: self.totals.gradients_received,
            dropped: self.drops.counts(),
            checkpoint: Some(checkpoint),
            incarnation: self.incarnation,
            budget_spent,
        })
    }
}

/// The run folder's records of training: runs.csv and the metrics rows (their formats are
/// runs.rs's and metrics.rs's; this is only where the learner hands them what it saw).
struct Records {
    runs: TrainingRuns,
    metrics: MetricsWriter,
}

impl Records {
    fn open(run_dir: &Path) -> Result<Records, LearnerError> {
        let io_error = |source| LearnerError::Io {
            path: run_dir.to_path_buf(),
            source,
        };
        Ok(Records {
            metrics: MetricsWriter::open(run_dir).map_err(io_error)?,
            runs: TrainingRuns::open(run_dir).map_err(io_error)?,
        })
    }

    /// One status interval: the runs that finished in it, then the metrics row (with the
    /// staleness of each gradient applied in it, for TensorBoard's histogram).
    fn write(&mut self, status: &Status, finished: &[rally_bus::RunStats], stalenesses: &[u64]) {
        for run in finished {
            let recorded = self
                .runs
                .record(run, status.uptime_s, status.version, status.env_steps);
            if let Err(err) = recorded {
                tracing::warn!("cannot write runs.csv: {err}");
            }
        }
        if let Err(err) = self.runs.flush() {
            tracing::warn!("cannot write runs.csv: {err}");
        }
        if let Err(err) = self.metrics.write(status, &self.runs, stalenesses) {
            tracing::warn!("cannot write metrics: {err}");
        }
    }
}

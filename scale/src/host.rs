//! A simulated actor host: W worker threads that put real-sized gradients messages of the
//! current network at a set rate, tagged like an actor's (the newest weights version and
//! incarnation the host received, a sequence per worker), each waiting for the learner's
//! receipts as a worker does (at most `in_flight` on their way). No network compute: the
//! tensors are one fixed message made once by the actors' encoder.
//!
//! With `reduce`, the host sums its workers' messages into one per round
//! ([`rally_agent::reduce::GradientSum`]) and only that one goes on the bus, on the key of
//! worker 0: the learner applies one update per host and round.

use crate::{ScaleError, WeightsHeader};
use prost::Message;
use rally_agent::reduce::GradientSum;
use rally_bus::zenoh::pubsub::Subscriber;
use rally_bus::zenoh::Wait;
use rally_bus::{put_reliable, zenoh_error, Dtype, Gradients, GradientsAck, Keys, Session};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long a sender waits for a receipt before it sends anyway (the actors' patience).
const PATIENCE: Duration = Duration::from_secs(10);

/// How long without a weights push, while receipts name a newer version, before a host asks.
const MISSED_PUSHES: Duration = Duration::from_secs(1);

/// What every host of a case does.
#[derive(Debug, Clone, PartialEq)]
pub struct HostConfig {
    pub workers: u32,
    /// Messages per second per worker; 0: as fast as the receipts allow.
    pub rate_per_worker: f64,
    /// Messages on their way without a receipt, per sender (the actors' `gradients_in_flight`).
    pub in_flight: u64,
    /// Sum the workers' messages into one per round before the bus.
    pub reduce: bool,
}

/// What one host counted.
#[derive(Debug, Default)]
pub struct HostCounters {
    /// Messages put on the bus, and their bytes.
    pub sent: AtomicU64,
    pub sent_bytes: AtomicU64,
    /// Weights publications received, and their bytes.
    pub weights: AtomicU64,
    pub weights_bytes: AtomicU64,
    /// Worker messages summed by the reducer, and the time it took (ns).
    pub reduced: AtomicU64,
    pub reduce_ns: AtomicU64,
}

struct Shared {
    stop: AtomicBool,
    /// (incarnation, version) of the newest weights received.
    latest: Mutex<Option<(u64, u64)>>,
    /// The highest sequence acknowledged, per sender.
    acked: Mutex<BTreeMap<u32, u64>>,
    acked_changed: Condvar,
    counters: HostCounters,
    /// The last sequence each sender put.
    last_sent: Mutex<BTreeMap<u32, u64>>,
    /// The newest learner version a receipt named, and when weights were last pushed here.
    acked_version: AtomicU64,
    last_push: Mutex<Instant>,
}

impl Shared {
    /// Waits up to 50 ms for a receipt.
    fn wait_for_receipt<'a>(
        &self,
        acked: MutexGuard<'a, BTreeMap<u32, u64>>,
    ) -> MutexGuard<'a, BTreeMap<u32, u64>> {
        self.acked_changed
            .wait_timeout(acked, Duration::from_millis(50))
            .map(|(guard, _)| guard)
            .unwrap_or_else(|p| p.into_inner().0)
    }
}

/// A running host.
pub struct Host {
    pub name: String,
    shared: Arc<Shared>,
    threads: Vec<JoinHandle<()>>,
    _weights: Subscriber<()>,
    _acks: Subscriber<()>,
    session: Session,
}

impl Host {
    /// Opens nothing itself: `session` is the host's own (one per simulated machine).
    pub fn start(
        session: Session,
        keys: &Keys,
        name: &str,
        config: &HostConfig,
        template: Arc<Gradients>,
    ) -> Result<Host, ScaleError> {
        let shared = Arc::new(Shared {
            stop: AtomicBool::new(false),
            latest: Mutex::new(None),
            acked: Mutex::new(BTreeMap::new()),
            acked_changed: Condvar::new(),
            counters: HostCounters::default(),
            last_sent: Mutex::new(BTreeMap::new()),
            acked_version: AtomicU64::new(0),
            last_push: Mutex::new(Instant::now()),
        });
        let weights = subscribe_weights(&session, keys, shared.clone())?;
        let acks = subscribe_acks(&session, keys, name, shared.clone())?;
        let sender = |index: u32| Sender {
            session: session.clone(),
            actor: name.to_string(),
            key: keys.grads(name, index),
            index,
            shared: shared.clone(),
            in_flight: config.in_flight,
            sequence: 0,
        };
        let mut threads = Vec::new();
        let (watch_session, watch_keys, watch_shared) =
            (session.clone(), keys.clone(), shared.clone());
        threads.push(std::thread::spawn(move || {
            watch_weights(&watch_session, &watch_keys, &watch_shared)
        }));
        let rate = config.rate_per_worker;
        if config.reduce {
            let (parts, summed) = sync_channel::<Gradients>(config.workers as usize);
            for _ in 0..config.workers {
                let (parts, template, shared) = (parts.clone(), template.clone(), shared.clone());
                threads.push(std::thread::spawn(move || {
                    produce(&shared, &template, rate, |message| {
                        parts.send(message).is_ok()
                    })
                }));
            }
            let (mut sender, workers) = (sender(0), config.workers);
            threads.push(std::thread::spawn(move || {
                reduce(&mut sender, summed, workers)
            }));
        } else {
            for worker in 0..config.workers {
                let (mut sender, template, shared) =
                    (sender(worker), template.clone(), shared.clone());
                threads.push(std::thread::spawn(move || {
                    produce(&shared, &template, rate, |message| sender.send(message))
                }));
            }
        }
        Ok(Host {
            name: name.to_string(),
            shared,
            threads,
            _weights: weights,
            _acks: acks,
            session,
        })
    }

    /// Whether weights have reached this host (its workers send only then, as actors do).
    pub fn has_weights(&self) -> bool {
        lock(&self.shared.latest).is_some()
    }

    /// Asks the learner's queryable for its weights, as an actor does at start (a put made
    /// before this host subscribed never reaches it, and the next comes only with a new
    /// version).
    pub fn fetch_weights(&self, keys: &Keys) {
        fetch_weights(&self.session, keys, &self.shared);
    }

    pub fn counters(&self) -> &HostCounters {
        &self.shared.counters
    }

    /// Stops the workers and returns the last sequence each sender put, by `<host>/<sender>`,
    /// once the learner acknowledged each (or after PATIENCE): the host's session closes with
    /// it, and a message still in its send queue then would be lost, as an actor's drain also
    /// waits for its last receipts.
    pub fn stop(self) -> BTreeMap<String, u64> {
        self.shared.stop.store(true, Ordering::Relaxed);
        self.shared.acked_changed.notify_all();
        for thread in self.threads {
            let _ = thread.join();
        }
        let last = lock(&self.shared.last_sent).clone();
        let deadline = Instant::now() + PATIENCE;
        let mut acked = lock(&self.shared.acked);
        while Instant::now() < deadline
            && last
                .iter()
                .any(|(index, &sequence)| acked.get(index).copied().unwrap_or(0) < sequence)
        {
            acked = self.shared.wait_for_receipt(acked);
        }
        last.iter()
            .map(|(index, sequence)| (format!("{}/{index}", self.name), *sequence))
            .collect()
    }
}

/// One worker's loop: a message per period (or as fast as `deliver` takes them), on the newest
/// weights the host has.
fn produce(
    shared: &Shared,
    template: &Gradients,
    rate: f64,
    mut deliver: impl FnMut(Gradients) -> bool,
) {
    let period = (rate > 0.0).then(|| Duration::from_secs_f64(1.0 / rate));
    let mut next = Instant::now();
    while !shared.stop.load(Ordering::Relaxed) {
        if let Some(period) = period {
            let now = Instant::now();
            if next > now {
                std::thread::sleep((next - now).min(Duration::from_millis(50)));
                continue;
            }
            next = (next + period).max(now - period);
        }
        let Some((incarnation, version)) = *lock(&shared.latest) else {
            std::thread::sleep(Duration::from_millis(10));
            continue;
        };
        let message = Gradients {
            base_version: version,
            incarnation,
            ..template.clone()
        };
        if !deliver(message) {
            return;
        }
    }
}

/// The host's reducer: sums `workers` messages (one round), puts the sum.
fn reduce(sender: &mut Sender, parts: Receiver<Gradients>, workers: u32) {
    let mut sum = GradientSum::new();
    while let Ok(part) = parts.recv() {
        let started = Instant::now();
        if sum.incarnation().is_some_and(|i| i != part.incarnation) {
            sum = GradientSum::new(); // a new learner: the old sum is for nobody
        }
        if let Err(err) = sum.add(&part) {
            tracing::warn!("the reducer refused a message: {err}");
            continue;
        }
        let counters = &sender.shared.counters;
        counters.reduced.fetch_add(1, Ordering::Relaxed);
        let message = if sum.parts() >= workers {
            sum.take(Dtype::Bf16)
        } else {
            None
        };
        counters
            .reduce_ns
            .fetch_add(started.elapsed().as_nanos() as u64, Ordering::Relaxed);
        if let Some(message) = message {
            if !sender.send(message) {
                return;
            }
        }
    }
}

/// What puts one sender's messages: its key, its sequence and its credit.
struct Sender {
    session: Session,
    actor: String,
    key: String,
    index: u32,
    shared: Arc<Shared>,
    in_flight: u64,
    sequence: u64,
}

impl Sender {
    /// Waits for credit, then puts `message` numbered; false once the host stops.
    fn send(&mut self, mut message: Gradients) -> bool {
        self.sequence += 1;
        if !self.wait_for_credit() {
            return false;
        }
        message.sequence = self.sequence;
        message.worker = self.index;
        message.actor.clone_from(&self.actor);
        let bytes = message.encode_to_vec();
        let size = bytes.len() as u64;
        match put_reliable(&self.session, &self.key, bytes) {
            Ok(()) => {
                let counters = &self.shared.counters;
                counters.sent.fetch_add(1, Ordering::Relaxed);
                counters.sent_bytes.fetch_add(size, Ordering::Relaxed);
                lock(&self.shared.last_sent).insert(self.index, self.sequence);
            }
            Err(err) => tracing::warn!("cannot put {}: {err}", self.key),
        }
        true
    }

    /// Fewer than `in_flight` earlier messages without a receipt (or the patience spent).
    fn wait_for_credit(&self) -> bool {
        let deadline = Instant::now() + PATIENCE;
        let mut acked = lock(&self.shared.acked);
        loop {
            if self.shared.stop.load(Ordering::Relaxed) {
                return false;
            }
            let settled = acked.get(&self.index).copied().unwrap_or(0);
            if self.sequence - 1 - settled.min(self.sequence - 1) < self.in_flight
                || Instant::now() >= deadline
            {
                return true;
            }
            acked = self.shared.wait_for_receipt(acked);
        }
    }
}

fn fetch_weights(session: &Session, keys: &Keys, shared: &Shared) {
    match rally_bus::query_latest_weights(session, keys, Duration::from_secs(2)) {
        Ok(Some(bytes)) => {
            if let Ok(header) = WeightsHeader::decode(bytes.as_slice()) {
                take_header(shared, &header);
            }
        }
        Ok(None) => {}
        Err(err) => tracing::debug!("weights query: {err}"),
    }
}

/// Asks for the weights when the receipts name a newer learner version than the host holds and
/// no push came for a second, as an actor's receiver does: pushes are dropped for a reader that
/// falls behind, and the learner's own put again after a stale message goes with Drop too.
fn watch_weights(session: &Session, keys: &Keys, shared: &Shared) {
    let mut last_query = Instant::now();
    while !shared.stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(100));
        let held = lock(&shared.latest).map(|(_, version)| version);
        let behind = held.is_some_and(|v| shared.acked_version.load(Ordering::Relaxed) > v);
        let quiet = lock(&shared.last_push).elapsed() > MISSED_PUSHES;
        if behind && quiet && last_query.elapsed() > MISSED_PUSHES {
            last_query = Instant::now();
            fetch_weights(session, keys, shared);
        }
    }
}

fn subscribe_weights(
    session: &Session,
    keys: &Keys,
    shared: Arc<Shared>,
) -> Result<Subscriber<()>, ScaleError> {
    let key = keys.weights();
    Ok(session
        .declare_subscriber(&key)
        .callback(move |sample| {
            let payload = sample.payload();
            let counters = &shared.counters;
            counters.weights.fetch_add(1, Ordering::Relaxed);
            counters
                .weights_bytes
                .fetch_add(payload.len() as u64, Ordering::Relaxed);
            let Ok(header) = WeightsHeader::decode(payload.to_bytes().as_ref()) else {
                return;
            };
            *lock(&shared.last_push) = Instant::now();
            take_header(&shared, &header);
        })
        .wait()
        .map_err(|err| zenoh_error("declare_subscriber", &key, err))?)
}

/// Keeps the newest weights' version and incarnation.
fn take_header(shared: &Shared, header: &WeightsHeader) {
    let mut latest = lock(&shared.latest);
    let newer = match *latest {
        Some((incarnation, version)) => {
            incarnation != header.incarnation || version < header.version
        }
        None => true,
    };
    if newer {
        *latest = Some((header.incarnation, header.version));
    }
}

fn subscribe_acks(
    session: &Session,
    keys: &Keys,
    name: &str,
    shared: Arc<Shared>,
) -> Result<Subscriber<()>, ScaleError> {
    let key = keys.acks_of_actor(name);
    let (keys, name) = (keys.clone(), name.to_string());
    Ok(session
        .declare_subscriber(&key)
        .callback(move |sample| {
            let Some(worker) = keys.worker_of_ack_key(&name, sample.key_expr().as_str()) else {
                return;
            };
            let Ok(ack) = GradientsAck::decode(sample.payload().to_bytes().as_ref()) else {
                return;
            };
            shared
                .acked_version
                .fetch_max(ack.version, Ordering::Relaxed);
            let mut acked = lock(&shared.acked);
            let slot = acked.entry(worker).or_default();
            *slot = (*slot).max(ack.sequence);
            shared.acked_changed.notify_all();
        })
        .wait()
        .map_err(|err| zenoh_error("declare_subscriber", &key, err))?)
}

fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(|p| p.into_inner())
}

/// The message every worker of a case sends (tensors of the current network's shapes, the
/// actors' encoder and wire dtype, bf16), `decisions` env steps behind it.
pub fn template(model: &rally_agent::ModelConfig, decisions: u32) -> Result<Gradients, ScaleError> {
    let net = rally_agent::ActorCritic::try_new(model, tch::Device::Cpu)?;
    // Gradient-sized values: a thousandth of the initial parameters (finite, of every shape).
    let named = net
        .parameters()
        .iter()
        .map(|(name, p)| (name.clone(), p.detach() * 1e-3))
        .collect();
    let grads = rally_agent::a3c::Gradients::new(named)?;
    let meta = rally_agent::GradientsMeta {
        actor: String::new(),
        model: net.id(),
        env_steps: decisions,
        rollouts: 1,
        stats: rally_agent::a3c::LossStats {
            steps: decisions,
            ..Default::default()
        },
        ..Default::default()
    };
    Ok(rally_agent::codec::encode_gradients(
        &grads,
        Dtype::Bf16,
        &meta,
    ))
}

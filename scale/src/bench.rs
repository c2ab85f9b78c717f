//! One benchmark case: a fresh learner (its own run name) on the bus, H hosts of W workers,
//! N weights subscribers; a warm-up, a measured window, then the hosts stop and the learner
//! must account for every message they sent.

use crate::host::{self, Host, HostConfig};
use crate::subscriber::{Received, WeightsSubscriber};
use crate::topology::{client, Bus, Topology};
use crate::ScaleError;
use rally_agent::{ModelConfig, RmsPropConfig};
use rally_bus::zenoh::Wait;
use rally_bus::{Keys, Session, Status};
use rally_learner::timing::{self, Timings};
use rally_learner::{LearnerConfig, WeightsDtype};
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio_util::sync::CancellationToken;

/// What all cases of a benchmark share.
#[derive(Debug, Clone)]
pub struct Setup {
    pub model: ModelConfig,
    pub optimizer: RmsPropConfig,
    pub warmup: Duration,
    pub window: Duration,
    /// Decisions (env steps) behind one worker's message: E games x t_max (rally train: 6 x 20).
    pub decisions_per_message: u32,
    pub in_flight: u64,
    pub weights_interval_ms: u64,
    pub weights_dtype: WeightsDtype,
    /// The learner's max_staleness (versions).
    pub max_staleness: u64,
    /// What the messages are: loss gradients (the learner's RMSProp steps with each) or hosts'
    /// weights changes (`local_steps`: the learner adds each).
    pub message_kind: rally_bus::GradientsKind,
}

/// One case.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Case {
    pub hosts: u32,
    pub workers_per_host: u32,
    /// Weights subscribers besides the hosts (which take the weights too).
    pub subscribers: u32,
    /// Messages per second per worker (0: as fast as the receipts allow).
    pub rate_per_worker: f64,
    /// A reducer per host sums its workers' messages into one per round.
    pub reduce: bool,
}

impl Case {
    pub fn workers(&self) -> u32 {
        self.hosts * self.workers_per_host
    }
}

/// The cases of one benchmark: each K (no subscribers) for each reduce setting, then each N
/// with `subscriber_workers` workers putting gradients meanwhile.
#[derive(Debug, Clone, PartialEq)]
pub struct Sweep {
    pub workers: Vec<u32>,
    pub workers_per_host: u32,
    pub subscribers: Vec<u32>,
    pub subscriber_workers: u32,
    pub rate_per_worker: f64,
    pub reduce: Vec<bool>,
}

impl Sweep {
    pub fn cases(&self) -> Vec<Case> {
        let per_host = self.workers_per_host.max(1);
        let case = |k: u32, subscribers: u32, reduce: bool| Case {
            hosts: k.div_ceil(per_host).max(1),
            workers_per_host: k.clamp(1, per_host),
            subscribers,
            rate_per_worker: self.rate_per_worker,
            reduce,
        };
        let mut cases = Vec::new();
        for &k in &self.workers {
            cases.extend(self.reduce.iter().map(|&r| case(k, 0, r)));
        }
        for &n in self.subscribers.iter().filter(|&&n| n > 0) {
            cases.push(case(self.subscriber_workers, n, false));
        }
        cases
    }
}

/// Runs every case on one bus of `topology`, handing each case's figures to `each` as they
/// come.
pub fn run_sweep(
    topology: Topology,
    setup: &Setup,
    cases: &[Case],
    mut each: impl FnMut(&Figures),
) -> Result<Vec<Figures>, ScaleError> {
    let bus = Bus::start(topology)?;
    let mut figures = Vec::new();
    for (i, case) in cases.iter().enumerate() {
        tracing::info!(?case, "case {} of {}", i + 1, cases.len());
        let measured = run_case(&bus, setup, case, &format!("bench-{i}"))?;
        each(&measured);
        figures.push(measured);
    }
    Ok(figures)
}

/// Milliseconds of the learner thread per applied update, by stage; encode and publish per
/// publication.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Split {
    pub decode_ms: f64,
    pub check_ms: f64,
    pub optimizer_ms: f64,
    /// A whole gradients message taken (decode, check, optimizer, receipt, bookkeeping).
    pub update_ms: f64,
    pub encode_ms_per_publication: f64,
    pub publish_ms_per_publication: f64,
    /// Share of the window the learner thread was busy (updates, encode, publish).
    pub busy: f64,
}

/// What a case measured.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Figures {
    pub case: Case,
    pub topology: Topology,
    pub window_s: f64,
    pub updates_per_s: f64,
    /// Decisions (env steps) per second behind the applied updates.
    pub decisions_per_s: f64,
    pub gradient_bytes: u64,
    /// Gradients messages put on the bus per second, and their bytes.
    pub sent_per_s: f64,
    pub sent_bytes_per_s: f64,
    pub split: Split,
    pub publications_per_s: f64,
    pub weights_bytes: u64,
    /// Over the subscribers (not the hosts): delivery latency and what arrived.
    pub delivery_p50_ms: Option<f64>,
    pub delivery_p99_ms: Option<f64>,
    pub delivered_per_s_per_subscriber: f64,
    pub subscribers_bytes_per_s: f64,
    /// Weights bytes per second into the hosts.
    pub hosts_weights_bytes_per_s: f64,
    /// The share of publications a subscriber missed (put with Drop: a slow reader misses).
    pub missed_share: f64,
    pub staleness_mean: f64,
    pub staleness_max: u64,
    /// Reducer time per summed worker message (ms), when reducing.
    pub reduce_ms_per_part: Option<f64>,
    /// After the hosts stopped: messages sent, received and applied by the learner, dropped
    /// by reason, and senders whose last message the learner never heard.
    pub sent: u64,
    pub received: u64,
    pub applied: u64,
    pub dropped: BTreeMap<String, u64>,
    pub senders_unaccounted: Vec<String>,
}

impl Figures {
    /// One line of JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }
}

/// The learner of one case, on its own thread.
struct Learner {
    shutdown: CancellationToken,
    thread: std::thread::JoinHandle<Result<rally_learner::LearnerReport, String>>,
    _dir: tempfile::TempDir,
}

fn start_learner(
    session: Session,
    keys: &Keys,
    setup: &Setup,
    queue: usize,
) -> Result<Learner, ScaleError> {
    let dir = tempfile::tempdir().map_err(|err| ScaleError::Setup(format!("temp dir: {err}")))?;
    let config = LearnerConfig {
        weights_interval_ms: setup.weights_interval_ms,
        weights_dtype: setup.weights_dtype,
        max_staleness: setup.max_staleness,
        status_interval_ms: 500,
        checkpoint_minutes: 0.0,
        keep_checkpoints: 1,
        gradient_queue: queue.max(32),
        ..Default::default()
    };
    let shutdown = CancellationToken::new();
    let (keys, model, optimizer, run_dir, token) = (
        keys.clone(),
        setup.model.clone(),
        setup.optimizer.clone(),
        dir.path().to_path_buf(),
        shutdown.clone(),
    );
    let thread = std::thread::Builder::new()
        .name("learner".into())
        .spawn(move || {
            rally_learner::run(
                &session, &keys, &model, &optimizer, &config, &run_dir, &token,
            )
            .map_err(|err| err.to_string())
        })
        .map_err(|err| ScaleError::Setup(format!("learner thread: {err}")))?;
    Ok(Learner {
        shutdown,
        thread,
        _dir: dir,
    })
}

/// Runs one case on `bus` under the run name `run`.
pub fn run_case(bus: &Bus, setup: &Setup, case: &Case, run: &str) -> Result<Figures, ScaleError> {
    let keys = Keys::new(run)?;
    let mut template = host::template(&setup.model, setup.decisions_per_message)?;
    template.kind = setup.message_kind as i32;
    let template = Arc::new(template);
    let gradient_bytes = prost::Message::encoded_len(&*template) as u64;
    let senders = if case.reduce {
        case.hosts
    } else {
        case.workers()
    };
    let (learner_session, endpoint) = bus.learner_session()?;
    let learner = start_learner(
        learner_session,
        &keys,
        setup,
        (senders as u64 * setup.in_flight) as usize,
    )?;
    let monitor = client(&endpoint)?;
    let statuses = watch_status(&monitor, &keys)?;
    let subscribers = (0..case.subscribers)
        .map(|_| WeightsSubscriber::start(client(&endpoint)?, &keys))
        .collect::<Result<Vec<_>, _>>()?;
    let config = HostConfig {
        workers: case.workers_per_host,
        rate_per_worker: case.rate_per_worker,
        in_flight: setup.in_flight,
        reduce: case.reduce,
    };
    let hosts = (0..case.hosts)
        .map(|h| {
            Host::start(
                client(&endpoint)?,
                &keys,
                &format!("host-{h}"),
                &config,
                template.clone(),
            )
        })
        .collect::<Result<Vec<_>, _>>()?;
    let deadline = Instant::now() + Duration::from_secs(60);
    while !hosts.iter().all(Host::has_weights) {
        hosts
            .iter()
            .filter(|h| !h.has_weights())
            .for_each(|h| h.fetch_weights(&keys));
        if Instant::now() > deadline {
            return Err(ScaleError::Setup(
                "the hosts got no weights from the learner within 60 s".into(),
            ));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(setup.warmup);

    let (t0, timings0) = (Instant::now(), timing::snapshot());
    let sums0 = Sums::of(&hosts);
    subscribers.iter().for_each(WeightsSubscriber::record);
    std::thread::sleep(setup.window);
    let received: Vec<Received> = subscribers.iter().map(WeightsSubscriber::take).collect();
    let (window, spans) = (t0.elapsed(), timing::snapshot().since(&timings0));
    let sums = Sums::of(&hosts);
    let window_sums = sums.since(&sums0);
    let in_window: Vec<Status> = lock(&statuses.0)
        .iter()
        .filter(|(at, _)| *at >= t0 && *at <= t0 + window)
        .map(|(_, s)| s.clone())
        .collect();

    let last_sent: BTreeMap<String, u64> = hosts.into_iter().flat_map(Host::stop).collect();
    let settled = wait_settled(&statuses, &last_sent, Duration::from_secs(20));
    drop(subscribers);
    learner.shutdown.cancel();
    let report = learner
        .thread
        .join()
        .map_err(|_| ScaleError::Learner("the learner thread panicked".into()))?
        .map_err(ScaleError::Learner)?;
    let _ = monitor.close().wait();

    let secs = window.as_secs_f64();
    let per = |n: u64| n as f64 / secs;
    let decisions_per_update = f64::from(setup.decisions_per_message)
        * if case.reduce {
            f64::from(case.workers_per_host)
        } else {
            1.0
        };
    let updates_per_s = per(spans.optimizer.count);
    let mut latencies: Vec<u64> = received
        .iter()
        .flat_map(|r| r.latencies_ns.iter().copied())
        .collect();
    latencies.sort_unstable();
    let publications = spans.encode.count;
    let delivered: u64 = received.iter().map(|r| r.publications).sum();
    let expected = publications * u64::from(case.subscribers);
    let staleness = staleness(&in_window);
    let sent_total: u64 = last_sent.values().sum();
    Ok(Figures {
        case: case.clone(),
        topology: bus.topology,
        window_s: secs,
        updates_per_s,
        decisions_per_s: updates_per_s * decisions_per_update,
        gradient_bytes,
        sent_per_s: per(window_sums.sent),
        sent_bytes_per_s: per(window_sums.sent_bytes),
        split: split(&spans, secs),
        publications_per_s: per(publications),
        weights_bytes: sums.weights_bytes.checked_div(sums.weights).unwrap_or(0),
        delivery_p50_ms: percentile(&latencies, 0.50),
        delivery_p99_ms: percentile(&latencies, 0.99),
        delivered_per_s_per_subscriber: if case.subscribers > 0 {
            per(delivered) / f64::from(case.subscribers)
        } else {
            0.0
        },
        subscribers_bytes_per_s: per(received.iter().map(|r| r.bytes).sum()),
        hosts_weights_bytes_per_s: per(window_sums.weights_bytes),
        missed_share: if expected > 0 {
            1.0 - (delivered as f64 / expected as f64).min(1.0)
        } else {
            0.0
        },
        staleness_mean: staleness.0,
        staleness_max: staleness.1,
        reduce_ms_per_part: (case.reduce && window_sums.reduced > 0)
            .then(|| window_sums.reduce_ns as f64 * 1e-6 / window_sums.reduced as f64),
        sent: sent_total,
        received: report.gradients_received,
        applied: report.updates_applied,
        dropped: report.dropped,
        senders_unaccounted: unaccounted(settled.as_ref(), &last_sent),
    })
}

/// The hosts' counters added up.
#[derive(Debug, Clone, Copy, Default)]
struct Sums {
    sent: u64,
    sent_bytes: u64,
    weights: u64,
    weights_bytes: u64,
    reduced: u64,
    reduce_ns: u64,
}

impl Sums {
    fn of(hosts: &[Host]) -> Sums {
        use std::sync::atomic::Ordering::Relaxed;
        hosts.iter().fold(Sums::default(), |acc, host| {
            let c = host.counters();
            Sums {
                sent: acc.sent + c.sent.load(Relaxed),
                sent_bytes: acc.sent_bytes + c.sent_bytes.load(Relaxed),
                weights: acc.weights + c.weights.load(Relaxed),
                weights_bytes: acc.weights_bytes + c.weights_bytes.load(Relaxed),
                reduced: acc.reduced + c.reduced.load(Relaxed),
                reduce_ns: acc.reduce_ns + c.reduce_ns.load(Relaxed),
            }
        })
    }

    fn since(&self, earlier: &Sums) -> Sums {
        Sums {
            sent: self.sent - earlier.sent,
            sent_bytes: self.sent_bytes - earlier.sent_bytes,
            weights: self.weights - earlier.weights,
            weights_bytes: self.weights_bytes - earlier.weights_bytes,
            reduced: self.reduced - earlier.reduced,
            reduce_ns: self.reduce_ns - earlier.reduce_ns,
        }
    }
}

type Statuses = Arc<Mutex<Vec<(Instant, Status)>>>;

fn watch_status(
    session: &Session,
    keys: &Keys,
) -> Result<(Statuses, rally_bus::zenoh::pubsub::Subscriber<()>), ScaleError> {
    let statuses: Statuses = Arc::default();
    let store = statuses.clone();
    let key = keys.status();
    let subscriber = session
        .declare_subscriber(&key)
        .callback(move |sample| {
            if let Ok(status) = serde_json::from_slice::<Status>(&sample.payload().to_bytes()) {
                lock(&store).push((Instant::now(), status));
            }
        })
        .wait()
        .map_err(|err| rally_bus::zenoh_error("declare_subscriber", &key, err))?;
    Ok((statuses, subscriber))
}

/// Waits until the learner's status says it heard every sender's last message; the last
/// status seen.
fn wait_settled(
    statuses: &(Statuses, rally_bus::zenoh::pubsub::Subscriber<()>),
    last_sent: &BTreeMap<String, u64>,
    patience: Duration,
) -> Option<Status> {
    let deadline = Instant::now() + patience;
    loop {
        let last = lock(&statuses.0).last().map(|(_, s)| s.clone());
        if let Some(status) = &last {
            if unaccounted(Some(status), last_sent).is_empty() || Instant::now() > deadline {
                return last;
            }
        } else if Instant::now() > deadline {
            return None;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Senders whose last message the status does not show heard.
fn unaccounted(status: Option<&Status>, last_sent: &BTreeMap<String, u64>) -> Vec<String> {
    last_sent
        .iter()
        .filter(|(worker, &last)| {
            status
                .and_then(|s| s.sequences_by_worker.get(*worker))
                .is_none_or(|heard| heard.last < last)
        })
        .map(|(worker, _)| worker.clone())
        .collect()
}

/// The mean staleness of the window's statuses weighted by their updates, and the largest.
fn staleness(statuses: &[Status]) -> (f64, u64) {
    let weight: f64 = statuses.iter().map(|s| s.updates_per_s).sum();
    let mean = if weight > 0.0 {
        statuses
            .iter()
            .map(|s| s.mean_staleness * s.updates_per_s)
            .sum::<f64>()
            / weight
    } else {
        0.0
    };
    (
        mean,
        statuses.iter().map(|s| s.max_staleness).max().unwrap_or(0),
    )
}

fn split(spans: &Timings, secs: f64) -> Split {
    let per = |total: timing::Total, count: u64| {
        if count > 0 {
            total.seconds * 1e3 / count as f64
        } else {
            0.0
        }
    };
    let updates = spans.optimizer.count;
    Split {
        decode_ms: per(spans.decode, updates),
        check_ms: per(spans.check, updates),
        optimizer_ms: per(spans.optimizer, updates),
        update_ms: per(spans.update, spans.update.count),
        encode_ms_per_publication: per(spans.encode, spans.encode.count),
        publish_ms_per_publication: per(spans.publish, spans.publish.count),
        busy: (spans.update.seconds + spans.encode.seconds + spans.publish.seconds) / secs,
    }
}

fn percentile(sorted_ns: &[u64], q: f64) -> Option<f64> {
    if sorted_ns.is_empty() {
        return None;
    }
    let index = ((sorted_ns.len() - 1) as f64 * q).round() as usize;
    Some(sorted_ns[index] as f64 * 1e-6)
}

fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(|p| p.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::WeightsHeader;
    use prost::Message;
    use rally_agent::{EncoderKind, HeadKind};
    use std::sync::mpsc;

    /// A learner whose every message comes stale applies nothing, so its version never
    /// changes: unless a stale message makes it put its weights again, a sender that missed
    /// the last push waits for one that never comes.
    #[test]
    fn a_stale_message_makes_the_learner_put_its_weights_again() {
        let mut model = ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete);
        (model.image_width, model.image_height) = (32, 32);
        let setup = Setup {
            message_kind: rally_bus::GradientsKind::Loss,
            model,
            optimizer: RmsPropConfig::default(),
            warmup: Duration::ZERO,
            window: Duration::ZERO,
            decisions_per_message: 120,
            in_flight: 1,
            weights_interval_ms: 50,
            weights_dtype: WeightsDtype::Bf16,
            max_staleness: 0,
        };
        let bus = Bus::start(Topology::Direct).unwrap();
        let keys = Keys::new("stale-reput").unwrap();
        let (session, endpoint) = bus.learner_session().unwrap();
        let learner = start_learner(session, &keys, &setup, 4).unwrap();
        let sender = client(&endpoint).unwrap();
        let (versions, pushed) = mpsc::channel();
        let _subscriber = sender
            .declare_subscriber(keys.weights())
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                if let Ok(header) = WeightsHeader::decode(bytes.as_ref()) {
                    let _ = versions.send(header.version);
                }
            })
            .wait()
            .unwrap();
        // As the hosts do: ask until the learner's queryable is up.
        let deadline = Instant::now() + Duration::from_secs(30);
        let first = loop {
            let answer = rally_bus::query_latest_weights(&sender, &keys, Duration::from_secs(2));
            if let Ok(Some(bytes)) = answer {
                break WeightsHeader::decode(bytes.as_slice()).unwrap();
            }
            assert!(
                Instant::now() < deadline,
                "no weights from the learner in 30 s"
            );
            std::thread::sleep(Duration::from_millis(50));
        };
        let put = |sequence: u64| {
            let mut message = host::template(&setup.model, 120).unwrap();
            (message.incarnation, message.base_version) = (first.incarnation, first.version);
            (message.sequence, message.actor) = (sequence, "host-0".into());
            let key = keys.grads("host-0", 0);
            rally_bus::put_reliable(&sender, &key, message.encode_to_vec()).unwrap();
        };
        // The start's push of the first version may come after the subscriber: skipped.
        let push_of = |version: u64| loop {
            match pushed.recv_timeout(Duration::from_secs(10)) {
                Ok(v) if v == version => return true,
                Ok(_) => continue,
                Err(_) => return false,
            }
        };
        let applied = first.version + 1;

        // Applied: the next version, pushed once.
        put(1);
        assert!(push_of(applied), "no push of version {applied}");
        assert!(pushed.recv_timeout(Duration::from_millis(500)).is_err());
        // On the old weights again, past max_staleness 0: dropped, and the weights put again.
        put(2);
        assert!(push_of(applied), "the stale message brought no push");

        learner.shutdown.cancel();
        let report = learner.thread.join().unwrap().unwrap();
        assert_eq!(report.updates_applied, 1);
    }
}

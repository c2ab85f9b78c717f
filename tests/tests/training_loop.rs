//! The whole loop with real processes: two `rally game` servers, a `rally learner` and a
//! `rally actor` with two workers, over TCP and zenoh on loopback; the test watches the bus
//! through its own zenoh session.

use prost::Message;
use rally_proto::bus::{Dtype, Gradients, GradientsAck, RunStats, Tensor, Weights};
use rally_tests::status::{gradients_sent, sequences_of_actor};
use rally_tests::{query_weights, wait_for, zenoh_session, Service};
use serde_json::Value;
use std::path::Path;
use std::time::Duration;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::Wait;

/// Small images and the small encoder keep the networks fast.
const MODEL: [&str; 4] = ["--encoder", "mnih", "--image-size", "32"];
const PATIENCE: Duration = Duration::from_secs(60);

/// The game servers and, once the learner started, its endpoint: every port from the OS (the
/// services listen on port 0 and say what they got; a restarted learner takes the same again).
struct Cluster {
    endpoint: std::sync::OnceLock<String>,
    games: Vec<String>,
    _game_servers: Vec<Service>,
}

impl Cluster {
    fn endpoint(&self) -> &str {
        self.endpoint.get().expect("the learner started")
    }
}

fn start_games(log_dir: &Path, count: usize) -> Cluster {
    let mut games = Vec::new();
    let mut servers = Vec::new();
    for index in 0..count {
        let mut server = Service::start(
            &format!("game-{index}"),
            log_dir,
            &["game", "--listen", "127.0.0.1:0", "--track", "coast"],
        );
        games.push(server.game_addr());
        servers.push(server);
    }
    Cluster {
        endpoint: std::sync::OnceLock::new(),
        games,
        _game_servers: servers,
    }
}

fn start_learner(
    cluster: &Cluster,
    log_dir: &Path,
    name: &str,
    run: &str,
    run_dir: &Path,
    extra: &[&str],
) -> Service {
    let listen = cluster
        .endpoint
        .get()
        .map_or("tcp/127.0.0.1:0", String::as_str)
        .to_string();
    let mut args = vec![
        "learner",
        "--run",
        run,
        "--run-dir",
        run_dir.to_str().unwrap(),
        "--listen",
        &listen,
        "--checkpoint-minutes",
        "0.02",
    ];
    args.extend(MODEL);
    args.extend(extra);
    let mut learner = Service::start(name, log_dir, &args);
    if cluster.endpoint.get().is_none() {
        let endpoint = learner.bus_endpoint("tcp");
        let _ = cluster.endpoint.set(endpoint);
    }
    learner
}

fn start_actor(
    cluster: &Cluster,
    log_dir: &Path,
    run: &str,
    workers: usize,
    extra: &[&str],
) -> Service {
    let workers = workers.to_string();
    let mut args = vec![
        "actor",
        "--run",
        run,
        "--connect",
        cluster.endpoint(),
        "--name",
        "e2e",
        "--workers",
        &workers,
        "--track",
        "coast",
        "--seed",
        "7",
    ];
    for game in &cluster.games {
        args.extend(["--game", game.as_str()]);
    }
    args.extend(MODEL);
    args.extend(extra);
    Service::start("actor", log_dir, &args)
}

fn subscribe(session: &zenoh::Session, key: &str) -> Subscriber<FifoChannelHandler<Sample>> {
    session
        .declare_subscriber(key)
        .wait()
        .expect("a subscription")
}

fn next_status(sub: &Subscriber<FifoChannelHandler<Sample>>) -> Option<Value> {
    let sample = sub
        .recv_timeout(Duration::from_millis(200))
        .ok()
        .flatten()?;
    serde_json::from_slice(&sample.payload().to_bytes()).ok()
}

fn count(status: &Value, section: &str, key: &str) -> u64 {
    status[section][key].as_u64().unwrap_or(0)
}

/// Stops the actor "e2e", which leaves once the learner's status counts its last gradients,
/// and checks that the learner heard every message it sent, on `keys` gradients keys, none
/// missing. Returns what the actor printed.
fn stop_and_count_every_message(
    actor: &mut Service,
    status: &Subscriber<FifoChannelHandler<Sample>>,
    keys: usize,
) -> String {
    actor.stop(Duration::from_secs(20));
    let said = actor.output();
    let sent = gradients_sent(&said).unwrap_or_else(|| panic!("no totals from the actor:\n{said}"));
    assert!(said.contains("(all counted by the learner)"), "{said}");
    let counted = wait_for("the actor's last gradients counted", PATIENCE, || {
        next_status(status).filter(|s| sequences_of_actor(s, "e2e").last_sum >= sent)
    });
    let received = sequences_of_actor(&counted, "e2e");
    assert_eq!(
        (
            received.workers,
            received.first,
            received.last_sum,
            received.missing
        ),
        (keys, 1, sent, 0),
        "{counted}"
    );
    assert_eq!(counted["gradients_missing"], 0, "{counted}");
    said
}

/// The learner's learning diagnostics of a short run: in metrics.csv, finite and in range, and
/// in TensorBoard under their tags.
fn learning_diagnostics_are_written_and_finite(run_dir: &Path) {
    let rows = rally_records::metrics::read_metrics(&run_dir.join("metrics.csv")).unwrap();
    let learning: Vec<_> = rows.iter().filter_map(|r| r.learning()).collect();
    assert!(
        !learning.is_empty(),
        "no row has learning figures: {rows:?}"
    );
    for l in &learning {
        let figures = [
            l.policy_loss,
            l.value_loss,
            l.entropy,
            l.grad_norm_mean,
            l.grad_norm_max,
            l.return_mean,
            l.value_mean,
            l.advantage_mean,
            l.advantage_std,
        ];
        assert!(figures.iter().all(|v| v.is_finite()), "{l:?}");
        let entropy_rel = l.entropy_rel.unwrap();
        assert!(entropy_rel > 0.0 && entropy_rel <= 1.0 + 1e-6, "{l:?}");
        assert!((0.0..=1.0).contains(&l.clipped_share), "{l:?}");
        assert!(
            l.grad_norm_max >= l.grad_norm_mean && l.value_loss >= 0.0,
            "{l:?}"
        );
        assert!(l
            .explained_variance
            .is_none_or(|ev| ev.is_finite() && ev <= 1.0));
        // Shares of units; a fresh ReLU layer has some at 0 and some not.
        assert!(
            l.features_zero_share > 0.0 && l.features_zero_share < 1.0,
            "{l:?}"
        );
        assert!((0.0..=1.0).contains(&l.lstm_saturated_share), "{l:?}");
        // The scales: |h| < 1 (o tanh c), a live encoder's outputs above 0.
        assert!(l.hidden_abs_mean > 0.0 && l.hidden_abs_mean < 1.0, "{l:?}");
        assert!(
            l.features_abs_mean > 0.0 && l.features_abs_mean.is_finite(),
            "{l:?}"
        );
    }
    // The workers' probes: measured twice at least (a KL needs a previous measurement).
    let probes: Vec<_> = learning
        .iter()
        .filter(|l| l.probe_value_mean.is_some())
        .collect();
    assert!(
        probes.iter().any(|l| l.probe_kl_mean.is_some()),
        "no interval with a probe's KL: {learning:?}"
    );
    for l in probes {
        let rel = l.probe_entropy_rel.unwrap();
        assert!(rel > 0.0 && rel <= 1.0 + 1e-6, "{l:?}");
        assert!(l.probe_value_mean.unwrap().is_finite(), "{l:?}");
        let h = l.probe_hidden_abs_mean.unwrap();
        assert!(h > 0.0 && h < 1.0, "{l:?}");
        assert!(
            l.probe_kl_mean
                .is_none_or(|kl| kl >= -1e-6 && kl.is_finite()),
            "{l:?}"
        );
    }
    let with_rate = rows.iter().filter_map(|r| r.learning_rate);
    assert!(with_rate.clone().count() > 0 && with_rate.clone().all(|lr| lr > 0.0));
    assert!(rows.iter().any(|r| r.max_staleness.is_some()));
    // Every interval that applied updates says how far they moved the network.
    let steps: Vec<(f64, f64)> = rows
        .iter()
        .filter_map(|r| Some((r.update_norm_mean?, r.update_norm_max?)))
        .collect();
    assert!(steps.iter().any(|&(mean, _)| mean > 0.0), "{steps:?}");
    assert!(
        steps
            .iter()
            .all(|&(mean, max)| mean.is_finite() && mean >= 0.0 && max >= mean),
        "{steps:?}"
    );
    // Tags are plain bytes inside the event protobufs.
    let events = std::fs::read_dir(run_dir.join("tensorboard"))
        .unwrap()
        .flatten()
        .map(|e| std::fs::read(e.path()).unwrap())
        .reduce(|mut a, b| {
            a.extend(b);
            a
        })
        .unwrap();
    let has = |tag: &str| events.windows(tag.len()).any(|w| w == tag.as_bytes());
    for tag in [
        "losses/policy_loss",
        "losses/entropy_rel",
        "losses/clipped_share",
        "values/explained_variance",
        "charts/learning_rate",
        "learner/staleness",
        "features/zero_share",
        "optimizer/update_norm_mean",
        "probe/kl_mean",
    ] {
        assert!(has(tag), "no {tag} in the TensorBoard events");
    }
}

#[test]
fn both_workers_train_stats_arrive_and_a_restarted_learner_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path();
    let run_dir = dir.path().join("run");
    let cluster = start_games(logs, 2);
    let mut learner = start_learner(&cluster, logs, "learner", "loop", &run_dir, &[]);
    let mut actor = start_actor(&cluster, logs, "loop", 2, &[]);

    let session = zenoh_session(cluster.endpoint());
    let status = subscribe(&session, "rally/loop/status");
    let stats = subscribe(&session, "rally/loop/stats/**");
    // Declared now, long before the learner's last weights: only the newest sample is kept.
    let weights = session
        .declare_subscriber("rally/loop/weights")
        .with(zenoh::handlers::RingChannel::new(1))
        .wait()
        .expect("a subscription");

    let trained = wait_for("gradients of both workers applied", PATIENCE, || {
        next_status(&status).filter(|s| {
            count(s, "applied_by_worker", "e2e/0") >= 2
                && count(s, "applied_by_worker", "e2e/1") >= 2
        })
    });
    assert!(trained["version"].as_u64().unwrap() >= 4, "{trained}");
    // Each worker records its probe from its 20th gradient and measures it once a second.
    wait_for("a probe measured twice", PATIENCE, || {
        next_status(&status).filter(|s| s["learning"]["probe_kl_mean"].is_number())
    });
    assert!(
        trained["actors_alive"]
            .as_array()
            .unwrap()
            .iter()
            .any(|a| a == "e2e"),
        "{trained}"
    );

    let run = wait_for("the stats of a finished run", PATIENCE, || {
        let sample = stats
            .recv_timeout(Duration::from_millis(200))
            .ok()
            .flatten()?;
        RunStats::decode(sample.payload().to_bytes().as_ref()).ok()
    });
    assert_eq!(run.actor, "e2e");
    assert!(run.worker < 2);
    assert!(run.steps > 0, "{run:?}");
    assert!(!run.end_reason.is_empty(), "{run:?}");

    // (The checkpoint writer's temporary file, `.ckpt-*.tmp.<pid>`, may be there mid-write.)
    let checkpoint = wait_for("a periodic checkpoint", PATIENCE, || {
        std::fs::read_dir(run_dir.join("checkpoints"))
            .ok()?
            .flatten()
            .find(|entry| !entry.file_name().to_string_lossy().starts_with('.'))
    });
    let name = checkpoint.file_name().to_string_lossy().into_owned();
    assert!(
        name.starts_with("ckpt-") && name.ends_with(".safetensors"),
        "{name}"
    );

    // Stop the actor first so that nothing changes the weights after the learner's last word.
    stop_and_count_every_message(&mut actor, &status, 2);
    // Whatever was pushed while training goes; what comes after the stop is the last word.
    while let Ok(Some(_)) = weights.try_recv() {}
    learner.stop(Duration::from_secs(20));
    let before = wait_for("the learner's last weights", PATIENCE, || {
        let sample = weights.recv_timeout(Duration::from_millis(200)).ok()??;
        Weights::decode(sample.payload().to_bytes().as_ref()).ok()
    });

    learning_diagnostics_are_written_and_finite(&run_dir);

    let _resumed = start_learner(&cluster, logs, "learner-resumed", "loop", &run_dir, &[]);
    let after = wait_for("the resumed learner's weights", PATIENCE, || {
        query_weights(&session, "loop")
    });
    assert_eq!(after.version, before.version);
    assert_eq!(after.env_steps, before.env_steps);
    assert_eq!(after.model, before.model);
    assert_eq!(
        after.tensors, before.tensors,
        "parameters differ after resuming"
    );
}

/// Waits until the learner applied 4 updates from worker 0 of actor e2e (and none from worker 1),
/// each of three worker messages: a worker's message covers 6 games x 20 decisions, an update
/// three times that.
fn wait_for_updates_of_three_messages(status: &Subscriber<FifoChannelHandler<Sample>>, what: &str) {
    let trained = wait_for(what, PATIENCE, || {
        next_status(status).filter(|s| count(s, "applied_by_worker", "e2e/0") >= 4)
    });
    assert_eq!(
        count(&trained, "applied_by_worker", "e2e/1"),
        0,
        "{trained}"
    );
    let steps = trained["env_steps"].as_u64().unwrap();
    let applied = trained["updates_applied"].as_u64().unwrap();
    assert!(
        steps > 2 * 120 * applied,
        "{steps} env steps in {applied} updates: {trained}"
    );
}

/// The scaling set-up (docs/scaling.md): with `--reduce-parts 3` the actor's two workers send
/// nothing themselves: the host's reducer puts sums of three of their messages on worker 0's
/// key, the learner applies one update per sum, and on shutdown the last partial sum is
/// counted like any message. The learner's weights go out in bf16, and the actor acts on them.
#[test]
fn an_actor_that_reduces_sends_one_sum_per_three_worker_messages() {
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path();
    let config = dir.path().join("bf16.toml");
    std::fs::write(&config, "[learner]\nweights_dtype = \"bf16\"\n").unwrap();
    let cluster = start_games(logs, 2);
    let bf16 = ["--config", config.to_str().unwrap()];
    let _learner = start_learner(
        &cluster,
        logs,
        "learner",
        "sum",
        &dir.path().join("run"),
        &bf16,
    );
    let mut actor = start_actor(&cluster, logs, "sum", 2, &["--reduce-parts", "3"]);

    let session = zenoh_session(cluster.endpoint());
    let status = subscribe(&session, "rally/sum/status");
    let weights = wait_for("the learner's weights", PATIENCE, || {
        query_weights(&session, "sum")
    });
    assert!(
        weights
            .tensors
            .iter()
            .all(|t| t.dtype == Dtype::Bf16 as i32),
        "weights not in bf16"
    );
    wait_for_updates_of_three_messages(&status, "sums applied");

    // One key (worker 0's) carries every sum.
    let said = stop_and_count_every_message(&mut actor, &status, 1);
    assert!(said.contains("reducer: "), "{said}");
}

/// The host's own steps (docs/scaling.md): with `--local-steps 3` the actor's workers act with
/// the host's copy of the network, which steps with each of their messages; worker 0's key
/// carries what three steps changed, the learner adds each change (the weights move), and on
/// shutdown the last change is counted like any message.
#[test]
fn an_actor_that_steps_itself_sends_one_weights_change_per_three_worker_messages() {
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path();
    let cluster = start_games(logs, 2);
    let _learner = start_learner(
        &cluster,
        logs,
        "learner",
        "local",
        &dir.path().join("run"),
        &[],
    );
    let session = zenoh_session(cluster.endpoint());
    let first = wait_for("the learner's weights", PATIENCE, || {
        query_weights(&session, "local")
    });
    let settings = first
        .optimizer
        .expect("the weights carry the optimizer's settings");
    assert!(settings.lr > 0.0 && settings.alpha > 0.0, "{settings:?}");
    let mut actor = start_actor(&cluster, logs, "local", 2, &["--local-steps", "3"]);
    let status = subscribe(&session, "rally/local/status");
    wait_for_updates_of_three_messages(&status, "changes applied");
    let moved = wait_for("the learner's newer weights", PATIENCE, || {
        query_weights(&session, "local").filter(|w| w.version >= 4)
    });
    assert_ne!(
        moved.tensors, first.tensors,
        "the changes did not move the weights"
    );

    let said = stop_and_count_every_message(&mut actor, &status, 1);
    assert!(said.contains("host steps: "), "{said}");
    assert!(said.contains(" 0 messages refused"), "{said}");
}

#[test]
fn malformed_and_non_finite_gradients_are_dropped_while_training_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path();
    let cluster = start_games(logs, 1);
    let _learner = start_learner(
        &cluster,
        logs,
        "learner",
        "bad",
        &dir.path().join("run"),
        &[],
    );
    let _actor = start_actor(&cluster, logs, "bad", 1, &[]);

    let session = zenoh_session(cluster.endpoint());
    let status = subscribe(&session, "rally/bad/status");
    let receipts = subscribe(&session, "rally/bad/acks/evil/*");
    let weights = wait_for("the learner's weights", PATIENCE, || {
        query_weights(&session, "bad")
    });

    let poisoned = Gradients {
        base_version: weights.version,
        actor: "evil".into(),
        worker: 0,
        model: weights.model.clone(),
        // This learner's: gradients of another incarnation are dropped before the value check.
        incarnation: weights.incarnation,
        env_steps: 5,
        rollouts: 1,
        tensors: weights
            .tensors
            .iter()
            .map(|t| {
                let numel: i64 = t.shape.iter().product();
                Tensor {
                    name: t.name.clone(),
                    shape: t.shape.clone(),
                    dtype: Dtype::F32 as i32,
                    data: f32::NAN.to_le_bytes().repeat(numel as usize),
                }
            })
            .collect(),
        sequence: 7,
        ..Default::default()
    };
    let wrong_model = Gradients {
        model: "not/this-network".into(),
        sequence: 8,
        ..poisoned.clone()
    };
    let put = |key: &str, bytes: Vec<u8>| {
        session
            .put(key, bytes)
            .congestion_control(CongestionControl::Block)
            .wait()
            .expect("a put");
    };
    put(
        "rally/bad/grads/evil/0",
        b"\xff\xff\xff\xff not a protobuf".to_vec(),
    );
    put("rally/bad/grads/evil/0", poisoned.encode_to_vec());
    put("rally/bad/grads/evil/0", wrong_model.encode_to_vec());

    let counted = wait_for("the drops counted in the status", PATIENCE, || {
        next_status(&status).filter(|s| {
            count(s, "dropped", "malformed") >= 1
                && count(s, "dropped", "non_finite") >= 1
                && count(s, "dropped", "wrong_model") >= 1
        })
    });
    let version = counted["version"].as_u64().unwrap();
    assert_eq!(
        count(&counted, "applied_by_worker", "evil/0"),
        0,
        "{counted}"
    );
    // Dropped messages get receipts too (the sender's credit), in order, from this learner;
    // the undecodable one, without a sequence, gets none.
    let acks: Vec<GradientsAck> =
        std::iter::from_fn(|| receipts.recv_timeout(Duration::from_secs(5)).ok().flatten())
            .take(2)
            .map(|sample| {
                GradientsAck::decode(sample.payload().to_bytes().as_ref()).expect("a receipt")
            })
            .collect();
    let sequences: Vec<u64> = acks.iter().map(|ack| ack.sequence).collect();
    assert_eq!(sequences, [7, 8], "{acks:?}");
    assert!(acks
        .iter()
        .all(|ack| ack.incarnation == weights.incarnation));
    wait_for(
        "training to go on after the bad gradients",
        PATIENCE,
        || next_status(&status).filter(|s| s["version"].as_u64().unwrap_or(0) > version),
    );
    let after = wait_for("weights after the drops", PATIENCE, || {
        query_weights(&session, "bad")
    });
    let finite = after.tensors.iter().all(|t| {
        t.data
            .chunks_exact(4)
            .all(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]).is_finite())
    });
    assert!(finite, "NaN reached the shared weights");
}

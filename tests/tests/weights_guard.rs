//! Weights are guarded: a `rally learner` and a `rally actor` train on loopback while an
//! independent zenoh session puts forged weights on the run's weights key (another network,
//! wrong shapes, a NaN, no incarnation, an incarnation that started before the learner). The
//! actor refuses and counts each kind, in its log and in its tally at shutdown, and goes on
//! training on the learner's weights.

use prost::Message;
use rally_proto::bus::Weights;
use rally_tests::{free_port, wait_for, zenoh_session, Service};
use serde_json::Value;
use std::time::Duration;
use zenoh::qos::CongestionControl;
use zenoh::Wait;

const RUN: &str = "guard";
const ACTOR: &str = "guarded";
const MODEL: [&str; 4] = ["--encoder", "mnih", "--image-size", "32"];
const PATIENCE: Duration = Duration::from_secs(60);

fn next_status(sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>) -> Option<Value> {
    let sample = sub
        .recv_timeout(Duration::from_millis(200))
        .ok()
        .flatten()?;
    serde_json::from_slice(&sample.payload().to_bytes()).ok()
}

fn applied(status: &Value) -> u64 {
    status["applied_by_worker"][format!("{ACTOR}/0")]
        .as_u64()
        .unwrap_or(0)
}

fn dropped(status: &Value, reason: &str) -> u64 {
    status["dropped"][reason].as_u64().unwrap_or(0)
}

fn query_weights(session: &zenoh::Session) -> Option<Weights> {
    let replies = session
        .get(format!("rally/{RUN}/weights"))
        .timeout(Duration::from_secs(1))
        .wait()
        .ok()?;
    let reply = replies.recv().ok()?;
    Weights::decode(reply.result().ok()?.payload().to_bytes().as_ref()).ok()
}

/// The forgeries, each with the reason the actor must give. Each claims a far higher version,
/// so that one the actor took would show: its gradients would be dropped by the learner.
fn forgeries(real: &Weights) -> Vec<(&'static str, Weights)> {
    let ahead = Weights {
        version: real.version + 1000,
        ..real.clone()
    };
    let mut wrong_model = ahead.clone();
    wrong_model.model = "paper/discrete".into();
    let mut wrong_shapes = ahead.clone();
    for tensor in &mut wrong_shapes.tensors {
        tensor.shape.reverse();
        tensor.shape.push(1);
    }
    let mut nan = ahead.clone();
    let last = nan.tensors.len() - 1;
    nan.tensors[last].data[..4].copy_from_slice(&f32::NAN.to_le_bytes());
    let mut unnamed = ahead.clone();
    unnamed.incarnation = 0;
    // Another learner that started a second before the real one: a replay, or a stale learner.
    let mut older = ahead.clone();
    older.incarnation = real.incarnation ^ 0x5a5a_5a5a_5a5a_5a5a;
    older.incarnation_started_unix_ns = real.incarnation_started_unix_ns - 1_000_000_000;
    vec![
        ("wrong_model", wrong_model),
        ("mismatch", wrong_shapes),
        ("non_finite", nan),
        ("no_incarnation", unnamed),
        ("old_incarnation", older),
    ]
}

/// Whether the actor logged a refusal of weights for `reason`.
fn refusal_logged(log: &str, reason: &str) -> bool {
    let quoted = format!("\"{reason}\"");
    log.lines()
        .any(|line| line.contains("dropped weights") && line.contains(&quoted))
}

#[test]
fn forged_nan_and_old_incarnation_weights_are_refused_and_training_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path();
    let run_dir = dir.path().join("run");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut learner_args = vec![
        "learner",
        "--run",
        RUN,
        "--run-dir",
        run_dir.to_str().unwrap(),
        "--listen",
        &endpoint,
    ];
    learner_args.extend(MODEL);
    let _learner = Service::start("learner", logs, &learner_args);
    let mut actor_args = vec![
        "actor",
        "--run",
        RUN,
        "--connect",
        &endpoint,
        "--name",
        ACTOR,
        "--workers",
        "1",
        "--local-games",
        "--track",
        "coast",
    ];
    actor_args.extend(MODEL);
    let mut actor = Service::start("actor", logs, &actor_args);

    let session = zenoh_session(&endpoint);
    let status = session
        .declare_subscriber(format!("rally/{RUN}/status"))
        .wait()
        .expect("a status subscription");
    wait_for("the actor's first applied gradients", PATIENCE, || {
        next_status(&status).filter(|s| applied(s) >= 1)
    });
    let real = wait_for("the learner's weights", PATIENCE, || query_weights(&session));
    assert_ne!(real.incarnation, 0, "the learner's weights name no incarnation");

    // One kind at a time: the actor's subscription keeps only the newest sample, so each is
    // put again until the actor has said it refused it (the put may also precede the moment
    // zenoh connects this session to the actor).
    let key = format!("rally/{RUN}/weights");
    for (reason, forged) in forgeries(&real) {
        let bytes = forged.encode_to_vec();
        wait_for(&format!("the actor to refuse {reason} weights"), PATIENCE, || {
            session
                .put(&key, bytes.clone())
                .congestion_control(CongestionControl::Block)
                .wait()
                .expect("a put");
            std::thread::sleep(Duration::from_millis(300));
            refusal_logged(&actor.output(), reason).then_some(())
        });
    }

    // Training goes on, on the learner's weights: more of the actor's gradients are applied and
    // none is dropped as it would be after a forgery had been taken (computed on weights of
    // another incarnation, or ahead of the learner, or NaN).
    let before = wait_for("a status after the forgeries", PATIENCE, || next_status(&status));
    let after = wait_for("more gradients applied after the forgeries", PATIENCE, || {
        next_status(&status).filter(|s| applied(s) >= applied(&before) + 3)
    });
    for reason in ["other_incarnation", "future_version", "non_finite", "mismatch"] {
        assert_eq!(dropped(&after, reason), 0, "{reason}: {after}");
    }
    let log = actor.output();
    let followed: Vec<&str> = log
        .lines()
        .filter(|line| line.contains("following learner incarnation"))
        .collect();
    assert_eq!(followed.len(), 1, "the actor switched learners: {followed:?}");
    let incarnation = after["incarnation"].as_str().expect("the status's incarnation");
    assert_eq!(incarnation, format!("{:016x}", real.incarnation));
    assert!(followed[0].contains(incarnation), "{}", followed[0]);

    // The tally at shutdown names every kind.
    actor.stop(Duration::from_secs(20));
    let log = actor.output();
    let tally = log
        .lines()
        .find(|line| line.contains("weights refused while running"))
        .unwrap_or_else(|| panic!("no refusal tally in the actor's log:\n{log}"));
    for (reason, _) in forgeries(&real) {
        assert!(tally.contains(&format!("\"{reason}\"")), "{reason} missing: {tally}");
    }
}

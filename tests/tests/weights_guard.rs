//! Weights are guarded: a `rally learner` and a `rally actor` train on loopback while a zenoh
//! peer connected to the actor's own session (its listener, as anyone who reaches it could)
//! puts forged weights on the run's weights key: another network, wrong shapes, a NaN, no
//! incarnation, and well-formed copies of the learner's tensors under a new incarnation (start
//! time now, and far in the future), with and without a liveliness token of their own. The
//! actor refuses and counts each kind, in its log and in its tally at shutdown, and goes on
//! training on the learner's weights: the learner keeps applying its gradients; a forger that
//! holds a token is reported by both sides as a second learner.

use prost::Message;
use rally_proto::bus::Weights;
use rally_tests::cluster::LoopbackRun;
use rally_tests::status::{applied, dropped, StatusFeed};
use rally_tests::{query_weights, wait_for, zenoh_session, Service};
use serde_json::Value;
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

const ACTOR: &str = "guarded";
const WORKER: &str = "guarded/0";
const PATIENCE: Duration = Duration::from_secs(60);

fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// The learner's weights under another incarnation id that starts `ahead_ns` from now: what a
/// forger who copied the learner's tensors would put.
fn new_incarnation(real: &Weights, ahead_ns: u64) -> Weights {
    Weights {
        version: real.version + 1000,
        incarnation: real.incarnation ^ 0x5a5a_5a5a_5a5a_5a5a,
        incarnation_started_unix_ns: unix_ns() + ahead_ns,
        ..real.clone()
    }
}

/// A year: far beyond the actor's clock tolerance (60 s).
const FAR_FUTURE_NS: u64 = 365 * 24 * 3600 * 1_000_000_000;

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
    vec![
        ("wrong_model", wrong_model),
        ("mismatch", wrong_shapes),
        ("non_finite", nan),
        ("no_incarnation", unnamed),
        // Well-formed, a new incarnation starting now, but no learner token names it.
        ("not_alive", new_incarnation(real, 0)),
        ("future_start", new_incarnation(real, FAR_FUTURE_NS)),
    ]
}

/// Whether the actor logged a refusal of weights for `reason` (its DropLog line names the
/// reason as a quoted field).
fn refusal_logged(log: &str, reason: &str) -> bool {
    let quoted = format!("\"{reason}\"");
    log.lines()
        .any(|line| line.contains("dropped weights") && line.contains(&quoted))
}

/// Puts `forged` on the weights key from `forger` until the actor has refused it for `reason`
/// (its subscription keeps only the newest sample, and the first puts may precede the moment
/// zenoh connects the forger to the actor).
fn forge_until_refused(
    forger: &zenoh::Session,
    actor: &Service,
    run: &str,
    reason: &str,
    forged: &Weights,
) {
    let key = format!("rally/{run}/weights");
    let bytes = forged.encode_to_vec();
    let mut next_put = std::time::Instant::now();
    wait_for(
        &format!("the actor to refuse {reason} weights"),
        PATIENCE,
        || {
            // The refusal is the readiness: put again, at most every 300 ms, until it shows.
            if std::time::Instant::now() >= next_put {
                forger
                    .put(&key, bytes.clone())
                    .congestion_control(CongestionControl::Block)
                    .wait()
                    .expect("a put");
                next_put = std::time::Instant::now() + Duration::from_millis(300);
            }
            refusal_logged(&actor.output(), reason).then_some(())
        },
    );
}

/// A learner, a game, and an actor that also listens on a loopback port of its own; the
/// actor's endpoint; the feed; the learner's weights once the actor trains.
struct Guarded {
    run: LoopbackRun,
    _game: Vec<Service>,
    learner: Service,
    actor: Service,
    actor_endpoint: String,
    _watch: zenoh::Session,
    feed: StatusFeed,
    real: Weights,
}

fn start(dir: &std::path::Path, run: &str) -> Guarded {
    let run = LoopbackRun::new(dir, run, 1);
    let game = run.start_games();
    let learner = run.start_learner("learner", &[]);
    let mut actor = run.start_actor_with("actor", ACTOR, 1, &["--listen", "tcp/127.0.0.1:0"]);
    let actor_endpoint = actor.bus_endpoint("tcp");
    let watch = zenoh_session(run.endpoint());
    let feed = StatusFeed::subscribe(&watch, &run.run);
    feed.wait("the actor's first applied gradients", PATIENCE, |s| {
        applied(s, WORKER) >= 1
    });
    let real = wait_for("the learner's weights", PATIENCE, || {
        query_weights(&watch, &run.run)
    });
    assert_ne!(
        real.incarnation, 0,
        "the learner's weights name no incarnation"
    );
    Guarded {
        run,
        _game: game,
        learner,
        actor,
        actor_endpoint,
        _watch: watch,
        feed,
        real,
    }
}

/// Training goes on on the learner's weights: more of the actor's gradients are applied, none
/// is dropped as it would be after a forgery had been taken (computed on weights of another
/// incarnation, ahead of the learner, or NaN), and the learner sees no worker follow another
/// incarnation.
fn training_goes_on(guarded: &Guarded) -> Value {
    let before = guarded
        .feed
        .wait("a status after the forgeries", PATIENCE, |_| true);
    let after = guarded.feed.wait(
        "more gradients applied after the forgeries",
        PATIENCE,
        |s| applied(s, WORKER) >= applied(&before, WORKER) + 3,
    );
    for reason in [
        "other_incarnation",
        "future_version",
        "non_finite",
        "mismatch",
    ] {
        assert_eq!(dropped(&after, reason), 0, "{reason}: {after}");
    }
    assert_eq!(
        after["following_other_incarnation"],
        serde_json::json!({}),
        "{after}"
    );
    assert_eq!(
        after["incarnation"].as_str(),
        Some(format!("{:016x}", guarded.real.incarnation).as_str())
    );
    after
}

#[test]
fn forged_weights_on_the_actors_own_session_are_refused_and_training_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let mut guarded = start(dir.path(), "guard");
    let forger = zenoh_session(&guarded.actor_endpoint);
    for (reason, forged) in forgeries(&guarded.real) {
        forge_until_refused(&forger, &guarded.actor, &guarded.run.run, reason, &forged);
    }
    training_goes_on(&guarded);

    // The tally at shutdown names every kind.
    guarded.actor.stop(Duration::from_secs(20));
    let log = guarded.actor.output();
    let tally = log
        .lines()
        .find(|line| line.contains("weights refused while running"))
        .unwrap_or_else(|| panic!("no refusal tally in the actor's log:\n{log}"));
    for (reason, _) in forgeries(&guarded.real) {
        assert!(
            tally.contains(&format!("\"{reason}\"")),
            "{reason} missing: {tally}"
        );
    }
}

/// A forger that also declares a learner token for its incarnation is a second learner under
/// the run's name: the actor keeps the learner it follows while that one's token lives, and
/// both the learner (status, log) and the actor (log) report two learners.
#[test]
fn a_second_live_learner_does_not_take_the_actor_and_both_sides_report_it() {
    let dir = tempfile::tempdir().unwrap();
    let guarded = start(dir.path(), "twolearners");
    let forger = zenoh_session(&guarded.actor_endpoint);
    let forged = new_incarnation(&guarded.real, 0);
    let forged_id = format!("{:016x}", forged.incarnation);
    let _token = forger
        .liveliness()
        .declare_token(format!(
            "rally/{}/alive/learner/{forged_id}",
            guarded.run.run
        ))
        .wait()
        .expect("a liveliness token");
    forge_until_refused(
        &forger,
        &guarded.actor,
        &guarded.run.run,
        "followed_alive",
        &forged,
    );
    let reported = guarded
        .feed
        .wait("the learner to report the second learner", PATIENCE, |s| {
            s["other_learners_alive"]
                .as_array()
                .is_some_and(|ids| ids.iter().any(|id| id.as_str() == Some(&forged_id)))
        });
    assert_eq!(
        reported["other_learners_alive"].as_array().unwrap().len(),
        1
    );
    for side in [&guarded.actor, &guarded.learner] {
        let log = side.output();
        assert!(
            log.lines()
                .any(|l| l.contains("ERROR") && l.contains(&forged_id)),
            "no error naming the second learner:\n{log}"
        );
    }
    training_goes_on(&guarded);
}

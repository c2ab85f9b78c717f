//! deploy/zenoh-acl.json5 for real: a `rally learner` and a `rally actor`, each with its own
//! copy of the file (its role's user name), train as usual. Peers with an actor's or a
//! monitor's credentials then try what their roles may not: an actor's put on the weights key
//! does not reach a subscriber while its gradients do, and nothing a monitor puts arrives
//! anywhere, while it still reads the status.

use rally_tests::cluster::LoopbackRun;
use rally_tests::require::{need, Need};
use rally_tests::status::{applied, dropped, StatusFeed};
use rally_tests::tls::make_certificates;
use rally_tests::{wait_for, Service};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::Wait;

const RUN: &str = "acl";
const PATIENCE: Duration = Duration::from_secs(60);

/// deploy/zenoh-acl.json5 for `role`: its credentials, and the test's certificates and
/// dictionary in place of /etc/rally's. Panics if the file no longer has what is replaced.
fn role_config(dir: &Path, role: &str) -> PathBuf {
    let template = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/zenoh-acl.json5");
    let mut text = std::fs::read_to_string(&template).unwrap();
    let etc = format!("{}/", dir.join("tls").display());
    let users = dir.join("users.txt").display().to_string();
    let replacements = [
        ("/etc/rally/tls/", etc.as_str()),
        ("/etc/rally/zenoh-users.txt", users.as_str()),
        ("user: \"learner\"", &format!("user: \"{role}\"")),
        (
            "password: \"CHANGE-ME\"",
            &format!("password: \"{role}-secret\""),
        ),
    ];
    for (from, to) in replacements {
        assert!(text.contains(from), "{} lacks {from}", template.display());
        text = text.replace(from, to);
    }
    let path = dir.join(format!("{role}.json5"));
    std::fs::write(&path, text).unwrap();
    path
}

/// A zenoh peer with `role`'s copy of the file, listening on `listen` (or nowhere) and
/// connecting to `connect` (or nothing).
fn peer(dir: &Path, role: &str, listen: Option<&str>, connect: Option<&str>) -> zenoh::Session {
    let mut config = zenoh::Config::from_file(role_config(dir, role)).unwrap();
    let list = |endpoint: Option<&str>| match endpoint {
        Some(endpoint) => format!("[\"{endpoint}\"]"),
        None => "[]".into(),
    };
    for (key, value) in [
        ("mode", "\"peer\"".to_string()),
        ("scouting/multicast/enabled", "false".into()),
        ("listen/endpoints", list(listen)),
        ("connect/endpoints", list(connect)),
    ] {
        config.insert_json5(key, &value).unwrap();
    }
    zenoh::open(config).wait().expect("a zenoh session")
}

fn connected(session: &zenoh::Session) -> bool {
    session.info().peers_zid().wait().count() > 0
}

/// Puts `payload` on `key` once a subscriber is known to match it (so that what does not
/// arrive was stopped on the way, not never sent).
fn put_when_matched(session: &zenoh::Session, key: &str, payload: &str) {
    let publisher = session
        .declare_publisher(key.to_string())
        .congestion_control(CongestionControl::Block)
        .wait()
        .unwrap();
    wait_for(&format!("a subscriber matching {key}"), PATIENCE, || {
        publisher
            .matching_status()
            .wait()
            .ok()
            .filter(|status| status.matching())
    });
    publisher.put(payload.to_string()).wait().unwrap();
}

/// Every (key, payload) received within `window`.
fn received(
    sub: &Subscriber<FifoChannelHandler<Sample>>,
    window: Duration,
) -> Vec<(String, String)> {
    let deadline = Instant::now() + window;
    let mut got = Vec::new();
    while Instant::now() < deadline {
        if let Ok(Some(sample)) = sub.recv_timeout(Duration::from_millis(100)) {
            let payload = String::from_utf8_lossy(&sample.payload().to_bytes()).into_owned();
            got.push((sample.key_expr().to_string(), payload));
        }
    }
    got
}

#[test]
#[cfg_attr(
    not(rally_require_openssl),
    ignore = "needs openssl for the test certificates: RALLY_REQUIRE=openssl runs it"
)]
fn acl_refuses_an_actors_weights_and_a_monitors_puts_while_training_goes_on() {
    need(Need::Openssl);
    let dir = tempfile::tempdir().unwrap();
    let dir = dir.path();
    std::fs::create_dir_all(dir.join("tls")).unwrap();
    make_certificates(&dir.join("tls")).expect("the test certificates (openssl)");
    std::fs::write(
        dir.join("users.txt"),
        "learner:learner-secret\nactor:actor-secret\nmonitor:monitor-secret\n",
    )
    .unwrap();

    // A real learner and actor, each with its role's file: training as usual.
    // QUIC runs over UDP: its port comes from the OS for UDP (a port probed free for TCP, as
    // this test once took, may be another process's UDP port: the learner then cannot listen).
    let mut run = LoopbackRun::new(dir, RUN, 1);
    run.bus_protocol = "quic";
    let _games = run.start_games();
    let learner_config = role_config(dir, "learner");
    let actor_config = role_config(dir, "actor");
    let _learner = run.start_learner(
        "learner",
        &["--zenoh-config", learner_config.to_str().unwrap()],
    );
    let _actor: Service = run.start_actor_with(
        "actor",
        "e2e",
        1,
        &["--zenoh-config", actor_config.to_str().unwrap()],
    );

    // A monitor reads the status...
    let monitor = wait_for("a monitor's session with the learner", PATIENCE, || {
        let session = peer(dir, "monitor", None, Some(run.endpoint()));
        connected(&session).then_some(session)
    });
    let feed = StatusFeed::subscribe(&monitor, RUN);
    let trained = feed.wait("the actor's gradients applied", PATIENCE, |s| {
        applied(s, "e2e/0") >= 2
    });
    eprintln!("trained under the ACL: {trained}");
    // ... but its gradients do not reach the learner, where an actor's do (and are counted).
    put_when_matched(
        &monitor,
        &format!("rally/{RUN}/grads/monitor/0"),
        "not gradients",
    );
    let actor_peer = wait_for("an actor peer's session with the learner", PATIENCE, || {
        let session = peer(dir, "actor", None, Some(run.endpoint()));
        connected(&session).then_some(session)
    });
    put_when_matched(
        &actor_peer,
        &format!("rally/{RUN}/grads/intruder/0"),
        "not gradients",
    );
    let counted = feed.wait("the actor peer's bytes counted", PATIENCE, |s| {
        dropped(s, "malformed") >= 1
    });
    let settled = feed.latest(Duration::from_secs(2)).unwrap_or(counted);
    assert_eq!(
        dropped(&settled, "malformed"),
        1,
        "a monitor's put arrived: {settled}"
    );
    assert_eq!(applied(&settled, "monitor/0"), 0, "{settled}");

    // A subscriber to everything of the run (as an actor is to the weights), protected by its
    // own copy of the file; peers with each role's credentials connect to it.
    let listener = peer(dir, "actor", Some("quic/127.0.0.1:0"), None);
    let endpoint = listener
        .info()
        .locators()
        .wait()
        .first()
        .map(ToString::to_string)
        .expect("the listener's endpoint");
    let everything = listener
        .declare_subscriber(format!("rally/{RUN}/**"))
        .wait()
        .unwrap();
    let connect = |role: &str| {
        wait_for(&format!("a {role} peer's session"), PATIENCE, || {
            let session = peer(dir, role, None, Some(&endpoint));
            connected(&session).then_some(session)
        })
    };
    let (as_learner, as_actor, as_monitor) =
        (connect("learner"), connect("actor"), connect("monitor"));
    let key = |suffix: &str| format!("rally/{RUN}/{suffix}");
    put_when_matched(&as_actor, &key("weights"), "forged by an actor");
    put_when_matched(&as_actor, &key("status"), "status by an actor");
    // A receipt forged for another actor would let it send past its credit.
    put_when_matched(&as_actor, &key("acks/e2e/0"), "receipt by an actor");
    put_when_matched(&as_monitor, &key("weights"), "forged by a monitor");
    put_when_matched(
        &as_monitor,
        &key("grads/monitor/0"),
        "gradients by a monitor",
    );
    put_when_matched(&as_monitor, &key("stats/monitor/0"), "stats by a monitor");
    // What each role may publish, sent after the refused puts on the same links.
    put_when_matched(&as_actor, &key("grads/e2e/0"), "gradients by an actor");
    put_when_matched(&as_learner, &key("weights"), "weights by the learner");
    put_when_matched(&as_learner, &key("acks/e2e/0"), "receipt by the learner");
    let got = received(&everything, Duration::from_secs(3));
    eprintln!("the subscriber received {got:?}");
    let payloads: Vec<&str> = got.iter().map(|(_, payload)| payload.as_str()).collect();
    assert!(payloads.contains(&"gradients by an actor"), "{got:?}");
    assert!(payloads.contains(&"weights by the learner"), "{got:?}");
    assert!(payloads.contains(&"receipt by the learner"), "{got:?}");
    for refused in [
        "forged by an actor",
        "status by an actor",
        "receipt by an actor",
        "forged by a monitor",
        "gradients by a monitor",
        "stats by a monitor",
    ] {
        assert!(!payloads.contains(&refused), "{refused:?} arrived: {got:?}");
    }
}

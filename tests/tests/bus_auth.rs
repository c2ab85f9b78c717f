//! A protected bus: a `rally learner` whose zenoh config (deploy/zenoh-secure.json5's keys)
//! accepts QUIC links only (TLS 1.3 inside) and requires a user/password from its dictionary.
//! A peer with the right credentials sees the status and its gradients reach the learner;
//! peers with no or wrong credentials get no session, and what they publish is never received.

use rally_tests::require::{need, Need};
use rally_tests::tls::make_certificates;
use rally_tests::{wait_for, Service};
use serde_json::Value;
use std::path::Path;
use std::time::{Duration, Instant};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

const RUN: &str = "auth";
const PATIENCE: Duration = Duration::from_secs(60);

/// The `transport` section of a protected peer: QUIC only, and `credentials` (user, password)
/// if any; the learner's also names its certificate and the dictionary it accepts.
fn transport(dir: &Path, credentials: Option<(&str, &str)>, learner: bool) -> String {
    let file = |name: &str| format!("{:?}", dir.join(name).to_str().unwrap());
    let mut tls = format!("root_ca_certificate: {}", file("ca.pem"));
    let mut usrpwd = String::new();
    if let Some((user, password)) = credentials {
        usrpwd = format!("user: {user:?}, password: {password:?}");
    }
    if learner {
        tls += &format!(
            ", listen_private_key: {}, listen_certificate: {}",
            file("learner-key.pem"),
            file("learner.pem")
        );
        usrpwd += &format!(", dictionary_file: {}", file("users.txt"));
    }
    format!(
        "{{ link: {{ protocols: [\"quic\"], tls: {{ {tls} }} }}, auth: {{ usrpwd: {{ {} }} }} }}",
        usrpwd.trim_start_matches(", ")
    )
}

/// A peer session that connects to `endpoint` and listens nowhere. It gives up waiting for the
/// connection after 3 s but stays open (exit_on_failure false), as an intruder's would.
fn peer(dir: &Path, endpoint: &str, credentials: Option<(&str, &str)>) -> zenoh::Session {
    let mut config = zenoh::Config::default();
    for (key, value) in [
        ("mode", "\"peer\"".to_string()),
        ("scouting/multicast/enabled", "false".into()),
        ("listen/endpoints", "[]".into()),
        ("connect/endpoints", format!("[\"{endpoint}\"]")),
        ("connect/timeout_ms", "3000".into()),
        ("connect/exit_on_failure", "false".into()),
        ("transport", transport(dir, credentials, false)),
    ] {
        config
            .insert_json5(key, &value)
            .unwrap_or_else(|e| panic!("zenoh config {key} = {value}: {e}"));
    }
    zenoh::open(config).wait().expect("a zenoh session")
}

fn connected_peers(session: &zenoh::Session) -> usize {
    session.info().peers_zid().wait().count()
}

fn put(session: &zenoh::Session, key: &str, payload: &[u8]) {
    session
        .put(key, payload.to_vec())
        .congestion_control(CongestionControl::Block)
        .wait()
        .expect("a put");
}

fn count(status: &Value, section: &str, key: &str) -> u64 {
    status[section][key].as_u64().unwrap_or(0)
}

#[test]
#[cfg_attr(
    not(rally_require_openssl),
    ignore = "needs openssl for the test certificates: RALLY_REQUIRE=openssl runs it"
)]
fn only_peers_with_credentials_reach_a_protected_learner() {
    need(Need::Openssl);
    let dir = tempfile::tempdir().unwrap();
    let dir = dir.path();
    make_certificates(dir).expect("the test certificates (openssl)");
    std::fs::write(
        dir.join("users.txt"),
        "learner:learner-secret\nactor:actor-secret\n",
    )
    .unwrap();
    let learner_config = dir.join("learner.json5");
    std::fs::write(
        &learner_config,
        format!(
            "{{ transport: {} }}",
            transport(dir, Some(("learner", "learner-secret")), true)
        ),
    )
    .unwrap();
    // Port 0 for UDP: the OS's choice, reported by the learner.
    let mut learner = Service::start(
        "learner",
        dir,
        &[
            "learner",
            "--run",
            RUN,
            "--run-dir",
            dir.join("run").to_str().unwrap(),
            "--listen",
            "quic/127.0.0.1:0",
            "--zenoh-config",
            learner_config.to_str().unwrap(),
            "--encoder",
            "mnih",
            "--image-size",
            "32",
        ],
    );

    let endpoint = learner.bus_endpoint("quic");

    // The right credentials: a session, and the learner's status.
    let started = Instant::now();
    let friend = wait_for("a session with the learner", PATIENCE, || {
        let session = peer(dir, &endpoint, Some(("actor", "actor-secret")));
        (connected_peers(&session) > 0).then_some(session)
    });
    let status = friend
        .declare_subscriber(format!("rally/{RUN}/status"))
        .wait()
        .unwrap();
    let next_status = || -> Option<Value> {
        let sample = status.recv_timeout(Duration::from_millis(200)).ok()??;
        serde_json::from_slice(&sample.payload().to_bytes()).ok()
    };
    wait_for("the learner's status", PATIENCE, next_status);
    eprintln!(
        "authenticated peer saw the status after {:?}",
        started.elapsed()
    );

    // No credentials, and a wrong password: no session, and their gradients go nowhere. They
    // send bytes that would count as `malformed`; the friend sends the same below.
    let intruders = [
        peer(dir, &endpoint, None),
        peer(dir, &endpoint, Some(("actor", "guessed"))),
    ];
    for (index, intruder) in intruders.iter().enumerate() {
        assert_eq!(
            connected_peers(intruder),
            0,
            "intruder {index} got a session"
        );
        for _ in 0..5 {
            put(
                intruder,
                &format!("rally/{RUN}/grads/intruder/{index}"),
                b"not gradients",
            );
        }
    }

    // The friend's bytes do arrive (and are counted): the learner is listening, so the
    // intruders' silence below is the authentication's doing.
    put(
        &friend,
        &format!("rally/{RUN}/grads/friend/0"),
        b"not gradients",
    );
    let counted = wait_for("the friend's gradients counted", PATIENCE, || {
        next_status().filter(|s| count(s, "dropped", "malformed") >= 1)
    });
    let settle = Instant::now() + Duration::from_secs(3);
    let mut last = counted;
    while Instant::now() < settle {
        if let Some(status) = next_status() {
            last = status;
        }
    }
    assert_eq!(count(&last, "dropped", "malformed"), 1, "{last}");
    assert_eq!(last["gradients_received"].as_u64(), Some(1), "{last}");
    for intruder in &intruders {
        assert_eq!(
            connected_peers(intruder),
            0,
            "an intruder got a session later"
        );
    }
}

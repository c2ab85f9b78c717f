//! A client written against zenoh alone (no rally crate) sees the learner's status version
//! advance: the status key is readable by any zenoh tool.

use rally_tests::{wait_for, zenoh_session, Service};
use std::time::Duration;
use zenoh::Wait;

#[test]
fn a_plain_zenoh_subscriber_sees_the_version_advance() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let model = ["--encoder", "mnih", "--image-size", "32"];
    let run_dir_arg = run_dir.to_str().unwrap();
    let mut learner_args = vec![
        "learner",
        "--run",
        "plain",
        "--run-dir",
        run_dir_arg,
        "--listen",
        "tcp/127.0.0.1:0",
    ];
    learner_args.extend(model);
    let mut learner = Service::start("learner", dir.path(), &learner_args);
    let endpoint = learner.bus_endpoint("tcp");
    let mut actor_args = vec![
        "actor",
        "--run",
        "plain",
        "--connect",
        &endpoint,
        "--name",
        "solo",
        "--workers",
        "1",
        "--local-games",
        "--track",
        "coast",
    ];
    actor_args.extend(model);
    let _actor = Service::start("actor", dir.path(), &actor_args);

    let session = zenoh_session(&endpoint);
    let status = session
        .declare_subscriber("rally/plain/status")
        .wait()
        .expect("a status subscription");
    let read_version = || -> Option<u64> {
        let sample = status
            .recv_timeout(Duration::from_millis(200))
            .ok()
            .flatten()?;
        let text = String::from_utf8(sample.payload().to_bytes().into_owned()).ok()?;
        let json: serde_json::Value = serde_json::from_str(&text).ok()?;
        json.get("version")?.as_u64()
    };
    let first = wait_for("a first status", Duration::from_secs(30), read_version);
    let later = wait_for(
        "a status with a higher version",
        Duration::from_secs(30),
        || read_version().filter(|v| *v > first),
    );
    assert!(later > first);
}

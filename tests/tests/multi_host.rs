//! A cluster across three "hosts": Linux network namespaces with their own addresses, joined
//! by veth pairs (learner <-> actor a, learner <-> actor b, learner <-> this test), over real
//! TCP. Each actor host runs its game server on its own loopback. Cutting actor b's link leaves
//! the learner and actor a training; putting it back makes b rejoin.
//!
//! Needs root (or CAP_NET_ADMIN) for `ip netns`: runs when RALLY_REQUIRE names `netns` (.ci/run
//! does), skipped otherwise (tests/src/require.rs).

use rally_tests::cluster::{start_actor_host, SMALL_MODEL as MODEL};
use rally_tests::netlab::NetLab;
use rally_tests::require::{need, Need};
use rally_tests::status::{alive, applied, version};
use rally_tests::{wait_for, zenoh_session, Service};
use serde_json::Value;
use std::path::Path;
use std::time::{Duration, Instant};
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::Wait;

const RUN: &str = "hosts";
const PATIENCE: Duration = Duration::from_secs(60);
/// zenoh's default link lease: a peer that is cut off is declared gone after this.
const LEASE: Duration = Duration::from_secs(10);

fn next_status(sub: &Subscriber<FifoChannelHandler<Sample>>) -> Option<Value> {
    let sample = sub.recv_timeout(Duration::from_millis(200)).ok()??;
    serde_json::from_slice(&sample.payload().to_bytes()).ok()
}

/// The namespaces `names`, or a failure saying why they cannot be made.
fn lab(names: &[&str], base: u32) -> NetLab {
    need(Need::Netns);
    NetLab::new(names, base)
        .unwrap_or_else(|why| panic!("cannot make the network namespaces: {why}"))
}

#[test]
#[cfg_attr(
    not(rally_require_netns),
    ignore = "needs root for network namespaces: RALLY_REQUIRE=netns runs it"
)]
fn actors_on_two_hosts_train_and_one_cut_off_rejoins() {
    // Hosts 0 learner, 1 a, 2 b. Links 1: learner-a, 2: learner-b, 3: learner-this test.
    let mut lab = lab(&["learner", "a", "b"], 100 + std::process::id() % 50);
    lab.link(0, Some(1)).unwrap();
    lab.link(0, Some(2)).unwrap();
    lab.link(0, None).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path();
    let run_dir = logs.join("run");
    let mut learner_args = vec![
        "learner",
        "--run",
        RUN,
        "--run-dir",
        run_dir.to_str().unwrap(),
        "--listen",
        "tcp/0.0.0.0:7447",
    ];
    learner_args.extend(MODEL);
    let _learner = Service::start_in_netns(lab.netns(0), "learner", logs, &learner_args);
    let to_learner = |link| format!("tcp/{}:7447", lab.address(link, 1));
    let _host_a = start_actor_host(lab.netns(1), RUN, &["--connect", &to_learner(1)], "a", logs);
    let host_b = start_actor_host(lab.netns(2), RUN, &["--connect", &to_learner(2)], "b", logs);

    let session = zenoh_session(&to_learner(3));
    let status = session
        .declare_subscriber(format!("rally/{RUN}/status"))
        .wait()
        .unwrap();

    let both = wait_for("gradients from both hosts applied", PATIENCE, || {
        next_status(&status).filter(|s| applied(s, "a/0") >= 2 && applied(s, "b/0") >= 2)
    });
    eprintln!("both hosts training: {both}");

    // Cut b off. The learner must notice (b's liveliness goes after the lease) and go on
    // applying a's gradients.
    lab.set_link(2, false);
    let cut_at = Instant::now();
    let at_cut = both;
    let gone = wait_for("b to be declared gone", LEASE + PATIENCE, || {
        next_status(&status).filter(|s| !alive(s, "b"))
    });
    eprintln!(
        "b gone after {:?}; meanwhile version {} -> {}, a/0 {} -> {}",
        cut_at.elapsed(),
        version(&at_cut),
        version(&gone),
        applied(&at_cut, "a/0"),
        applied(&gone, "a/0")
    );
    let b_while_cut = applied(&gone, "b/0");
    let advanced = wait_for("training to go on without b", PATIENCE, || {
        next_status(&status).filter(|s| {
            version(s) >= version(&gone) + 3 && applied(s, "a/0") > applied(&gone, "a/0")
        })
    });
    assert_eq!(
        applied(&advanced, "b/0"),
        b_while_cut,
        "gradients of b applied while its link was down: {advanced}"
    );
    eprintln!(
        "trained without b, {:?} after the cut: {advanced}",
        cut_at.elapsed()
    );
    assert!(version(&advanced) > version(&at_cut));

    // Reconnect b: it rejoins and its gradients are applied again.
    lab.set_link(2, true);
    let back_at = Instant::now();
    let rejoined = wait_for("b to rejoin and train", PATIENCE, || {
        next_status(&status).filter(|s| alive(s, "b") && applied(s, "b/0") >= b_while_cut + 2)
    });
    eprintln!("b rejoined after {:?}: {rejoined}", back_at.elapsed());
    // Whether b had to open a fresh session (actor/src/link.rs): rare, and healed if so.
    let reopened = host_b[1].output().contains("opening a fresh session");
    eprintln!("b reopened its bus session: {reopened}");
}

/// deploy/zenohd.json5's router (here, in this test's namespace) joins a learner and an actor
/// that have no route to each other: each host is linked to the router's host only.
#[test]
#[cfg_attr(
    not(rally_require_netns),
    ignore = "needs root for network namespaces: RALLY_REQUIRE=netns runs it"
)]
fn a_router_joins_a_learner_and_an_actor_that_cannot_reach_each_other() {
    // Hosts 0 learner, 1 a. Links 1: learner-router, 2: a-router.
    let mut lab = lab(&["learner", "a"], 150 + std::process::id() % 50);
    lab.link(0, None).unwrap();
    lab.link(1, None).unwrap();
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/zenohd.json5");
    let mut config = zenoh::Config::from_file(&file)
        .unwrap_or_else(|e| panic!("{} is not a zenoh config: {e}", file.display()));
    // The file's port 7447 may be taken on this machine: the OS picks one (the rest of the file
    // is what is tested), and the router says which.
    config
        .insert_json5("listen/endpoints", "[\"tcp/0.0.0.0:0\"]")
        .unwrap();
    let router = zenoh::open(config).wait().expect("the router");
    let locators = router.info().locators().wait();
    let port: u16 = locators
        .iter()
        .find_map(|locator| locator.address().as_str().rsplit_once(':')?.1.parse().ok())
        .unwrap_or_else(|| panic!("the router reports no port: {locators:?}"));

    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path();
    let to_router = |link| format!("tcp/{}:{port}", lab.address(link, 2));
    let run_dir = logs.join("run");
    let mut learner_args = vec![
        "learner",
        "--run",
        RUN,
        "--run-dir",
        run_dir.to_str().unwrap(),
        "--connect",
    ];
    let learner_connect = to_router(1);
    learner_args.push(&learner_connect);
    learner_args.extend(MODEL);
    let region = |name: &str| {
        let path = logs.join(format!("{name}.json5"));
        std::fs::write(&path, format!("{{ region_name: \"{name}\" }}")).unwrap();
        path.to_str().unwrap().to_string()
    };
    let (learner_region, actor_region) = (region("learner"), region("actors"));
    learner_args.extend(["--zenoh-config", &learner_region]);
    let _learner = Service::start_in_netns(lab.netns(0), "learner", logs, &learner_args);
    let _host_a = start_actor_host(
        lab.netns(1),
        RUN,
        &["--connect", &to_router(2), "--zenoh-config", &actor_region],
        "a",
        logs,
    );

    let status = router
        .declare_subscriber(format!("rally/{RUN}/status"))
        .wait()
        .unwrap();
    let trained = wait_for("a's gradients applied through the router", PATIENCE, || {
        next_status(&status).filter(|s| applied(s, "a/0") >= 2 && alive(s, "a"))
    });
    eprintln!("trained through the router: {trained}");
}

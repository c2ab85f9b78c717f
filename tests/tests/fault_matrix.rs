//! The fault matrix (docs/reliability.md) with real processes: `kill -9` of a game server, of
//! an actor and of the learner, each started again with the same command, and a silent cut of
//! an actor host's network (packets dropped, links up: only zenoh's lease notices) and its
//! healing, and an actor's session that hears nothing from a live learner (reopened). Each case prints how long the cluster took to recover (the first gradient applied
//! from the part that failed), the updates lost and whether learning went on, and asserts them.
//!
//! The network case needs root for `ip netns` and iptables: it runs when RALLY_REQUIRE names
//! `netns` (.ci/run does) and is skipped otherwise (tests/src/require.rs). Each test takes 15-30 s (debug build, 2 cores).

use prost::Message;
use rally_proto::bus::Weights;
use rally_tests::cluster::{start_actor_host, LoopbackRun};
use rally_tests::netlab::NetLab;
use rally_tests::require::{need, Need};
use rally_tests::status::{
    alive, applied, dropped, dropped_total, updates_applied, version, StatusFeed,
};
use rally_tests::{query_weights, wait_for, zenoh_session, Service};
use serde_json::Value;
use std::time::{Duration, Instant};
use zenoh::Wait;

const PATIENCE: Duration = Duration::from_secs(60);
/// How long a killed game server or actor may take to be working again after its restart
/// (process start, reconnection backoff, a first rollout), on a small shared machine.
const PART_RECOVERY: Duration = Duration::from_secs(30);
/// The issue's "done when": a learner killed and started again trains within 10 s.
const LEARNER_RECOVERY: Duration = Duration::from_secs(10);

/// What one fault cost, printed in the form of docs/reliability.md's table.
struct Recovery {
    case: &'static str,
    /// From the restart (or the healing) to the first gradient applied from the failed part.
    recover: Duration,
    /// Weights versions the learner went back (0 unless the learner itself was lost).
    versions_lost: u64,
    /// Gradients the learner dropped between the fault and the recovery, by reason.
    drops: Value,
    /// Version when the part failed and when it was back.
    versions: (u64, u64),
}

impl Recovery {
    fn print(&self) {
        eprintln!(
            "FAULT {}: recovered {:.1} s after the restart (or healing); versions lost {}; drops meanwhile {}; \
             version {} -> {}",
            self.case,
            self.recover.as_secs_f64(),
            self.versions_lost,
            self.drops,
            self.versions.0,
            self.versions.1
        );
    }
}

/// The drop counts of `after` less those of `before` (same learner process), non-zero only.
fn drops_between(before: &Value, after: &Value) -> Value {
    let mut delta = serde_json::Map::new();
    if let Some(reasons) = after["dropped"].as_object() {
        for (reason, count) in reasons {
            let grew = count
                .as_u64()
                .unwrap_or(0)
                .saturating_sub(dropped(before, reason));
            if grew > 0 {
                delta.insert(reason.clone(), grew.into());
            }
        }
    }
    Value::Object(delta)
}

/// A game server and then the actor, each killed with SIGKILL and started again the same
/// way (the game on the same port): the other worker trains on meanwhile, the failed part's
/// gradients are applied again, and the weights version never goes back.
#[test]
fn fault_killed_game_and_killed_actor_are_restarted_and_training_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let run = LoopbackRun::new(dir.path(), "faults", 2);
    let mut games = run.start_games();
    let _learner = run.start_learner("learner", &[]);
    let mut actor = run.start_actor("actor", "e2e", 2);
    let session = zenoh_session(run.endpoint());
    let feed = StatusFeed::subscribe(&session, &run.run);
    feed.wait("both workers training", PATIENCE, |s| {
        applied(s, "e2e/0") >= 2 && applied(s, "e2e/1") >= 2
    });

    // kill -9 the game of worker 1; its worker loses the connection and retries.
    let before_kill = feed.wait("a status before the kill", PATIENCE, |_| true);
    games[1].kill();
    let killed_at = Instant::now();
    // The outage is under way once worker 0 has finished two more rollouts: anything worker 1
    // sent before the kill has been applied by then.
    let at_kill = feed.wait("worker 0 training on during the outage", PATIENCE, |s| {
        applied(s, "e2e/0") >= applied(&before_kill, "e2e/0") + 2
    });
    games[1] = run.start_game(1, "game-1-restarted");
    let restarted = Instant::now();
    let back = feed.wait("worker 1 training on the restarted game", PATIENCE, |s| {
        applied(s, "e2e/1") > applied(&at_kill, "e2e/1")
    });
    let game = Recovery {
        case: "game kill -9",
        recover: restarted.elapsed(),
        versions_lost: 0,
        drops: drops_between(&at_kill, &back),
        versions: (version(&at_kill), version(&back)),
    };
    game.print();
    eprintln!(
        "  worker 0 applied {} -> {} during the {:.1} s outage",
        applied(&at_kill, "e2e/0"),
        applied(&back, "e2e/0"),
        (restarted - killed_at).as_secs_f64()
    );
    assert!(game.recover <= PART_RECOVERY, "game recovery too slow");
    assert!(version(&back) > version(&at_kill));
    assert!(applied(&back, "e2e/0") > applied(&at_kill, "e2e/0"));

    // kill -9 the actor: its liveliness token goes with its TCP connection.
    actor.kill();
    let killed_at = Instant::now();
    let gone = feed.wait("the killed actor declared gone", PATIENCE, |s| {
        !alive(s, "e2e")
    });
    let noticed = killed_at.elapsed();
    let at_kill = feed.latest(Duration::from_millis(1200)).unwrap_or(gone);
    let _actor = run.start_actor("actor-restarted", "e2e", 2);
    let restarted = Instant::now();
    let back = feed.wait("the restarted actor's gradients", PATIENCE, |s| {
        applied(s, "e2e/0") > applied(&at_kill, "e2e/0")
            && applied(s, "e2e/1") > applied(&at_kill, "e2e/1")
    });
    let actor = Recovery {
        case: "actor kill -9",
        recover: restarted.elapsed(),
        versions_lost: 0,
        drops: drops_between(&at_kill, &back),
        versions: (version(&at_kill), version(&back)),
    };
    actor.print();
    eprintln!(
        "  the learner noticed the kill after {:.1} s",
        noticed.as_secs_f64()
    );
    assert!(actor.recover <= PART_RECOVERY, "actor recovery too slow");
    assert!(version(&back) > version(&at_kill));
    assert!(alive(&back, "e2e"), "{back}");
    let went_on = feed.wait("training to go on", PATIENCE, |s| {
        version(s) >= version(&back) + 5
    });
    assert!(version(&went_on) > version(&back));
}

/// A worker driving three games (`--envs-per-worker 3`, one on each server) loses one to
/// kill -9: its gradients keep coming from the other two while that server is down, and it
/// takes up the restarted server again.
#[test]
fn fault_a_batched_worker_keeps_driving_its_other_games_while_one_is_down() {
    let dir = tempfile::tempdir().unwrap();
    let run = LoopbackRun::new(dir.path(), "batched", 3);
    let mut games = run.start_games();
    let _learner = run.start_learner("learner", &[]);
    let _actor = run.start_actor_with("actor", "e2e", 1, &["--envs-per-worker", "3"]);
    let session = zenoh_session(run.endpoint());
    let feed = StatusFeed::subscribe(&session, &run.run);
    feed.wait("the batched worker training", PATIENCE, |s| {
        applied(s, "e2e/0") >= 2
    });
    for index in 0..3 {
        let port = port_of(run.game(index));
        wait_for(&format!("a session on game {index}"), PATIENCE, || {
            (established_to(port) > 0).then_some(())
        });
    }

    let before_kill = feed.wait("a status before the kill", PATIENCE, |_| true);
    games[1].kill();
    // The worker has noticed once it finished a rollout after the kill.
    let at_kill = feed.wait("a rollout after the kill", PATIENCE, |s| {
        applied(s, "e2e/0") > applied(&before_kill, "e2e/0")
    });
    let during = feed.wait("gradients from the two games left", PATIENCE, |s| {
        applied(s, "e2e/0") >= applied(&at_kill, "e2e/0") + 3
    });
    games[1] = run.start_game(1, "game-1-restarted");
    let restarted = Instant::now();
    let port = port_of(run.game(1));
    wait_for("a session on the restarted game", PART_RECOVERY, || {
        (established_to(port) > 0).then_some(())
    });
    let back = feed.wait("training after the game came back", PATIENCE, |s| {
        applied(s, "e2e/0") > applied(&during, "e2e/0")
    });
    eprintln!(
        "FAULT one of a batched worker's games kill -9: applied {} -> {} while it was down; \
         its server had a session again {:.1} s after the restart; version {} -> {}",
        applied(&at_kill, "e2e/0"),
        applied(&during, "e2e/0"),
        restarted.elapsed().as_secs_f64(),
        version(&at_kill),
        version(&back)
    );
}

/// Whether `pid` ignores SIGPIPE (bit 13 of /proc/<pid>/status's SigIgn mask); `None` where
/// there is no /proc.
fn ignores_sigpipe(pid: u32) -> Option<bool> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let mask = status.lines().find_map(|l| l.strip_prefix("SigIgn:"))?;
    let mask = u64::from_str_radix(mask.trim(), 16).ok()?;
    Some(mask & (1 << (13 - 1)) != 0)
}

/// The services keep SIGPIPE ignored, so a write to a peer that has just gone is an error of
/// that link and not the death of the process. With SIGPIPE's default action (which `rally`
/// once set for every command, for `rally track list | head`) a learner and its actor died with
/// exit code 141 when a zenoh TLS peer left at the wrong moment (bus_acl failed 3 of 6 times).
#[test]
fn fault_services_ignore_sigpipe_so_a_vanished_peer_cannot_kill_them() {
    let dir = tempfile::tempdir().unwrap();
    let run = LoopbackRun::new(dir.path(), "sigpipe", 1);
    let mut games = run.start_games();
    let mut learner = run.start_learner("learner", &[]);
    let mut actor = run.start_actor("actor", "e2e", 1);
    let session = zenoh_session(run.endpoint());
    let feed = StatusFeed::subscribe(&session, &run.run);
    feed.wait("the actor training", PATIENCE, |s| applied(s, "e2e/0") >= 1);
    for (name, service) in [
        ("game", &games[0]),
        ("learner", &learner),
        ("actor", &actor),
    ] {
        let pid = service.pid().expect("running");
        match ignores_sigpipe(pid) {
            Some(ignored) => assert!(ignored, "rally {name} (pid {pid}) does not ignore SIGPIPE"),
            None => panic!("no /proc/{pid}/status to read rally {name}'s signal mask from"),
        }
    }
    actor.stop(PATIENCE);
    learner.stop(PATIENCE);
    games[0].stop(PATIENCE);
}

/// kill -9 of the learner mid-run, then the same command again: it resumes its newest
/// checkpoint, the running actor adopts its weights, and gradients of both workers are applied
/// within 10 s of the restart, with no other step.
#[test]
fn fault_killed_learner_restarted_with_the_same_command_trains_within_10_s() {
    let dir = tempfile::tempdir().unwrap();
    let run = LoopbackRun::new(dir.path(), "relearn", 2);
    let _games = run.start_games();
    // Checkpoints every 3 s, so a checkpoint exists and the run has gone on past it.
    let learner_flags = ["--checkpoint-minutes", "0.05"];
    let mut learner = run.start_learner("learner", &learner_flags);
    let mut actor = run.start_actor_with("actor", "e2e", 2, &["--listen", "tcp/127.0.0.1:0"]);
    let actor_endpoint = actor.bus_endpoint("tcp");
    let session = zenoh_session(run.endpoint());
    let feed = StatusFeed::subscribe(&session, &run.run);
    feed.wait("both workers training", PATIENCE, |s| {
        applied(s, "e2e/0") >= 2 && applied(s, "e2e/1") >= 2
    });
    // Forged weights on the actor's own session under a new incarnation, starting now and far
    // in the future: once refused they must not keep the actor from the restarted learner.
    let forger = zenoh_session(&actor_endpoint);
    forge_new_incarnations(&forger, &actor, &run.run);
    let forged_at = feed.wait("a status after the forgeries", PATIENCE, |_| true);
    let still = feed.wait("training going on after the forgeries", PATIENCE, |s| {
        updates_applied(s) >= updates_applied(&forged_at) + 3
    });
    assert_eq!(dropped(&still, "other_incarnation"), 0, "{still}");
    wait_for("a checkpoint", PATIENCE, || {
        std::fs::read_dir(run.run_dir.join("checkpoints"))
            .ok()?
            .flatten()
            .next()
    });
    let before = feed.latest(Duration::from_millis(1200)).unwrap();

    learner.kill();
    let killed_at = Instant::now();
    // Restarted once the bus has seen it go (its liveliness token withdrawn); the actors keep
    // computing on their (newer) weights meanwhile.
    wait_for("the killed learner's token to go", PATIENCE, || {
        learner_tokens(&session, &run.run).is_empty().then_some(())
    });
    while feed.next().is_some() {}
    let _learner = run.start_learner("learner-restarted", &learner_flags);
    let restarted = Instant::now();
    // A status of the new learner process (its own incarnation; draining above is the
    // fallback for a learner that names none).
    let first = feed.wait("the restarted learner's status", PATIENCE, |s| {
        s["incarnation"] != before["incarnation"] || s["incarnation"].is_null()
    });
    let resumed_from = version(&first) - updates_applied(&first);
    let back = feed.wait(
        "gradients of both workers applied by the restarted learner",
        Duration::from_secs(40),
        |s| applied(s, "e2e/0") >= 1 && applied(s, "e2e/1") >= 1,
    );
    let recovery = Recovery {
        case: "learner kill -9",
        recover: restarted.elapsed(),
        versions_lost: version(&before).saturating_sub(resumed_from),
        drops: back["dropped"].clone(),
        versions: (version(&before), version(&back)),
    };
    recovery.print();
    eprintln!(
        "  down {:.1} s; resumed from version {resumed_from} (last seen {})",
        (restarted - killed_at).as_secs_f64(),
        version(&before)
    );
    assert!(
        recovery.recover <= LEARNER_RECOVERY,
        "the restarted learner applied gradients of both workers only after {:?}: {back}",
        recovery.recover
    );
    let went_on = feed.wait("training to go on", PATIENCE, |s| {
        updates_applied(s) >= updates_applied(&back) + 10
    });
    // What is dropped now is only the odd stale gradient, not the whole stream.
    let late_drops = dropped_total(&went_on) - dropped_total(&back);
    let late_applied = updates_applied(&went_on) - updates_applied(&back);
    eprintln!("  afterwards: {late_applied} applied, {late_drops} dropped");
    assert!(late_drops < late_applied, "{went_on}");
    // Every worker follows the restarted learner: none is listed as following another
    // incarnation (the forged ones, or the killed learner's).
    assert_eq!(
        went_on["following_other_incarnation"],
        serde_json::json!({}),
        "{went_on}"
    );
    // A learner that died and came back is not a stuck session (actor/src/link.rs).
    let said = actor.output();
    assert!(!said.contains("opening a fresh session"), "{said}");
    actor.stop(PATIENCE);
}

/// The incarnations whose learner token is alive under `run`, asked now.
fn learner_tokens(session: &zenoh::Session, run: &str) -> Vec<String> {
    let replies = session
        .liveliness()
        .get(format!("rally/{run}/alive/learner/*"))
        .timeout(Duration::from_secs(1))
        .wait()
        .expect("a liveliness query");
    let mut tokens = Vec::new();
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            tokens.push(sample.key_expr().as_str().to_string());
        }
    }
    tokens
}

/// Puts the learner's weights under two new incarnations (starting now; a year ahead) from
/// `forger` until the actor has refused each (`not_alive`, `future_start` in its log).
fn forge_new_incarnations(forger: &zenoh::Session, actor: &Service, run: &str) {
    let real = wait_for("the learner's weights", PATIENCE, || {
        query_weights(forger, run)
    });
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64;
    let year = 365 * 24 * 3600 * 1_000_000_000u64;
    for (reason, started) in [("not_alive", now), ("future_start", now + year)] {
        let forged = Weights {
            version: real.version + 1000,
            incarnation: real.incarnation ^ started,
            incarnation_started_unix_ns: started,
            ..real.clone()
        };
        let bytes = forged.encode_to_vec();
        let quoted = format!("\"{reason}\"");
        let mut next_put = Instant::now();
        wait_for(&format!("the actor to refuse {reason}"), PATIENCE, || {
            if Instant::now() >= next_put {
                forger
                    .put(format!("rally/{run}/weights"), bytes.clone())
                    .wait()
                    .expect("a put");
                next_put = Instant::now() + Duration::from_millis(300);
            }
            actor
                .output()
                .lines()
                .any(|l| l.contains("dropped weights") && l.contains(&quoted))
                .then_some(())
        });
    }
}

/// The port of a `host:port` address.
fn port_of(addr: &str) -> u16 {
    addr.rsplit_once(':')
        .and_then(|(_, port)| port.parse().ok())
        .unwrap_or_else(|| panic!("no port in {addr}"))
}

/// Established TCP connections whose local port is `port` (the server's side of its
/// sessions), from /proc/net/tcp: what the game server holds, not what it logs.
fn established_to(port: u16) -> usize {
    ["/proc/net/tcp", "/proc/net/tcp6"]
        .iter()
        .filter_map(|path| std::fs::read_to_string(path).ok())
        .flat_map(|table| {
            table
                .lines()
                .skip(1)
                .filter(|row| {
                    let fields: Vec<&str> = row.split_whitespace().collect();
                    let local_port = fields
                        .get(1)
                        .and_then(|local| local.rsplit_once(':'))
                        .and_then(|(_, hex)| u16::from_str_radix(hex, 16).ok());
                    // State 01 is ESTABLISHED.
                    local_port == Some(port) && fields.get(3) == Some(&"01")
                })
                .map(|_| ())
                .collect::<Vec<_>>()
        })
        .count()
}

/// Actor host b's packets are dropped both ways (the links stay up): the learner declares b
/// gone when zenoh's lease expires and trains on with a; once the packets flow again, b's
/// gradients are applied again.
#[test]
#[cfg_attr(
    not(rally_require_netns),
    ignore = "needs root for network namespaces: RALLY_REQUIRE=netns runs it"
)]
fn fault_silent_network_cut_of_an_actor_host_heals() {
    need(Need::Netns);
    // Hosts 0 learner, 1 a, 2 b. Links 1: learner-a, 2: learner-b, 3: learner-this test.
    let mut lab = NetLab::new(&["learner", "a", "b"], 200 + std::process::id() % 50)
        .unwrap_or_else(|why| panic!("cannot make the network namespaces: {why}"));
    lab.link(0, Some(1)).unwrap();
    lab.link(0, Some(2)).unwrap();
    lab.link(0, None).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path();
    let run = "cut";
    let run_dir = logs.join("run");
    let mut learner_args = vec![
        "learner",
        "--run",
        run,
        "--run-dir",
        run_dir.to_str().unwrap(),
        "--listen",
        "tcp/0.0.0.0:7447",
    ];
    learner_args.extend(rally_tests::cluster::SMALL_MODEL);
    let _learner = Service::start_in_netns(lab.netns(0), "learner", logs, &learner_args);
    let to_learner = |link| format!("tcp/{}:7447", lab.address(link, 1));
    let _host_a = start_actor_host(lab.netns(1), run, &["--connect", &to_learner(1)], "a", logs);
    let _host_b = start_actor_host(lab.netns(2), run, &["--connect", &to_learner(2)], "b", logs);
    let session = zenoh_session(&to_learner(3));
    let feed = StatusFeed::subscribe(&session, run);
    let at_cut = feed.wait("both hosts training", PATIENCE, |s| {
        applied(s, "a/0") >= 2 && applied(s, "b/0") >= 2
    });

    lab.drop_packets(2, true).unwrap();
    let cut_at = Instant::now();
    let gone = feed.wait("b declared gone", PATIENCE, |s| !alive(s, "b"));
    let noticed = cut_at.elapsed();
    let while_cut = feed.wait("training to go on without b", PATIENCE, |s| {
        version(s) >= version(&gone) + 3 && applied(s, "a/0") > applied(&gone, "a/0")
    });
    assert_eq!(
        applied(&while_cut, "b/0"),
        applied(&gone, "b/0"),
        "gradients of b applied while its packets were dropped: {while_cut}"
    );

    lab.drop_packets(2, false).unwrap();
    let healed = Instant::now();
    let back = feed.wait("b training again", PATIENCE, |s| {
        alive(s, "b") && applied(s, "b/0") > applied(&while_cut, "b/0")
    });
    let recovery = Recovery {
        case: "actor host network cut",
        recover: healed.elapsed(),
        versions_lost: 0,
        drops: drops_between(&at_cut, &back),
        versions: (version(&at_cut), version(&back)),
    };
    recovery.print();
    eprintln!(
        "  b declared gone {:.1} s after the cut; cut for {:.1} s; a/0 applied {} -> {} meanwhile",
        noticed.as_secs_f64(),
        (healed - cut_at).as_secs_f64(),
        applied(&at_cut, "a/0"),
        applied(&while_cut, "a/0")
    );
    assert!(recovery.recover <= PART_RECOVERY, "b's recovery too slow");
    assert!(version(&back) > version(&at_cut));
}

/// zenoh config for an actor that never hears the learner's receipts: its own ACL refuses
/// them on arrival (every peer here is on loopback).
const NO_RECEIPTS: &str = r#"{
  access_control: {
    enabled: true,
    default_permission: "allow",
    rules: [
      { id: "receipts", permission: "deny", flows: ["ingress"], messages: ["put"],
        key_exprs: ["rally/*/acks/**"] },
    ],
    subjects: [{ id: "loopback", interfaces: ["lo"] }],
    policies: [{ id: "deaf", rules: ["receipts"], subjects: ["loopback"] }],
  },
}"#;

/// A session that carries nothing from a learner whose liveliness token is present (the
/// state zenoh can be left in after a network cut; here made by an ACL that refuses the
/// receipts): the actor calls it stuck after `link_patience_s`, `rally actor` opens a fresh
/// session, and the learner goes on applying its gradients, numbered on from the last.
#[test]
fn fault_a_session_that_hears_no_receipts_is_reopened_and_training_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let run = LoopbackRun::new(dir.path(), "deaf", 1);
    let _games = run.start_games();
    let _learner = run.start_learner("learner", &[]);
    let acl = dir.path().join("no-receipts.json5");
    std::fs::write(&acl, NO_RECEIPTS).unwrap();
    let config = dir.path().join("actor.toml");
    std::fs::write(&config, "[actor]\nlink_patience_s = 3\n").unwrap();
    let actor = run.start_actor_with(
        "actor",
        "deaf",
        1,
        &[
            "--zenoh-config",
            acl.to_str().unwrap(),
            "--config",
            config.to_str().unwrap(),
        ],
    );
    let session = zenoh_session(run.endpoint());
    let feed = StatusFeed::subscribe(&session, &run.run);
    let reopened = |n: usize| actor.output().matches("opening a fresh session").count() >= n;
    wait_for("the actor to reopen its session twice", PATIENCE, || {
        reopened(2).then_some(())
    });
    let log = actor.output();
    assert!(
        log.contains("answered none of this actor's gradients"),
        "the actor does not say why it reopened:\n{log}"
    );
    let before = feed.wait("a status after the reopening", PATIENCE, |_| true);
    let after = feed.wait("gradients of the fresh sessions applied", PATIENCE, |s| {
        applied(s, "deaf/0") >= applied(&before, "deaf/0") + 2
    });
    let sequences = &after["sequences_by_worker"]["deaf/0"];
    assert_eq!(
        sequences["first"], 1,
        "the numbering started again in a fresh session: {after}"
    );
    assert!(
        sequences["last"].as_u64().unwrap() >= applied(&after, "deaf/0"),
        "{after}"
    );
    eprintln!(
        "reopened {} times; deaf/0 applied {}, sequences {sequences}",
        actor.output().matches("opening a fresh session").count(),
        applied(&after, "deaf/0")
    );
}

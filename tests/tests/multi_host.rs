//! A cluster across three "hosts": Linux network namespaces with their own addresses, joined
//! by veth pairs (learner <-> actor a, learner <-> actor b, learner <-> this test), over real
//! TCP. Each actor host runs its game server on its own loopback. Cutting actor b's link leaves
//! the learner and actor a training; putting it back makes b rejoin.
//!
//! Needs root (or CAP_NET_ADMIN) for `ip netns`; without it the test says so and is skipped.

use rally_tests::{wait_for, zenoh_session, Service};
use serde_json::Value;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::Wait;

const RUN: &str = "hosts";
const MODEL: [&str; 4] = ["--encoder", "mnih", "--image-size", "32"];
const PATIENCE: Duration = Duration::from_secs(60);
/// zenoh's default link lease: a peer that is cut off is declared gone after this.
const LEASE: Duration = Duration::from_secs(10);

/// Runs `ip <args>`; the error says which command failed and what ip said.
fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("cannot run ip: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {} failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// The three namespaces and their links; deleted on drop, even when the test fails.
struct NetLab {
    namespaces: Vec<String>,
    /// 10.<a>.<b>.0/24 subnets are 10.<base>.{1,2,3}.0: one per link.
    base: u32,
}

/// One host's side of a link to the learner.
struct Host {
    netns: String,
    /// The learner's address on this host's link.
    learner_ip: String,
}

impl NetLab {
    /// Namespaces `<prefix>-learner`, `<prefix>-a`, `<prefix>-b` and the links, or why not.
    fn create() -> Result<NetLab, String> {
        let id = std::process::id();
        let prefix = format!("rally{}", id % 100_000);
        let mut lab = NetLab {
            namespaces: Vec::new(),
            // A subnet per test process, so concurrent runs do not collide.
            base: 100 + id % 100,
        };
        for name in ["learner", "a", "b"] {
            let netns = format!("{prefix}-{name}");
            let _ = ip(&["netns", "del", &netns]);
            ip(&["netns", "add", &netns])?;
            lab.namespaces.push(netns.clone());
            ip(&["-n", &netns, "link", "set", "lo", "up"])?;
        }
        let learner = lab.namespaces[0].clone();
        // Link 1: learner <-> a, link 2: learner <-> b, link 3: learner <-> this namespace.
        for (link, other) in [
            (1, Some(&lab.namespaces[1])),
            (2, Some(&lab.namespaces[2])),
            (3, None),
        ] {
            let learner_end = format!("l{link}-{id}");
            let other_end = format!("h{link}-{id}");
            let (learner_ip, other_ip) = (lab.address(link, 1), lab.address(link, 2));
            ip(&[
                "link",
                "add",
                &learner_end,
                "type",
                "veth",
                "peer",
                "name",
                &other_end,
            ])?;
            ip(&["link", "set", &learner_end, "netns", &learner])?;
            ip(&[
                "-n",
                &learner,
                "addr",
                "add",
                &format!("{learner_ip}/24"),
                "dev",
                &learner_end,
            ])?;
            ip(&["-n", &learner, "link", "set", &learner_end, "up"])?;
            let mut in_other = Vec::new();
            if let Some(netns) = other {
                ip(&["link", "set", &other_end, "netns", netns])?;
                in_other = vec!["-n", netns.as_str()];
            }
            let run = |args: &[&str]| ip(&[in_other.as_slice(), args].concat());
            run(&["addr", "add", &format!("{other_ip}/24"), "dev", &other_end])?;
            run(&["link", "set", &other_end, "up"])?;
        }
        Ok(lab)
    }

    fn address(&self, link: u32, host: u32) -> String {
        format!("10.{}.{link}.{host}", self.base)
    }

    fn learner_netns(&self) -> &str {
        &self.namespaces[0]
    }

    fn host(&self, index: usize) -> Host {
        Host {
            netns: self.namespaces[index + 1].clone(),
            learner_ip: self.address(index as u32 + 1, 1),
        }
    }

    /// The learner's zenoh endpoint as this test (link 3) reaches it.
    fn learner_endpoint_from_here(&self) -> String {
        format!("tcp/{}:7447", self.address(3, 1))
    }

    /// Takes actor host `index`'s link down or up (its cable, as far as TCP can tell).
    fn set_link(&self, index: usize, up: bool) {
        let netns = &self.namespaces[index + 1];
        let dev = format!("h{}-{}", index + 1, std::process::id());
        let state = if up { "up" } else { "down" };
        ip(&["-n", netns, "link", "set", &dev, state]).unwrap();
    }
}

impl Drop for NetLab {
    fn drop(&mut self) {
        // Deleting a namespace deletes its veth ends, and with them their peers.
        for netns in &self.namespaces {
            if let Err(err) = ip(&["netns", "del", netns]) {
                eprintln!("cleanup: {err}");
            }
        }
    }
}

/// A game server on the host's loopback and an actor named `name` connected to the learner.
fn start_actor_host(host: &Host, name: &str, logs: &Path) -> [Service; 2] {
    let game = Service::start_in_netns(
        &host.netns,
        &format!("game-{name}"),
        logs,
        &["game", "--listen", "127.0.0.1:9000", "--track", "coast"],
    );
    let endpoint = format!("tcp/{}:7447", host.learner_ip);
    let mut args = vec![
        "actor",
        "--run",
        RUN,
        "--connect",
        &endpoint,
        "--name",
        name,
        "--workers",
        "1",
        "--game",
        "127.0.0.1:9000",
        "--track",
        "coast",
    ];
    args.extend(MODEL);
    let actor = Service::start_in_netns(&host.netns, &format!("actor-{name}"), logs, &args);
    [game, actor]
}

fn next_status(sub: &Subscriber<FifoChannelHandler<Sample>>) -> Option<Value> {
    let sample = sub.recv_timeout(Duration::from_millis(200)).ok()??;
    serde_json::from_slice(&sample.payload().to_bytes()).ok()
}

fn applied(status: &Value, worker: &str) -> u64 {
    status["applied_by_worker"][worker].as_u64().unwrap_or(0)
}

fn version(status: &Value) -> u64 {
    status["version"].as_u64().unwrap_or(0)
}

fn alive(status: &Value, actor: &str) -> bool {
    status["actors_alive"]
        .as_array()
        .is_some_and(|actors| actors.iter().any(|a| a == actor))
}

#[test]
fn actors_on_two_hosts_train_and_one_cut_off_rejoins() {
    let lab = match NetLab::create() {
        Ok(lab) => lab,
        Err(why) => {
            eprintln!("skipped: cannot make network namespaces (needs root): {why}");
            return;
        }
    };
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
    let _learner = Service::start_in_netns(lab.learner_netns(), "learner", logs, &learner_args);
    let _host_a = start_actor_host(&lab.host(0), "a", logs);
    let _host_b = start_actor_host(&lab.host(1), "b", logs);

    let session = zenoh_session(&lab.learner_endpoint_from_here());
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
    lab.set_link(1, false);
    let cut_at = Instant::now();
    let at_cut = both;
    let gone = wait_for("b to be declared gone", LEASE + PATIENCE, || {
        next_status(&status).filter(|s| !alive(s, "b"))
    });
    eprintln!("b gone after {:?}", cut_at.elapsed());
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
    lab.set_link(1, true);
    let back_at = Instant::now();
    let rejoined = wait_for("b to rejoin and train", PATIENCE, || {
        next_status(&status).filter(|s| alive(s, "b") && applied(s, "b/0") >= b_while_cut + 2)
    });
    eprintln!("b rejoined after {:?}: {rejoined}", back_at.elapsed());
}

//! deploy/stack.yml for real on a single-node Docker Swarm: deploys the stack (QUIC bus with
//! per-role credentials as secrets, the run as a config) with one actor replica, scales the
//! actors to 3 and back to 1 while training goes on, and after each step reads the learner's
//! status: which actors are alive, and gradients applied from each replica; for each removed
//! replica, that every gradients message it sent reached the learner (by their sequence
//! numbers). Then removes the stack and leaves the swarm, if it joined one.
//!
//! Ignored by default (minutes). Run it where a Docker engine is available with
//! `cargo nextest run --workspace --run-ignored ignored-only -E 'binary(swarm)'`;
//! `RALLY_IMAGE=rally:latest` reuses an image already built (CI's compose step builds it).
//! Ignored by `make test`; scripts/ci-swarm.sh runs it, and without an engine it fails naming it.

use rally_tests::docker::{docker, output, rally_image, repo_root};
use rally_tests::require::{need, Need};
use rally_tests::status::applied_by_actor as applied_by;
use rally_tests::status::{gradients_sent, sequences_of_actor};
use serde_json::Value;
use std::fs::File;
use std::path::PathBuf;
use std::process::{Child, Command};
use std::time::{Duration, Instant};
use tempfile::TempDir;

/// The learner's start and the first actor's first gradients, on a busy 2-core machine.
const START: Duration = Duration::from_secs(240);
/// The bound: from `docker service scale` to every new replica's gradients applied.
const SCALE_UP: Duration = Duration::from_secs(60);
/// Gradients still queued at the learner when a replica stops are applied within this.
const LOSS_WINDOW: Duration = Duration::from_secs(10);
/// Removed replicas stop (30 s grace at most) and their liveliness tokens go.
const SCALE_DOWN: Duration = Duration::from_secs(60);

/// The engine's swarm for the test: a single-node swarm it initialised (left when dropped),
/// or the one the engine was already a manager of (left as found). The node is labelled
/// `rally.learner=true`, the label removed again if the test added it.
struct Swarm {
    initialised: bool,
    /// `swarm init` made the bridge `docker_gwbridge`, which `swarm leave` keeps.
    gwbridge_made: bool,
    labelled: bool,
    node: String,
}

impl Swarm {
    /// `Err` says why the test cannot run here.
    fn join() -> Result<Swarm, String> {
        let mut gwbridge_made = false;
        let state = docker(&["info", "--format", "{{.Swarm.LocalNodeState}}"]);
        let initialised = match state.trim() {
            "inactive" => {
                gwbridge_made = !network_exists("docker_gwbridge");
                // Loopback: a single node needs no address others can reach, and a machine
                // with several interfaces would otherwise make `init` ask which one.
                docker(&["swarm", "init", "--advertise-addr", "127.0.0.1"]);
                true
            }
            "active" => {
                let manager = docker(&["info", "--format", "{{.Swarm.ControlAvailable}}"]);
                if manager.trim() != "true" {
                    return Err(
                        "this engine is a swarm worker; deploying a stack needs a manager".into(),
                    );
                }
                false
            }
            other => return Err(format!("the engine's swarm is {other:?}")),
        };
        let label = docker(&[
            "node",
            "inspect",
            "self",
            "--format",
            "{{index .Spec.Labels \"rally.learner\"}}",
        ]);
        let labelled = label.trim() != "true";
        // `node update` takes no `self`: the node's id.
        let node = docker(&["info", "--format", "{{.Swarm.NodeID}}"])
            .trim()
            .to_string();
        if labelled {
            docker(&["node", "update", "--label-add", "rally.learner=true", &node]);
        }
        Ok(Swarm {
            initialised,
            gwbridge_made,
            labelled,
            node,
        })
    }
}

impl Drop for Swarm {
    fn drop(&mut self) {
        if self.initialised {
            let _ = output(Command::new("docker").args(["swarm", "leave", "--force"]));
            if self.gwbridge_made {
                let _ = output(Command::new("docker").args(["network", "rm", "docker_gwbridge"]));
            }
        } else if self.labelled {
            let _ = output(Command::new("docker").args([
                "node",
                "update",
                "--label-rm",
                "rally.learner",
                &self.node,
            ]));
        }
    }
}

/// One deployed stack, removed (with its volume) when dropped.
struct Stack {
    name: String,
    /// The secrets deploy/swarm-secrets.sh made, and the followed logs.
    files: TempDir,
}

impl Stack {
    fn deploy(image: &str, actors: u32) -> Stack {
        let secrets = TempDir::new().expect("a folder for the secrets");
        let made =
            output(Command::new(repo_root().join("deploy/swarm-secrets.sh")).arg(secrets.path()));
        assert!(
            made.status.success(),
            "deploy/swarm-secrets.sh failed: {}",
            String::from_utf8_lossy(&made.stderr)
        );
        let stack = Stack {
            name: format!("rallytest{}", std::process::id()),
            files: secrets,
        };
        let out = output(
            Command::new("docker")
                .args(["stack", "deploy", "-c"])
                .arg(repo_root().join("deploy/stack.yml"))
                .arg(&stack.name)
                .env("RALLY_SECRETS", stack.files.path())
                .env("RALLY_IMAGE", image)
                .env("RALLY_ACTORS", actors.to_string())
                // One game each: three replicas share this machine's two cores.
                .env("RALLY_ACTOR_WORKERS", "1")
                // Not 7447, which whatever else runs here may hold: 0 lets the node pick a
                // free UDP port in host mode (the test reaches the learner with docker exec,
                // not through this port).
                .env("RALLY_BUS_PORT", "0"),
        );
        assert!(
            out.status.success(),
            "docker stack deploy failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        stack
    }

    fn service(&self, name: &str) -> String {
        format!("{}_{name}", self.name)
    }

    fn scale_actors(&self, replicas: u32) {
        let actor = format!("{}={replicas}", self.service("actor"));
        docker(&["service", "scale", "--detach", &actor]);
    }

    /// The bus names of the actor replicas swarm keeps running (`actor-<slot>`).
    fn running_actors(&self) -> Vec<String> {
        let tasks = docker(&[
            "service",
            "ps",
            "--filter",
            "desired-state=running",
            "--format",
            "{{.Name}}",
            &self.service("actor"),
        ]);
        // Task names are `<service>.<slot>`.
        tasks
            .lines()
            .filter_map(|task| task.rsplit('.').next())
            .map(|slot| format!("actor-{slot}"))
            .collect()
    }

    /// The learner's status, read by `rally monitor` inside the learner's container with the
    /// learner's credentials; `None` while there is no container or no status yet.
    fn status(&self) -> Option<Value> {
        let filter = format!(
            "label=com.docker.swarm.service.name={}",
            self.service("learner")
        );
        let ids = docker(&["ps", "-q", "--filter", &filter]);
        let container = ids.lines().next()?;
        let out = output(Command::new("docker").args([
            "exec",
            container,
            "rally",
            "monitor",
            "--config=/etc/rally/run.toml",
            "--connect=quic/localhost:7447",
            "--zenoh-config=/run/secrets/zenoh-learner.json5",
            "--json",
            "--once",
            "--timeout-s=10",
        ]));
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .find_map(|line| serde_json::from_str(line).ok())
    }

    /// The first status within `timeout` that satisfies `done`; panics naming `what` and
    /// showing the last status.
    fn wait(&self, what: &str, timeout: Duration, done: impl Fn(&Value) -> bool) -> Value {
        let deadline = Instant::now() + timeout;
        let mut last = Value::Null;
        while Instant::now() < deadline {
            if let Some(status) = self.status() {
                if done(&status) {
                    return status;
                }
                last = status;
            }
            std::thread::sleep(Duration::from_secs(1));
        }
        panic!("timed out after {timeout:?} waiting for {what}; last status: {last}");
    }

    /// Follows the log of replica `slot`'s container into a file (swarm removes the
    /// container, and its log, once a scale down has stopped it).
    fn follow_actor(&self, slot: usize) -> ActorLog {
        let service = format!(
            "label=com.docker.swarm.service.name={}",
            self.service("actor")
        );
        let task = format!("name={}.{slot}.", self.service("actor"));
        let ids = docker(&["ps", "-q", "--filter", &service, "--filter", &task]);
        let container = ids
            .lines()
            .next()
            .unwrap_or_else(|| panic!("no running container for actor replica {slot}"));
        let path = self.files.path().join(format!("actor-{slot}.log"));
        let file = File::create(&path).expect("a log file");
        let follower = Command::new("docker")
            .args(["logs", "--follow", container])
            .stdout(file.try_clone().expect("a log file handle"))
            .stderr(file)
            .spawn()
            .expect("docker logs --follow");
        ActorLog { path, follower }
    }
}

/// One replica's log, followed until its container goes.
struct ActorLog {
    path: PathBuf,
    follower: Child,
}

impl Drop for ActorLog {
    fn drop(&mut self) {
        let _ = self.follower.kill();
        let _ = self.follower.wait();
    }
}

impl ActorLog {
    /// The gradients the replica says it sent in its last words ("actor stopped: ... N
    /// gradients sent"), once its container has gone; panics when they do not come.
    fn gradients_sent(mut self) -> u64 {
        let deadline = Instant::now() + SCALE_DOWN;
        while matches!(self.follower.try_wait(), Ok(None)) {
            assert!(
                Instant::now() < deadline,
                "{} still running {SCALE_DOWN:?} after the scale down",
                self.path.display()
            );
            std::thread::sleep(Duration::from_millis(200));
        }
        let log = std::fs::read_to_string(&self.path).unwrap_or_default();
        gradients_sent(&log)
            .unwrap_or_else(|| panic!("no \"actor stopped\" line in its log:\n{log}"))
    }
}

impl Drop for Stack {
    fn drop(&mut self) {
        if std::thread::panicking() {
            for service in ["learner", "actor"] {
                let logs = output(Command::new("docker").args([
                    "service",
                    "logs",
                    "--tail=30",
                    &self.service(service),
                ]));
                eprintln!(
                    "--- {service} logs ---\n{}{}",
                    String::from_utf8_lossy(&logs.stdout),
                    String::from_utf8_lossy(&logs.stderr)
                );
            }
        }
        let _ = output(Command::new("docker").args(["stack", "rm", &self.name]));
        // `stack rm` returns at once; the volume can go only once its container has.
        let label = format!("label=com.docker.stack.namespace={}", self.name);
        let deadline = Instant::now() + Duration::from_secs(120);
        while Instant::now() < deadline {
            let containers = output(Command::new("docker").args(["ps", "-aq", "--filter", &label]));
            let networks =
                output(Command::new("docker").args(["network", "ls", "-q", "--filter", &label]));
            if containers.stdout.is_empty() && networks.stdout.is_empty() {
                break;
            }
            std::thread::sleep(Duration::from_secs(1));
        }
        let volume = format!("{}_run", self.name);
        let _ = output(Command::new("docker").args(["volume", "rm", &volume]));
    }
}

fn network_exists(name: &str) -> bool {
    output(Command::new("docker").args(["network", "inspect", name]))
        .status
        .success()
}

fn alive(status: &Value) -> Vec<&str> {
    let mut names: Vec<&str> = status["actors_alive"]
        .as_array()
        .map(|names| names.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    names.sort_unstable();
    names
}

fn dropped(status: &Value) -> u64 {
    status["dropped"]
        .as_object()
        .map(|reasons| reasons.values().filter_map(Value::as_u64).sum())
        .unwrap_or(0)
}

#[test]
#[ignore = "deploys a Docker Swarm stack and scales it: minutes"]
fn swarm_stack_scales_actors_while_training() {
    need(Need::Docker);
    let started = Instant::now();
    let image = rally_image();
    eprintln!("image {image} ready after {:?}", started.elapsed());
    let _swarm = match Swarm::join() {
        Ok(swarm) => swarm,
        Err(why) => panic!("missing prerequisite: a swarm to deploy on: {why}"),
    };
    let stack = Stack::deploy(&image, 1);

    let one = stack.wait("actor-1 alive with gradients applied", START, |s| {
        alive(s) == ["actor-1"] && applied_by(s, "actor-1") > 0
    });
    eprintln!("1 actor training after {:?}: {one}", started.elapsed());

    let scaled = Instant::now();
    stack.scale_actors(3);
    let three = stack.wait(
        "3 actors alive, gradients applied from each",
        SCALE_UP,
        |s| {
            alive(s) == ["actor-1", "actor-2", "actor-3"]
                && applied_by(s, "actor-1") > applied_by(&one, "actor-1")
                && applied_by(s, "actor-2") > 0
                && applied_by(s, "actor-3") > 0
        },
    );
    eprintln!(
        "3 actors training {:?} after the scale: {three}",
        scaled.elapsed()
    );
    // Swarm picks which replicas a scale down removes: follow them all.
    let mut logs: Vec<(String, ActorLog)> = (1..=3)
        .map(|slot| (format!("actor-{slot}"), stack.follow_actor(slot)))
        .collect();

    let scaled = Instant::now();
    stack.scale_actors(1);
    let kept = stack.running_actors();
    assert_eq!(kept.len(), 1, "swarm keeps {kept:?} after scaling to 1");
    let staying = kept[0].clone();
    let back = stack.wait(&format!("only {staying} alive"), SCALE_DOWN, |s| {
        alive(s) == [staying.as_str()]
    });
    eprintln!(
        "back to 1 actor ({staying}) {:?} after the scale",
        scaled.elapsed()
    );
    stack.wait(&format!("{staying} training on alone"), SCALE_DOWN, |s| {
        applied_by(s, &staying) > applied_by(&back, &staying)
    });

    // What a removed replica says it sent against what reached the learner (applied, or
    // dropped on purpose: stale, ...), by the sequence numbers its workers stamp: none missing
    // between the first and the last, and nothing sent after the last the learner heard (the
    // replica drains before it exits; the rollouts in flight at SIGTERM are never sent).
    logs.retain(|(actor, _)| *actor != staying);
    for (actor, log) in logs {
        let sent = log.gradients_sent();
        // Waited for by its sequence: the learner has heard the last one the replica sent.
        let status = stack.wait(
            &format!("{actor}'s last gradient counted"),
            LOSS_WINDOW,
            |s| sequences_of_actor(s, &actor).last_sum >= sent,
        );
        let applied = applied_by(&status, &actor);
        let received = sequences_of_actor(&status, &actor);
        eprintln!(
            "{actor}: {sent} gradients sent, {applied} applied, {} dropped in all, sequences {received:?}",
            dropped(&status),
        );
        assert!(applied > 0, "{actor}: nothing applied: {status}");
        assert_eq!(
            received.missing, 0,
            "{actor}: gradients lost on the way: {received:?}; {status}"
        );
        assert_eq!(
            received.last_sum, sent,
            "{actor}: sent {sent}, the learner heard up to {received:?}; {status}"
        );
    }
    eprintln!("whole test {:?}", started.elapsed());
}

//! deploy/docker-compose.yml for real: builds the image (deploy/build-images.sh, from the
//! `rally` binary these tests run, or RALLY_BINARY), brings the cluster up under a project name of its
//! own, waits until the weights version advances with gradients from both actor containers,
//! then takes it down with its volume.
//!
//! Ignored by default: building the image and starting 12 containers takes minutes. Run it
//! where a Docker engine is available with
//! `cargo nextest run --workspace --run-ignored ignored-only -E 'test(compose)'`;
//! without an engine it fails naming it (it is ignored by `make test`; scripts/ci-compose.sh runs it).

use rally_tests::docker::{output, rally_image, repo_root};
use rally_tests::require::{need, Need};
use rally_tests::status::applied_by_actor as applied_by;
use serde_json::Value;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

/// Starting 12 containers on a small machine, then the first gradients of 9 workers.
const PATIENCE: Duration = Duration::from_secs(300);

/// `docker compose` (v2 plugin) where there is one, else `docker-compose` (v1).
fn compose_program() -> Option<Vec<&'static str>> {
    let works = |program: &[&str]| {
        Command::new(program[0])
            .args(&program[1..])
            .arg("version")
            .output()
            .is_ok_and(|out| out.status.success())
    };
    [vec!["docker", "compose"], vec!["docker-compose"]]
        .into_iter()
        .find(|program| works(program))
}

/// The cluster of one test, taken down (with its volume) when dropped.
struct Cluster {
    program: Vec<&'static str>,
    project: String,
}

impl Cluster {
    fn command(&self) -> Command {
        let mut command = Command::new(self.program[0]);
        command.args(&self.program[1..]).args([
            "-p",
            &self.project,
            "-f",
            repo_root()
                .join("deploy/docker-compose.yml")
                .to_str()
                .unwrap(),
        ]);
        command
    }

    fn run(&self, args: &[&str]) -> Output {
        let out = output(self.command().args(args));
        assert!(
            out.status.success(),
            "compose {args:?} failed: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        out
    }

    /// The learner's status, read by `rally monitor` inside the learner's container.
    fn status(&self) -> Option<Value> {
        let out = output(self.command().args([
            "exec",
            "-T",
            "learner",
            "rally",
            "monitor",
            "--config=/etc/rally/run.toml",
            "--connect=tcp/127.0.0.1:7447",
            "--json",
            "--once",
            "--timeout-s=10",
        ]));
        let text = String::from_utf8_lossy(&out.stdout);
        text.lines()
            .find_map(|line| serde_json::from_str(line).ok())
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        if std::thread::panicking() {
            let logs = output(self.command().args(["logs", "--tail=30"]));
            eprintln!(
                "--- compose logs ---\n{}",
                String::from_utf8_lossy(&logs.stdout)
            );
        }
        let _ = output(
            self.command()
                .args(["down", "--volumes", "--timeout", "30"]),
        );
    }
}

#[test]
#[ignore = "builds the Docker image and starts 12 containers: minutes"]
fn compose_cluster_trains_with_both_actor_machines() {
    need(Need::Docker);
    let program = compose_program()
        .expect("missing prerequisite: neither `docker compose` nor `docker-compose` is installed");
    let started = Instant::now();
    // The image takes the binary these tests run (RALLY_BINARY, if set, wins): no release
    // build just for this test. The compose file runs RALLY_IMAGE, or rally:latest.
    let image = rally_image();
    eprintln!("image {image} ready after {:?}", started.elapsed());

    let cluster = Cluster {
        program,
        project: format!("rally-test-{}", std::process::id()),
    };
    cluster.run(&["up", "-d"]);
    eprintln!("cluster up in {:?}", started.elapsed());

    let deadline = Instant::now() + PATIENCE;
    let mut first: Option<Value> = None;
    loop {
        let status = cluster.status();
        if let Some(status) = status {
            let both = applied_by(&status, "machine-a") > 0 && applied_by(&status, "machine-b") > 0;
            match &first {
                None if both => first = Some(status),
                Some(earlier) if status["version"].as_u64() > earlier["version"].as_u64() => {
                    eprintln!(
                        "trained in {:?}: {earlier}\nthen {status}",
                        started.elapsed()
                    );
                    break;
                }
                _ => {}
            }
        }
        assert!(
            Instant::now() < deadline,
            "no advancing version with gradients of both actor machines within {PATIENCE:?}"
        );
        std::thread::sleep(Duration::from_secs(2));
    }
}

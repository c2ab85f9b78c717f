//! End-to-end tests of rally: real processes, real TCP, real zenoh sessions.
//! Helpers to find the built binary and wait for things; the tests live in tests/.

pub mod cluster;
pub mod docker;
pub mod netlab;
pub mod python;
pub mod status;
pub mod tls;

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The `rally` binary of the profile these tests were built with (target/<profile>/rally).
/// Panics with the command to run when it has not been built.
pub fn rally_binary() -> PathBuf {
    let exe = std::env::current_exe().expect("the test executable's path");
    // target/<profile>/deps/<test>-<hash>: the binary sits two levels up.
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("the test executable lives in target/<profile>/deps");
    let binary = profile_dir.join("rally");
    assert!(
        binary.is_file(),
        "{} is missing: build it first with `cargo build -p rally` (the Makefile's test target does)",
        binary.display()
    );
    binary
}

/// Runs `rally <args>` to completion (logs at warn): whether it succeeded, and what it printed.
pub fn run_rally(args: &[&str]) -> (bool, String) {
    let output = Command::new(rally_binary())
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("rally runs");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    (output.status.success(), text)
}

/// Runs `rally <args>`; panics with its output unless it succeeds, else returns what it printed.
pub fn rally(args: &[&str]) -> String {
    let (ok, text) = run_rally(args);
    assert!(ok, "rally {args:?} failed:\n{text}");
    text
}

/// Runs `rally <args>`; panics unless it fails, else returns what it printed.
pub fn rally_fails(args: &[&str]) -> String {
    let (ok, text) = run_rally(args);
    assert!(!ok, "rally {args:?} succeeded:\n{text}");
    text
}

/// The rows of a CSV file as maps from column name to value (no quoted fields).
pub fn csv_rows(path: &Path) -> Vec<std::collections::BTreeMap<String, String>> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    lines
        .filter(|l| !l.trim().is_empty())
        .map(|line| {
            let values = line.split(',').map(str::to_string);
            header.iter().map(|h| h.to_string()).zip(values).collect()
        })
        .collect()
}

/// A loopback port that was free a moment ago (bind port 0, read it, release it).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free loopback port")
        .port()
}

/// Polls `check` every 50 ms until it returns `Some`, or panics after `timeout` saying `what`.
pub fn wait_for<T>(what: &str, timeout: Duration, mut check: impl FnMut() -> Option<T>) -> T {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(value) = check() {
            return value;
        }
        assert!(
            Instant::now() < deadline,
            "timed out after {timeout:?} waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A child process killed when dropped; its output goes to a log file that is printed when
/// the test fails, so a failure says what the service said.
pub struct Service {
    name: String,
    child: Option<Child>,
    log: PathBuf,
}

impl Service {
    /// Starts `rally <args>` with its stdout and stderr in `<log_dir>/<name>.log`.
    pub fn start(name: &str, log_dir: &Path, args: &[&str]) -> Service {
        let mut command = Command::new(rally_binary());
        command.args(args);
        Service::spawn(command, name, log_dir)
    }

    /// Starts `program <args>` (not rally: e.g. a Python game server) with its stdout and
    /// stderr in `<log_dir>/<name>.log`, in the directory `cwd`.
    pub fn start_program(
        program: &Path,
        cwd: &Path,
        name: &str,
        log_dir: &Path,
        args: &[&str],
    ) -> Service {
        let mut command = Command::new(program);
        command.args(args).current_dir(cwd);
        Service::spawn(command, name, log_dir)
    }

    /// Starts `rally <args>` inside the network namespace `netns` (as a process on another
    /// host). `ip netns exec` execs rally, so the child is rally itself and stopping it works.
    pub fn start_in_netns(netns: &str, name: &str, log_dir: &Path, args: &[&str]) -> Service {
        let mut command = Command::new("ip");
        command
            .args(["netns", "exec", netns])
            .arg(rally_binary())
            .args(args);
        Service::spawn(command, &format!("{name} (netns {netns})"), log_dir)
    }

    /// Runs `command` with its output in `<log_dir>/<first word of name>.log`.
    fn spawn(mut command: Command, name: &str, log_dir: &Path) -> Service {
        let file_name = name.split_whitespace().next().unwrap_or(name);
        let log = log_dir.join(format!("{file_name}.log"));
        let out = File::create(&log).expect("a log file");
        let err = out.try_clone().expect("a log file handle");
        // RALLY_TEST_LOG replaces the filter, e.g. to see zenoh's routing while debugging.
        let filter = std::env::var("RALLY_TEST_LOG").unwrap_or_else(|_| {
            "warn,rally=info,rally_learner=info,rally_actor=info,rally_game_bridge=info".into()
        });
        let child = command
            .env("RUST_LOG", filter)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start rally {name}: {e}"));
        Service {
            name: name.into(),
            child: Some(child),
            log,
        }
    }

    /// The service's output so far.
    pub fn output(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Whether the process is still running.
    pub fn is_running(&mut self) -> bool {
        match self.child.as_mut() {
            Some(child) => matches!(child.try_wait(), Ok(None)),
            None => false,
        }
    }

    /// The process id, while it runs.
    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    /// `kill -9`: the process ends at once, with no chance to save or say goodbye.
    pub fn kill(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }

    /// Sends SIGTERM and waits for a clean exit; panics (with the log) if it does not come.
    pub fn stop(&mut self, timeout: Duration) {
        let Some(mut child) = self.child.take() else {
            return;
        };
        let pid = child.id().to_string();
        let _ = Command::new("kill").args(["-TERM", &pid]).status();
        let deadline = Instant::now() + timeout;
        loop {
            match child.try_wait() {
                Ok(Some(status)) => {
                    assert!(
                        status.success(),
                        "{} exited with {status} after SIGTERM:\n{}",
                        self.name,
                        self.output()
                    );
                    return;
                }
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(50))
                }
                _ => {
                    let _ = child.kill();
                    let _ = child.wait();
                    panic!(
                        "{} did not stop within {timeout:?}:\n{}",
                        self.name,
                        self.output()
                    );
                }
            }
        }
    }
}

impl Drop for Service {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
        // Also the output of a process that was killed or stopped before the failure.
        if std::thread::panicking() {
            eprintln!("--- {} output ---\n{}", self.name, self.output());
        }
    }
}

/// A zenoh peer session connected to `endpoint`, with scouting off (test isolation).
pub fn zenoh_session(endpoint: &str) -> zenoh::Session {
    use zenoh::Wait;
    let mut config = zenoh::Config::default();
    config.insert_json5("mode", "\"peer\"").expect("mode");
    config
        .insert_json5("scouting/multicast/enabled", "false")
        .expect("scouting");
    config
        .insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]"))
        .expect("connect endpoint");
    config
        .insert_json5("listen/endpoints", "[\"tcp/127.0.0.1:0\"]")
        .expect("listen endpoint");
    zenoh::open(config).wait().expect("a zenoh session")
}

//! End-to-end tests of rally: real processes, real TCP, real zenoh sessions.
//! Helpers to find the built binary and wait for things; the tests live in tests/.

pub mod cluster;
pub mod docker;
pub mod netlab;
pub mod python;
pub mod require;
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

/// The rows of a CSV file as maps from column name to value, read with the csv crate (as the
/// run folder's files are written): quoted fields and commas inside them stay whole.
pub fn csv_rows(path: &Path) -> Vec<std::collections::BTreeMap<String, String>> {
    let mut reader =
        csv::Reader::from_path(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let header = reader
        .headers()
        .unwrap_or_else(|e| panic!("{}: no header: {e}", path.display()))
        .clone();
    reader
        .records()
        .map(|record| {
            let record = record.unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            header
                .iter()
                .map(str::to_string)
                .zip(record.iter().map(str::to_string))
                .collect()
        })
        .collect()
}

/// The width and height of the PNG at `path`, decoded (not just there: a truncated or empty
/// file fails here).
pub fn png_size(path: &Path) -> (u32, u32) {
    let image = image::open(path).unwrap_or_else(|e| panic!("{}: not a PNG: {e}", path.display()));
    (image.width(), image.height())
}

/// A loopback TCP port nobody listens on while this process runs: the local end of a
/// connection this process holds (and never closes), so the OS gives it to no other socket, and
/// a connection attempt there is refused at once (no listener). Not a port probed and released,
/// which another process could take meanwhile. For a port to listen on, listen on port 0 and
/// read the port back ([`Service::bus_endpoint`], [`Service::game_addr`]).
pub fn nobody_port() -> u16 {
    static HELD: std::sync::Mutex<Vec<(std::net::TcpStream, std::net::TcpStream)>> =
        std::sync::Mutex::new(Vec::new());
    let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("a loopback listener");
    let client = std::net::TcpStream::connect(listener.local_addr().expect("its address"))
        .expect("a loopback connection");
    let (server, _) = listener.accept().expect("the connection accepted");
    let port = client.local_addr().expect("the client's address").port();
    // The listener closes here; the connection keeps the client's port bound.
    HELD.lock()
        .unwrap_or_else(|p| p.into_inner())
        .push((client, server));
    port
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

/// How long a service may take to start and report where it listens (a debug build on a
/// shared 2-core machine).
const STARTUP: Duration = Duration::from_secs(60);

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
            "warn,rally=info,rally_bus=info,rally_learner=info,rally_actor=info,rally_game_bridge=info"
                .into()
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

    /// The first `protocol` endpoint (`tcp`, `quic`) its zenoh session says it listens on,
    /// once it says so: a service told to listen on port 0 gets its port from the OS (no probed
    /// port that another process can take meanwhile) and reports it (rally_bus's session log).
    pub fn bus_endpoint(&mut self, protocol: &str) -> String {
        let prefix = format!("{protocol}/");
        self.wait_in_log(&format!("its {protocol} bus endpoint"), |line| {
            let (_, endpoints) = line.split_once("listening on ")?;
            endpoints
                .split_whitespace()
                .find(|endpoint| endpoint.starts_with(&prefix))
                .map(str::to_string)
        })
    }

    /// The address after a "listening on " that the process printed at the start of a line (the
    /// Python game server's), once it did.
    pub fn printed_address(&mut self) -> String {
        self.wait_in_log("its address", |line| {
            line.strip_prefix("listening on ")
                .map(|addr| addr.trim().to_string())
        })
    }

    /// The address a `rally game` server listens on, once it says so (`--listen 127.0.0.1:0`
    /// gets its port from the OS).
    pub fn game_addr(&mut self) -> String {
        self.wait_in_log("its game address", |line| {
            if !line.contains("game server listening") {
                return None;
            }
            line.split_whitespace()
                .find_map(|field| field.strip_prefix("addr="))
                .map(str::to_string)
        })
    }

    /// Waits for the first log line `parse` takes; panics with the log if the process ends or
    /// a minute goes by first.
    fn wait_in_log(&mut self, what: &str, parse: impl Fn(&str) -> Option<String>) -> String {
        let name = self.name.clone();
        wait_for(&format!("{name} to report {what}"), STARTUP, || {
            let found = self.output().lines().find_map(&parse);
            if found.is_none() && !self.is_running() {
                panic!("{name} ended before reporting {what}:\n{}", self.output());
            }
            found
        })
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

/// The learner's current weights, asked for with a query (as a late-joining actor does);
/// `None` when no valid reply came within a second.
pub fn query_weights(session: &zenoh::Session, run: &str) -> Option<rally_proto::bus::Weights> {
    use prost::Message;
    use zenoh::Wait;
    let replies = session
        .get(format!("rally/{run}/weights"))
        .timeout(Duration::from_secs(1))
        .wait()
        .ok()?;
    let reply = replies.recv().ok()?;
    let sample = reply.result().ok()?;
    rally_proto::bus::Weights::decode(sample.payload().to_bytes().as_ref()).ok()
}

/// A zenoh peer session connected to `endpoint`, with scouting off (test isolation); it listens
/// on a loopback port the OS picks.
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

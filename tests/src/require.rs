//! The prerequisites some end-to-end tests need, checked at the start of those tests.
//!
//! Such a test is `#[cfg_attr(not(rally_require_<name>), ignore = "...")]`: it runs only when
//! `RALLY_REQUIRE` names its prerequisite (tests/build.rs; .ci/run sets it) or nextest is told
//! to run ignored tests, and is reported as skipped otherwise. Once it runs, a missing
//! prerequisite fails it with the missing piece named: it never passes by returning early.

use std::process::Command;

/// What a test needs from the machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Need {
    /// Root, `ip netns` and iptables: hosts as network namespaces.
    Netns,
    /// `openssl`, to make the test certificates of the QUIC links.
    Openssl,
    /// The project's Python with the `rally_gym` package (`scripts/python-tests.sh install`).
    Python,
    /// A Docker engine that answers (`docker info`).
    Docker,
}

impl Need {
    /// The name in `RALLY_REQUIRE`.
    pub fn name(self) -> &'static str {
        match self {
            Need::Netns => "netns",
            Need::Openssl => "openssl",
            Need::Python => "python",
            Need::Docker => "docker",
        }
    }

    /// Whether the machine has it; `Err` says what is missing.
    pub fn check(self) -> Result<(), String> {
        match self {
            Need::Netns => {
                // One name per check: tests of one process may check at the same time.
                static CHECKS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
                let check = CHECKS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let probe = format!("rally-probe-{}-{check}", std::process::id());
                succeeds("ip", &["netns", "add", &probe])
                    .map(|()| {
                        let _ = succeeds("ip", &["netns", "del", &probe]);
                    })
                    .and_then(|()| succeeds("iptables", &["-L", "INPUT", "-n"]))
                    .map_err(|why| format!("network namespaces need root, ip and iptables: {why}"))
            }
            Need::Openssl => succeeds("openssl", &["version"])
                .map_err(|why| format!("openssl makes the test certificates: {why}")),
            Need::Python => {
                let python = crate::python::python();
                succeeds(
                    python.to_str().unwrap_or("python"),
                    &["-c", "import rally_gym"],
                )
                .map_err(|why| {
                    format!(
                        "{} cannot import rally_gym ({why}); install it with \
                             `scripts/python-tests.sh install`",
                        python.display()
                    )
                })
            }
            Need::Docker => succeeds("docker", &["info"])
                .map_err(|why| format!("no Docker engine answers `docker info`: {why}")),
        }
    }
}

/// Fails the test, naming the missing prerequisite, unless the machine has `need`.
pub fn need(need: Need) {
    if let Err(why) = need.check() {
        panic!(
            "missing prerequisite {:?}: {why} (this test runs when RALLY_REQUIRE names it, or \
             with nextest's --run-ignored; without either it is skipped)",
            need.name()
        );
    }
}

/// Runs `program args`; `Err` with its last line of output when it fails or cannot start.
fn succeeds(program: &str, args: &[&str]) -> Result<(), String> {
    match Command::new(program).args(args).output() {
        Ok(out) if out.status.success() => Ok(()),
        Ok(out) => Err(format!(
            "`{program} {}` exited with {}: {}",
            args.join(" "),
            out.status,
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .last()
                .unwrap_or_default()
        )),
        Err(err) => Err(format!("cannot run {program}: {err}")),
    }
}

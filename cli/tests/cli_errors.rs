//! The CLI's behaviour at its edges, run as a user runs it: a closed pipe, a wrong bus
//! endpoint, redirected logs, `rally doctor`'s report.

use std::process::{Command, Output, Stdio};

fn rally() -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_rally"));
    command.env_remove("RUST_LOG");
    command
}

fn text(output: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    )
}

/// A loopback TCP port nobody listens on while the returned connection lives: its client's
/// local port, bound by that connection (so no other socket gets it) and with no listener (so
/// a connection there is refused at once). Not a port probed and released, which another
/// process could take meanwhile.
fn nobody_port() -> (u16, [std::net::TcpStream; 2]) {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let client = std::net::TcpStream::connect(listener.local_addr().unwrap()).unwrap();
    let (server, _) = listener.accept().unwrap();
    (client.local_addr().unwrap().port(), [client, server])
}

#[test]
fn a_closed_pipe_ends_quietly_instead_of_panicking() {
    // `rally track list | head -0`: the reader is gone before the first line is written
    // (dropped at once; the binary takes far longer than that to start and load libtorch).
    let mut child = rally()
        .args(["track", "list"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let output = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        !stderr.contains("panicked"),
        "panicked on a closed pipe:\n{stderr}"
    );
    assert_ne!(
        output.status.code(),
        Some(101),
        "exit 101 (a panic):\n{stderr}"
    );
}

#[test]
fn monitor_with_a_wrong_endpoint_fails_soon_and_names_it() {
    let (port, _held) = nobody_port();
    let endpoint = &format!("tcp/127.0.0.1:{port}");
    // A status timeout far beyond the peer check: the error must be the peer check's (no peer
    // answered), not the status timeout's, whatever the machine's speed.
    let output = rally()
        .args(["monitor", "--run", "nobody", "--connect", endpoint])
        .args(["--timeout-s", "600"])
        .output()
        .unwrap();
    let said = text(&output);
    assert!(!output.status.success(), "monitor succeeded:\n{said}");
    assert!(
        said.contains(endpoint),
        "the error does not name {endpoint}:\n{said}"
    );
    assert!(
        said.contains("no zenoh peer answered within 10 s") && !said.contains("no status on"),
        "a wrong endpoint must fail the peer check, not wait for the status timeout:\n{said}"
    );
    assert_eq!(
        said.lines().filter(|l| l.starts_with("error:")).count(),
        1,
        "{said}"
    );
}

#[test]
fn monitor_timeout_names_the_key_and_the_endpoints() {
    let output = rally()
        .args(["monitor", "--run", "nobody", "--timeout-s", "1"])
        .output()
        .unwrap();
    let said = text(&output);
    assert!(!output.status.success(), "monitor succeeded:\n{said}");
    assert!(said.contains("rally/nobody/status"), "{said}");
    assert!(said.contains("no endpoint given"), "{said}");
}

#[test]
fn redirected_logs_carry_no_colour_codes() {
    let output = rally()
        .args(["monitor", "--run", "nobody", "--timeout-s", "1"])
        .env("RUST_LOG", "info")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("INFO"), "no log line to check:\n{stderr}");
    assert!(
        !stderr.contains('\u{1b}'),
        "ANSI escape in redirected stderr:\n{stderr:?}"
    );
}

#[test]
fn doctor_prints_the_libtorch_version_it_promises() {
    let output = rally().arg("doctor").output().unwrap();
    let said = text(&output);
    assert!(output.status.success(), "{said}");
    let version = said
        .lines()
        .find_map(|l| l.strip_prefix("libtorch version:"))
        .unwrap_or_else(|| panic!("no version line:\n{said}"))
        .trim();
    assert!(
        version.chars().next().is_some_and(|c| c.is_ascii_digit()),
        "not a version: {version:?}\n{said}"
    );
}

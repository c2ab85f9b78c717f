//! Test certificates for the TLS bus tests, made with openssl.

use std::path::Path;
use std::process::Command;

/// A CA (`ca.pem`) and a learner certificate (`learner.pem`, `learner-key.pem`, CN=learner)
/// for 127.0.0.1 (the name peers verify), in `dir`. `None` when openssl is not installed.
pub fn make_certificates(dir: &Path) -> Option<()> {
    let openssl = |args: &str| {
        let out = Command::new("openssl")
            .args(args.split_whitespace())
            .current_dir(dir)
            .output()
            .ok()?;
        assert!(
            out.status.success(),
            "openssl {args} failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        Some(())
    };
    std::fs::write(
        dir.join("san.ext"),
        "subjectAltName=IP:127.0.0.1,DNS:localhost",
    )
    .unwrap();
    openssl(
        "req -x509 -newkey rsa:2048 -nodes -days 2 -subj /CN=rally-test-ca \
         -keyout ca-key.pem -out ca.pem",
    )?;
    openssl(
        "req -newkey rsa:2048 -nodes -subj /CN=learner -keyout learner-key.pem -out learner.csr",
    )?;
    openssl(
        "x509 -req -in learner.csr -CA ca.pem -CAkey ca-key.pem -CAcreateserial -days 2 \
         -extfile san.ext -out learner.pem",
    )
}

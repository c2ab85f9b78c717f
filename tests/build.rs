//! Which prerequisite-bound tests run: `RALLY_REQUIRE` (a comma list, e.g.
//! `docker,netns,openssl,python`; .ci/run sets it) turns each named prerequisite's tests on, as
//! cfg `rally_require_<name>`. The others are `#[ignore]`d, so nextest lists them as skipped
//! instead of passing them; a required one whose prerequisite is missing fails, naming it
//! (src/require.rs). docs/reliability.md, "Prerequisites".

/// The prerequisites tests can name; `root` is the same as `netns` (namespaces need root).
const KNOWN: [&str; 4] = ["docker", "netns", "openssl", "python"];

fn main() {
    println!("cargo::rerun-if-env-changed=RALLY_REQUIRE");
    for name in KNOWN {
        println!("cargo::rustc-check-cfg=cfg(rally_require_{name})");
    }
    let required = std::env::var("RALLY_REQUIRE").unwrap_or_default();
    for name in required.split(',').map(str::trim).filter(|n| !n.is_empty()) {
        let name = if name == "root" { "netns" } else { name };
        if KNOWN.contains(&name) {
            println!("cargo::rustc-cfg=rally_require_{name}");
        } else {
            // pytorch and the like are other crates' (agent/); not an error here.
            println!("cargo::warning=RALLY_REQUIRE names {name:?}, which no end-to-end test needs");
        }
    }
}

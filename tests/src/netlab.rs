//! Linux network namespaces as "hosts", joined by veth pairs, for tests of a cluster across
//! machines over real TCP. Needs root (or CAP_NET_ADMIN): tests check with `require::need(Need::Netns)`.

use std::process::Command;

/// Runs `ip <args>`; the error says which command failed and what ip said.
pub fn ip(args: &[&str]) -> Result<(), String> {
    run("ip", args)
}

fn run(program: &str, args: &[&str]) -> Result<(), String> {
    let out = Command::new(program)
        .args(args)
        .output()
        .map_err(|e| format!("cannot run {program}: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "{program} {} failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// Network namespaces ("hosts") and veth links between them; deleted on drop, even when the
/// test fails. Link `n` joins two namespaces (or one and this test's), on subnet 10.<base>.n.0/24.
pub struct NetLab {
    id: u32,
    namespaces: Vec<String>,
    base: u32,
    /// The namespaces of each link's two ends (`None`: this test's), by link number (1-based).
    link_ends: Vec<(String, Option<String>)>,
}

impl NetLab {
    /// Namespaces `rally<pid><base>-<name>` with their loopback up, or why they cannot be made.
    /// `base` picks the subnets; concurrent tests use different ones.
    pub fn new(names: &[&str], base: u32) -> Result<NetLab, String> {
        // The base too: tests of one process (libtest threads) make labs at the same time.
        let id = std::process::id() % 100_000 * 1000 + base % 1000;
        let mut lab = NetLab {
            id,
            namespaces: Vec::new(),
            base,
            link_ends: Vec::new(),
        };
        for name in names {
            let netns = format!("rally{id}-{name}");
            let _ = ip(&["netns", "del", &netns]);
            ip(&["netns", "add", &netns])?;
            lab.namespaces.push(netns.clone());
            ip(&["-n", &netns, "link", "set", "lo", "up"])?;
        }
        Ok(lab)
    }

    /// The next link, from namespace `first` (address .1) to namespace `second` or, when
    /// `None`, to this test's own namespace (address .2). No routes beyond the link: hosts
    /// not linked directly cannot reach each other.
    pub fn link(&mut self, first: usize, second: Option<usize>) -> Result<(), String> {
        let n = self.link_ends.len() as u32 + 1;
        let (first_end, second_end) = (self.device(n, 1), self.device(n, 2));
        let first_ns = self.namespaces[first].clone();
        ip(&[
            "link",
            "add",
            &first_end,
            "type",
            "veth",
            "peer",
            "name",
            &second_end,
        ])?;
        self.link_ends
            .push((first_ns.clone(), second.map(|i| self.namespaces[i].clone())));
        ip(&["link", "set", &first_end, "netns", &first_ns])?;
        let mut second_ns = Vec::new();
        if let Some(index) = second {
            ip(&["link", "set", &second_end, "netns", &self.namespaces[index]])?;
            second_ns = vec!["-n", self.namespaces[index].as_str()];
        }
        for (netns, dev, host) in [
            (vec!["-n", first_ns.as_str()], &first_end, 1),
            (second_ns, &second_end, 2),
        ] {
            let address = format!("{}/24", self.address(n, host));
            ip(&[netns.as_slice(), &["addr", "add", &address, "dev", dev]].concat())?;
            ip(&[netns.as_slice(), &["link", "set", dev, "up"]].concat())?;
        }
        Ok(())
    }

    fn device(&self, link: u32, end: u32) -> String {
        format!("v{link}{end}-{}", self.id)
    }

    /// The address of end `host` (1 or 2) of link `link`.
    pub fn address(&self, link: u32, host: u32) -> String {
        format!("10.{}.{link}.{host}", self.base)
    }

    pub fn netns(&self, index: usize) -> &str {
        &self.namespaces[index]
    }

    /// Takes link `link` down or up at its first end (a pulled cable, as far as TCP can tell).
    pub fn set_link(&self, link: u32, up: bool) {
        let (netns, _) = &self.link_ends[link as usize - 1];
        let state = if up { "up" } else { "down" };
        ip(&["-n", netns, "link", "set", &self.device(link, 1), state]).unwrap();
    }

    /// Drops (`drop` true) or lets through again every packet arriving at either end of link
    /// `link`, with an iptables rule in each end's namespace. The links stay up and nothing
    /// answers: TCP neither closes nor resets, so only zenoh's lease can tell the peer is gone.
    pub fn drop_packets(&self, link: u32, drop: bool) -> Result<(), String> {
        let (first_ns, second_ns) = &self.link_ends[link as usize - 1];
        let action = if drop { "-I" } else { "-D" };
        for (netns, end) in [(Some(first_ns), 1), (second_ns.as_ref(), 2)] {
            let dev = self.device(link, end);
            let rule = [action, "INPUT", "-i", dev.as_str(), "-j", "DROP"];
            match netns {
                Some(netns) => run(
                    "ip",
                    &[&["netns", "exec", netns.as_str(), "iptables"], &rule[..]].concat(),
                )?,
                None => run("iptables", &rule)?,
            }
        }
        Ok(())
    }
}

impl Drop for NetLab {
    fn drop(&mut self) {
        // Deleting a namespace deletes its veth ends, and with them their peers (and the rules
        // of the namespace); a rule in this test's namespace names a device that is gone.
        for (link, (_, second)) in self.link_ends.iter().enumerate() {
            if second.is_none() {
                let dev = self.device(link as u32 + 1, 2);
                let _ = run("iptables", &["-D", "INPUT", "-i", &dev, "-j", "DROP"]);
            }
        }
        for netns in &self.namespaces {
            if let Err(err) = ip(&["netns", "del", netns]) {
                eprintln!("cleanup: {err}");
            }
        }
    }
}

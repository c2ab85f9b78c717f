//! The benchmark's figures as text tables (one row per case).

use crate::Figures;
use std::fmt::Write;

/// Two tables: the learner's throughput, time split and staleness; the weights' delivery.
pub fn tables(figures: &[Figures]) -> String {
    let mut out = String::new();
    let Some(first) = figures.first() else {
        return out;
    };
    let _ = writeln!(
        out,
        "learner ({:?} topology; gradients {:.2} MB, weights {:.2} MB a message; ms per applied update, encode/publish per publication)",
        first.topology,
        first.gradient_bytes as f64 / 1e6,
        first.weights_bytes as f64 / 1e6
    );
    let _ = writeln!(
        out,
        "{:>5} {:>9} {:>6} {:>5} | {:>8} {:>10} {:>8} | {:>6} {:>6} {:>6} {:>6} | {:>6} {:>7} {:>6} {:>5} | {:>6} {:>5} | {:>7} {:>7} {:>7} {:>5}",
        "K", "hosts x W", "reduce", "rate", "upd/s", "decisions/s", "in MB/s",
        "decode", "check", "optim", "update", "enc", "publish", "pubs/s", "busy",
        "stale", "max", "sent", "applied", "dropped", "lost"
    );
    for f in figures {
        let c = &f.case;
        let s = &f.split;
        let dropped: u64 = f.dropped.values().sum();
        let _ = writeln!(
            out,
            "{:>5} {:>9} {:>6} {:>5} | {:>8.1} {:>10.0} {:>8.1} | {:>6.2} {:>6.2} {:>6.2} {:>6.2} | {:>6.2} {:>7.2} {:>6.1} {:>4.0}% | {:>6.2} {:>5} | {:>7} {:>7} {:>7} {:>5}",
            c.workers(),
            format!("{}x{}", c.hosts, c.workers_per_host),
            if c.reduce { "yes" } else { "no" },
            rate(c.rate_per_worker),
            f.updates_per_s,
            f.decisions_per_s,
            f.sent_bytes_per_s / 1e6,
            s.decode_ms,
            s.check_ms,
            s.optimizer_ms,
            s.update_ms,
            s.encode_ms_per_publication,
            s.publish_ms_per_publication,
            f.publications_per_s,
            s.busy * 100.0,
            f.staleness_mean,
            f.staleness_max,
            f.sent,
            f.applied,
            dropped,
            f.sent.saturating_sub(f.received),
        );
    }
    if figures.iter().any(|f| f.case.subscribers > 0) {
        let _ = writeln!(
            out,
            "\nweights delivery to N subscribers (besides the hosts)"
        );
        let _ = writeln!(
            out,
            "{:>5} {:>5} | {:>6} {:>8} {:>8} {:>10} {:>10} {:>7} | {:>12}",
            "N",
            "K",
            "pubs/s",
            "p50 ms",
            "p99 ms",
            "per sub/s",
            "subs MB/s",
            "missed",
            "hosts MB/s"
        );
        for f in figures.iter().filter(|f| f.case.subscribers > 0) {
            let ms = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.1}"));
            let _ = writeln!(
                out,
                "{:>5} {:>5} | {:>6.1} {:>8} {:>8} {:>10.2} {:>10.1} {:>6.1}% | {:>12.1}",
                f.case.subscribers,
                f.case.workers(),
                f.publications_per_s,
                ms(f.delivery_p50_ms),
                ms(f.delivery_p99_ms),
                f.delivered_per_s_per_subscriber,
                f.subscribers_bytes_per_s / 1e6,
                f.missed_share * 100.0,
                f.hosts_weights_bytes_per_s / 1e6,
            );
        }
    }
    let reduced: Vec<&Figures> = figures.iter().filter(|f| f.case.reduce).collect();
    for f in reduced {
        if let Some(ms) = f.reduce_ms_per_part {
            let _ = writeln!(
                out,
                "reducer ({} hosts x {}): {ms:.2} ms per worker message summed",
                f.case.hosts, f.case.workers_per_host
            );
        }
    }
    for f in figures {
        if !f.senders_unaccounted.is_empty() || !f.dropped.is_empty() {
            let _ = writeln!(
                out,
                "K {} N {}: dropped {:?}; last message not heard from {:?}",
                f.case.workers(),
                f.case.subscribers,
                f.dropped,
                f.senders_unaccounted
            );
        }
    }
    out
}

fn rate(rate: f64) -> String {
    if rate > 0.0 {
        format!("{rate}")
    } else {
        "max".into()
    }
}

//! `rally bench learner` without the rally binary (for a checkout whose cli is not built):
//! `cargo run -p rally-scale --example learner_bench -- [router|direct] WORKERS SUBSCRIBERS
//! REDUCE SECONDS`, e.g. `router 2,8,32 1,8,32,128 no 8`. The defaults are the command's.

use rally_agent::{EncoderKind, HeadKind, ModelConfig, RmsPropConfig};
use rally_learner::WeightsDtype;
use rally_scale::bench::{run_sweep, Setup, Sweep};
use std::time::Duration;

fn list(arg: Option<&String>, default: &[u32]) -> Vec<u32> {
    arg.map(|a| a.split(',').filter_map(|n| n.parse().ok()).collect())
        .unwrap_or_else(|| default.to_vec())
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let topology = args
        .first()
        .and_then(|t| t.parse().ok())
        .unwrap_or(rally_scale::Topology::Router);
    let reduce = match args.get(3).map(String::as_str) {
        Some("yes") => vec![true],
        Some("both") => vec![false, true],
        _ => vec![false],
    };
    let seconds: f64 = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(8.0);
    let setup = Setup {
        message_kind: rally_bus::GradientsKind::Loss,
        model: ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete),
        optimizer: RmsPropConfig::default(),
        warmup: Duration::from_secs(3),
        window: Duration::from_secs_f64(seconds),
        decisions_per_message: 120,
        in_flight: 2,
        weights_interval_ms: 100,
        weights_dtype: WeightsDtype::F32,
        max_staleness: rally_learner::LearnerConfig::default().max_staleness,
    };
    let cases = Sweep {
        workers: list(args.get(1), &[2, 8, 32]),
        workers_per_host: 16,
        subscribers: list(args.get(2), &[1, 8, 32, 128]),
        subscriber_workers: 2,
        rate_per_worker: 0.0,
        reduce,
    }
    .cases();
    match run_sweep(topology, &setup, &cases, |f| println!("{}", f.to_json())) {
        Ok(figures) => println!("{}", rally_scale::report::tables(&figures)),
        Err(err) => {
            eprintln!("learner_bench: {err}");
            std::process::exit(1);
        }
    }
}

//! The load generator end to end, small: a real zenoh router, the real learner service and
//! simulated hosts putting gradients of a small network; every message sent must be applied
//! and the figures must come out.

use rally_agent::{EncoderKind, HeadKind, ModelConfig, RmsPropConfig};
use rally_learner::WeightsDtype;
use rally_scale::bench::{run_case, Case, Setup};
use rally_scale::topology::{Bus, Topology};
use std::time::Duration;

fn setup() -> Setup {
    let mut model = ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete);
    model.image_width = 32;
    model.image_height = 32;
    Setup {
        message_kind: rally_bus::GradientsKind::Loss,
        model,
        optimizer: RmsPropConfig::default(),
        warmup: Duration::from_millis(300),
        window: Duration::from_millis(1500),
        decisions_per_message: 120,
        in_flight: 2,
        weights_interval_ms: 100,
        weights_dtype: WeightsDtype::F32,
        // These tests check that every message is accounted for; on a loaded machine a host
        // that missed a weights push sends messages past the default 32, which the learner
        // rightly drops (docs/scaling.md measures staleness at the defaults).
        max_staleness: 10_000,
    }
}

#[test]
fn every_gradient_sent_through_a_router_is_applied_and_timed() {
    let bus = Bus::start(Topology::Router).unwrap();
    let case = Case {
        hosts: 2,
        workers_per_host: 2,
        subscribers: 2,
        rate_per_worker: 20.0,
        reduce: false,
    };
    let f = run_case(&bus, &setup(), &case, "scale-test").unwrap();
    assert!(f.sent > 0, "{f:?}");
    assert_eq!(f.received, f.sent, "{f:?}");
    assert_eq!(f.applied, f.sent, "{f:?}");
    assert!(f.dropped.is_empty(), "{f:?}");
    assert!(f.senders_unaccounted.is_empty(), "{f:?}");
    assert!(f.updates_per_s > 0.0, "{f:?}");
    assert_eq!(f.decisions_per_s, f.updates_per_s * 120.0);
    assert!(
        f.split.optimizer_ms > 0.0 && f.split.decode_ms > 0.0,
        "{f:?}"
    );
    assert!(f.publications_per_s > 0.0, "{f:?}");
    assert!(f.delivery_p50_ms.is_some() && f.delivery_p99_ms >= f.delivery_p50_ms);
    assert!(
        f.subscribers_bytes_per_s > 0.0 && f.weights_bytes > 0,
        "{f:?}"
    );
}

#[test]
fn a_reducing_host_sends_one_message_per_round() {
    let bus = Bus::start(Topology::Direct).unwrap();
    let case = Case {
        hosts: 1,
        workers_per_host: 3,
        subscribers: 0,
        rate_per_worker: 10.0,
        reduce: true,
    };
    let f = run_case(&bus, &setup(), &case, "scale-reduce").unwrap();
    assert!(f.sent > 0, "{f:?}");
    assert_eq!(f.applied, f.sent, "{f:?}");
    assert!(f.senders_unaccounted.is_empty(), "{f:?}");
    // Each applied update is three workers' rounds.
    assert_eq!(f.decisions_per_s, f.updates_per_s * 360.0);
    assert!(f.reduce_ms_per_part.is_some_and(|ms| ms > 0.0), "{f:?}");
}

/// Hosts' weights changes (`local_steps`) take the learner's other path, an addition instead of
/// an RMSProp step: every one sent is applied, and timed.
#[test]
fn every_weights_change_sent_is_applied_and_timed() {
    let bus = Bus::start(Topology::Direct).unwrap();
    let case = Case {
        hosts: 1,
        workers_per_host: 2,
        subscribers: 0,
        rate_per_worker: 20.0,
        reduce: false,
    };
    let setup = Setup {
        message_kind: rally_bus::GradientsKind::WeightsChange,
        ..setup()
    };
    let f = run_case(&bus, &setup, &case, "scale-change").unwrap();
    assert!(f.sent > 0, "{f:?}");
    assert_eq!(f.applied, f.sent, "{f:?}");
    assert!(f.dropped.is_empty(), "{f:?}");
    assert!(f.senders_unaccounted.is_empty(), "{f:?}");
    assert!(f.split.optimizer_ms > 0.0, "{f:?}");
}

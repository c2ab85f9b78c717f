//! Puts and gets with the QoS docs/bus.md gives each kind of message.

use crate::{zenoh_error, BusError, Keys};
use std::time::Duration;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::{Session, Wait};

/// Puts a message that must arrive (gradients, run stats) so it is never dropped: congestion
/// control Block waits for room in the transmission queue instead of discarding, as zenoh's
/// default Drop would. (zenoh still closes a link whose queue stays full for 5 s: the workers'
/// receipts keep the learner's end from getting there, docs/bus.md.)
pub fn put_reliable(session: &Session, key: &str, payload: Vec<u8>) -> Result<(), BusError> {
    put(
        session,
        key,
        payload,
        CongestionControl::Block,
        Priority::Data,
    )
}

/// Puts a message that the next one supersedes (weights, status): congestion control Drop, so
/// a slow reader costs the sender at most zenoh's `max_wait_before_drop_fragments` (50 ms)
/// and that reader one message, instead of blocking the sender until zenoh closes the link.
/// An actor that misses weights asks for the newest (actor/src/receiver.rs).
pub fn put_lossy(session: &Session, key: &str, payload: Vec<u8>) -> Result<(), BusError> {
    put(
        session,
        key,
        payload,
        CongestionControl::Drop,
        Priority::Data,
    )
}

/// Puts a small message that must not wait behind big ones nor block its sender (the
/// learner's receipts): congestion control Drop, the highest data priority, sent at once
/// (express). A dropped one is made good by the next, which supersedes it.
pub fn put_urgent(session: &Session, key: &str, payload: Vec<u8>) -> Result<(), BusError> {
    session
        .put(key, payload)
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::InteractiveHigh)
        .express(true)
        .wait()
        .map_err(|err| zenoh_error("put", key, err))
}

fn put(
    session: &Session,
    key: &str,
    payload: Vec<u8>,
    congestion: CongestionControl,
    priority: Priority,
) -> Result<(), BusError> {
    session
        .put(key, payload)
        .congestion_control(congestion)
        .priority(priority)
        .wait()
        .map_err(|err| zenoh_error("put", key, err))
}

/// Asks the bus for the latest weights (the learner's queryable) and returns the last reply's
/// payload, or `None` when nobody answered within `timeout`.
pub fn query_latest_weights(
    session: &Session,
    keys: &Keys,
    timeout: Duration,
) -> Result<Option<Vec<u8>>, BusError> {
    let key = keys.weights();
    let replies = session
        .get(&key)
        .congestion_control(CongestionControl::Block)
        .timeout(timeout)
        .wait()
        .map_err(|err| zenoh_error("get", &key, err))?;
    let mut newest = None;
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            newest = Some(sample.payload().to_bytes().into_owned());
        }
    }
    Ok(newest)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::BusConfig;

    #[test]
    fn two_peers_exchange_a_reliable_put() {
        // Port 0: the OS picks, and the session says which (no probe-and-release race).
        let learner = BusConfig {
            listen: vec!["tcp/127.0.0.1:0".into()],
            ..Default::default()
        }
        .open()
        .unwrap();
        let actor = BusConfig {
            connect: crate::listen_locators(&learner),
            ..Default::default()
        }
        .open()
        .unwrap();
        let keys = Keys::new("t").unwrap();
        let sub = learner.declare_subscriber(keys.all_grads()).wait().unwrap();
        let payload = vec![7u8; 3 << 20];
        // The subscription takes a moment to reach the other peer; retry the put until it lands.
        let deadline = std::time::Instant::now() + Duration::from_secs(5);
        let received = loop {
            put_reliable(&actor, &keys.grads("a", 0), payload.clone()).unwrap();
            if let Ok(Some(sample)) = sub.recv_timeout(Duration::from_millis(200)) {
                break sample;
            }
            assert!(std::time::Instant::now() < deadline, "no sample arrived");
        };
        assert_eq!(received.key_expr().as_str(), "rally/t/grads/a/0");
        assert_eq!(received.payload().to_bytes().as_ref(), payload.as_slice());
    }
}

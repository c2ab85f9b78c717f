//! The worker's probe ([`Probe`]): recorded once from one gradient's rollouts, then measured at
//! most once per `every` with the weights the worker acts with; its figures ride on a gradient.

use rally_agent::{ActorCritic, Probe, ProbeStats, Rollout};
use std::time::{Duration, Instant};

/// The gradient whose rollouts become the worker's probe: within seconds of its start, so that
/// every run has one, and after the first few (while games may still be connecting).
const PROBE_AT_GRADIENT: u64 = 20;

/// Steps kept of each of that gradient's rollouts: 10 of 20 halves a measurement's cost (a
/// measurement of 6 x 20 steps took 58 ms, nearly half an update over them, `encoders` bench).
const PROBE_STEPS_PER_ROLLOUT: usize = 10;

/// When the probe is measured, and the probe once recorded.
pub struct Probing {
    every: Option<Duration>,
    gradients: u64,
    probe: Option<Probe>,
    last: Option<Instant>,
}

impl Probing {
    /// Measured at most once per `every_s` seconds; never with 0.
    pub fn new(every_s: f64) -> Self {
        Self {
            every: (every_s > 0.0).then(|| Duration::from_secs_f64(every_s)),
            gradients: 0,
            probe: None,
            last: None,
        }
    }

    /// The probe's figures to send with the gradient of `rollouts`, when their turn has come
    /// (the probe recorded first, from the `PROBE_AT_GRADIENT`-th gradient's rollouts).
    pub fn measure(
        &mut self,
        model: &ActorCritic,
        rollouts: &[Rollout],
        worker: u32,
    ) -> Option<ProbeStats> {
        let every = self.every?;
        self.gradients += 1;
        if self.probe.is_none() {
            if self.gradients < PROBE_AT_GRADIENT {
                return None;
            }
            self.probe = Probe::new(rollouts, PROBE_STEPS_PER_ROLLOUT).ok();
        }
        if self.last.is_some_and(|last| last.elapsed() < every) {
            return None;
        }
        self.last = Some(Instant::now());
        match self.probe.as_mut()?.measure(model) {
            Ok(stats) => Some(stats),
            Err(err) => {
                tracing::warn!(worker, "probe not measured: {err}");
                None
            }
        }
    }
}

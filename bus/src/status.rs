//! The learner's status, published as JSON under [`Keys::status`](crate::Keys::status) so any
//! zenoh tool prints it.

use crate::{DrivingFigures, LearningFigures};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The learner's status (docs/bus.md shows an example).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Status {
    /// Weights version (gradients applied since the run began, across restarts).
    pub version: u64,
    /// Model identifier, e.g. `mnih/discrete`.
    pub model: String,
    /// This learner process's incarnation id, 16 hex digits (as `Weights.incarnation`; a
    /// string so JSON tools that read numbers as doubles keep every bit).
    pub incarnation: String,
    /// When this learner process started (Unix time, ns; `Weights.incarnation_started_unix_ns`).
    pub started_unix_ns: u64,
    /// Gradients applied by this learner process.
    pub updates_applied: u64,
    /// Gradients received by this learner process (applied or dropped).
    pub gradients_received: u64,
    /// Environment steps behind the applied gradients, whole run.
    pub env_steps: u64,
    /// Rates over the last status interval.
    pub updates_per_s: f64,
    pub env_steps_per_s: f64,
    /// Bytes of gradient messages received per applied update, last interval.
    pub bytes_per_update: f64,
    /// Mean staleness (version - base_version) of the gradients applied, last interval.
    pub mean_staleness: f64,
    /// Names of the actors whose liveliness tokens are present.
    pub actors_alive: Vec<String>,
    /// Gradients applied by this learner process, by `<actor>/<worker>`.
    pub applied_by_worker: BTreeMap<String, u64>,
    /// Gradients dropped, by reason (`stale`, `malformed`, `non_finite`, `wrong_model`,
    /// `other_incarnation`, ...).
    pub dropped: BTreeMap<String, u64>,
    /// Driving figures over the most recent finished runs.
    pub recent: DrivingFigures,
    /// The same by stage, generated stages as one family (`generated`): the most recent runs
    /// of each.
    pub by_stage: BTreeMap<String, DrivingFigures>,
    /// Seconds of training, the run's sessions together (a resumed learner goes on from its
    /// checkpoint's): the clock of the time budget.
    pub uptime_s: f64,
    /// The learning diagnostics of the gradients applied in the last interval (losses, entropy,
    /// gradient norms, the critic's explained variance); none when none carried them.
    pub learning: Option<LearningFigures>,
    /// The learning rate in force (after annealing).
    pub learning_rate: f64,
    /// The largest staleness of the gradients applied in the last interval.
    pub max_staleness: u64,
    /// The last interval by `<actor>/<worker>`, where workers differ (a slow host's staleness,
    /// one worker's entropy).
    pub learning_by_worker: BTreeMap<String, WorkerLearning>,
    /// The gradients messages of each `<actor>/<worker>` this learner process received
    /// (applied or dropped), by their sequence numbers: a stopping actor reads here that its
    /// last one arrived, and the gaps are messages lost on the way.
    pub sequences_by_worker: BTreeMap<String, WorkerSequence>,
    /// Gradients messages lost between the actors and this learner process: the gaps in the
    /// workers' sequences.
    pub gradients_missing: u64,
    /// How far the updates applied in the last interval moved the network: the L2 norm over
    /// every parameter of RMSProp's step (before any `max_update_norm` cap), mean and max.
    pub update_norm_mean: f64,
    pub update_norm_max: f64,
    /// The share of the last interval's updates whose step `max_update_norm` shortened.
    pub update_capped_share: f64,
    /// Workers (`<actor>/<worker>`) whose latest gradients were computed on another learner
    /// incarnation's weights and so dropped (`other_incarnation`), with that incarnation (16
    /// hex digits); a worker leaves the map with its next applied gradient. Empty in a healthy
    /// run except for a moment after a learner restart: an entry that stays means actors follow
    /// another learner (docs/reliability.md).
    pub following_other_incarnation: BTreeMap<String, String>,
    /// Other learner incarnations whose liveliness token is alive under this run name: two
    /// learners on one run is a mistake (each drops the other's actors' gradients); empty when
    /// this is the only one.
    pub other_learners_alive: Vec<String>,
}

/// The sequence numbers (`Gradients.sequence`) of one worker's messages as one learner process
/// received them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct WorkerSequence {
    /// The first number this learner got from the worker (above 1: the earlier ones went to an
    /// earlier learner, or were lost before this one subscribed), or from its restart.
    pub first: u64,
    /// The highest number received.
    pub last: u64,
    /// Numbers between `first` and `last` that never came.
    pub missing: u64,
}

/// One worker's share of the last status interval.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct WorkerLearning {
    pub updates: u64,
    pub mean_staleness: f64,
    /// Entropy of its policy relative to the maximum (see [`LearningFigures`]).
    pub entropy_rel: Option<f64>,
    pub grad_norm_mean: Option<f64>,
}

impl Status {
    /// The JSON payload.
    pub fn to_json(&self) -> Vec<u8> {
        serde_json::to_vec(self).unwrap_or_default()
    }

    /// Parses a status payload; `None` when it is not a status.
    pub fn from_json(bytes: &[u8]) -> Option<Status> {
        serde_json::from_slice(bytes).ok()
    }

    /// Total of all dropped gradients.
    pub fn dropped_total(&self) -> u64 {
        self.dropped.values().sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_round_trips_as_json() {
        let mut status = Status {
            version: 17,
            incarnation: "00000000000000ff".into(),
            actors_alive: vec!["a".into()],
            ..Default::default()
        };
        status.dropped.insert("stale".into(), 2);
        let back = Status::from_json(&status.to_json()).unwrap();
        assert_eq!(back, status);
        assert_eq!(back.dropped_total(), 2);
        assert!(Status::from_json(b"not json").is_none());
    }

    #[test]
    fn a_status_from_before_incarnations_still_parses() {
        let old = br#"{"version":3,"model":"m","dropped":{"stale":1}}"#;
        let status = Status::from_json(old).unwrap();
        assert_eq!(status.version, 3);
        assert_eq!(status.incarnation, "");
    }
}

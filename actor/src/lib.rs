//! The actor service: N workers, each with a local copy of the network and E games of its own,
//! that take the newest weights, drive rollouts (one forward pass for the E games per decision)
//! and publish A3C gradients.
//!
//! [`run`] starts the weights receiver (subscription, queries, and the guard that refuses
//! forged, broken or stale-learner weights), declares the actor's liveliness token, runs the
//! workers on OS threads and joins them on shutdown, then waits (bounded) until the learner
//! counts the last gradients sent. Each worker keeps at most `gradients_in_flight` messages
//! without the learner's receipt (`credit`). Modules depend one way: `service` -> `worker`,
//! `drain`, `receiver` -> `credit`, `guard`, `weights`, `counters`, `config`.

mod config;
mod counters;
mod credit;
mod drain;
mod guard;
mod receiver;
mod run_stats;
mod service;
mod weights;
mod worker;

pub use config::{
    default_actor_name, ActorConfig, GradDtype, Respawn, DEFAULT_ENVS_PER_WORKER,
    MAX_ENVS_PER_WORKER,
};
pub use counters::{ActorCounters, ActorReport};
pub use drain::Drained;
pub use guard::WeightsRefusal;
pub use run_stats::run_stats;
pub use service::run;
pub use weights::LatestWeights;

/// What stops an actor.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    #[error("actor config: {0}")]
    Config(String),
    #[error(transparent)]
    Bus(#[from] rally_bus::BusError),
    #[error("worker {worker}: {reason}")]
    Worker { worker: usize, reason: String },
    #[error("weights receiver: {0}")]
    Weights(String),
}

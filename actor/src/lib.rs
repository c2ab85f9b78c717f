//! The actor service: N workers, each with a local copy of the network and E games of its own,
//! that take the newest weights, drive rollouts (one forward pass for the E games per decision)
//! and publish A3C gradients.
//!
//! [`run`] starts the weights receiver (subscription, queries, and the guard that refuses
//! forged, broken or stale-learner weights), declares the actor's liveliness token, runs the
//! workers on OS threads and joins them on shutdown, then waits (bounded) until the learner
//! counts the last gradients sent. Each worker keeps at most `gradients_in_flight` messages
//! without the learner's receipt (`credit`); a session that carries nothing from a learner
//! that is alive ends the run with [`ActorError::LinkStuck`] (`link`).
//!
//! A worker's loop reads collect, compute, send: `pool` holds its games (connecting,
//! reconnecting the lost ones, a fresh session per run on a pool of stages), `collector`
//! drives them into rollouts (publishing each finished run, `run_stats`), the worker computes
//! one gradient over them (with the `probing` figures) and `sender` puts it on the bus within
//! the learner's credit; with `reduce_parts` above 1 the worker hands it to the host's
//! `reducer` instead, whose one sender puts a sum of that many messages, and with `local_steps`
//! above 1 to `local_steps`, which steps the host's own copy of the network with it and puts
//! what that many steps changed. Modules depend one way: `service` -> `worker`, `reducer`,
//! `local_steps`, `drain`, `receiver`; `worker` -> `collector` -> `pool`, `run_stats`;
//! `worker` -> `reducer`, `local_steps` -> `sender` -> `credit` (-> `link`); and all of them
//! -> `guard`, `weights`, `counters`, `config` (checked by `validate`).

mod collector;
mod config;
mod counters;
mod credit;
mod drain;
pub mod guard;
mod link;
mod local_steps;
mod pool;
mod probing;
mod receiver;
mod reducer;
mod run_stats;
mod sender;
mod service;
mod validate;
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
pub use validate::ActorConfigError;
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
    /// The learner's liveliness token was present all along, yet nothing came from it (no
    /// receipt, no weights) for the actor's `link_patience_s` after a gradient was sent: the
    /// bus session is stuck (`link`); a fresh one heals it.
    #[error(
        "the learner is alive on the bus but answered none of this actor's gradients for \
         {silent_s:.0} s: the bus session is stuck"
    )]
    LinkStuck { silent_s: f64 },
}

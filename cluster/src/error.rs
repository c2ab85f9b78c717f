//! What can stop an orchestration step; each error says what was wrong in one line.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum ClusterError {
    /// A configuration that is unreadable or wrong (the message names the key or file).
    #[error("{0}")]
    Config(String),
    /// A file or folder that cannot be read or written.
    #[error("{what} {path}: {error}")]
    Io {
        what: &'static str,
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("cannot load stage {name:?}: {message}")]
    Stage { name: String, message: String },
    #[error(transparent)]
    Bus(#[from] rally_bus::BusError),
    // Not `#[from]`: that would make the error its own cause, printed twice.
    #[error("the learner failed: {0}")]
    Learner(rally_learner::LearnerError),
    #[error("the actor failed: {0}")]
    Actor(rally_actor::ActorError),
    #[error("{context}: {message}")]
    Agent { context: String, message: String },
    /// A game server, a thread or a child process that did not start or did not end well.
    #[error("{0}")]
    Process(String),
}

impl From<rally_learner::LearnerError> for ClusterError {
    fn from(err: rally_learner::LearnerError) -> Self {
        ClusterError::Learner(err)
    }
}

impl From<rally_actor::ActorError> for ClusterError {
    fn from(err: rally_actor::ActorError) -> Self {
        ClusterError::Actor(err)
    }
}

impl From<rally_agent::AgentError> for ClusterError {
    fn from(err: rally_agent::AgentError) -> Self {
        ClusterError::Agent {
            context: "network".into(),
            message: err.to_string(),
        }
    }
}

impl From<rally_sim::SimError> for ClusterError {
    fn from(err: rally_sim::SimError) -> Self {
        ClusterError::Process(format!("the game: {err}"))
    }
}

impl ClusterError {
    /// For `map_err`: a file `what` failed on (`cannot write`, ...) at `path`; the studies use
    /// it too.
    pub fn io(
        what: &'static str,
        path: impl Into<PathBuf>,
    ) -> impl FnOnce(std::io::Error) -> ClusterError {
        let path = path.into();
        move |error| ClusterError::Io { what, path, error }
    }

    /// Stage `name` that cannot be loaded.
    pub fn stage(name: &str, err: impl std::fmt::Display) -> ClusterError {
        ClusterError::Stage {
            name: name.to_string(),
            message: err.to_string(),
        }
    }
}

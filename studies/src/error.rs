//! What can stop a study; each error says what was wrong in one line. Files, stages and the
//! network fail as the orchestration words them ([`ClusterError`]).

use rally_cluster::ClusterError;

#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    /// Options or a configuration that are wrong (the message names the flag or key).
    #[error("{0}")]
    Config(String),
    #[error("{context}: {message}")]
    Agent { context: String, message: String },
    /// A file, a stage, the network or a run's configuration.
    #[error(transparent)]
    Cluster(#[from] ClusterError),
    #[error(transparent)]
    Eval(#[from] rally_eval::EvalError),
    #[error(transparent)]
    Plot(#[from] rally_plot::PlotError),
    #[error(transparent)]
    Records(#[from] rally_records::RecordsError),
    /// A game, a thread or a child process that did not start or did not end well.
    #[error("{0}")]
    Process(String),
}

impl From<rally_agent::AgentError> for StudyError {
    fn from(err: rally_agent::AgentError) -> Self {
        StudyError::Cluster(err.into())
    }
}

impl From<rally_sim::SimError> for StudyError {
    fn from(err: rally_sim::SimError) -> Self {
        StudyError::Cluster(err.into())
    }
}

impl From<rally_runner::RunnerError> for StudyError {
    fn from(err: rally_runner::RunnerError) -> Self {
        StudyError::Process(format!("driving the run: {err}"))
    }
}

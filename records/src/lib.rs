//! The run folder's records, one home for each: `runs.csv` (finished training runs),
//! `metrics.csv` (the learner's curves), `stages.csv` (its curves per stage) and evaluation summaries, with the rules they share.
//!
//! Every file is read and written here with serde types ([`csv`] for the tables, JSON for
//! summaries), so a column has one name in one place. [`segments`] cuts a stage into the
//! paper's 5 m segments, [`end`] holds the crash rule, [`figures`] the driving figures (how
//! speeds, distances and hits over a set of runs are averaged), [`learning`] the learning
//! diagnostics (losses, entropy, gradient norms, the critic's explained variance).

pub mod end;
mod error;
pub mod eval;
pub mod evaluations;
pub mod figures;
mod fixed;
pub mod learning;
pub mod metrics;
pub mod segments;
pub mod stages;
mod table;
pub mod training;

pub use end::{is_crash, LastSeconds, RunEnd, StuckSituation};
pub use error::RecordsError;
pub use eval::{EvalFigures, EvalRun, EvalSummary};
pub use evaluations::{EvalCsv, EvalRow};
pub use figures::{DrivenRun, DrivingFigures};
pub use fixed::Precision;
pub use learning::{LearningFigures, LearningSums};
pub use metrics::{MetricsCsv, MetricsRow, Rolling};
pub use segments::{StageSegments, SEGMENT_M};
pub use stages::{stage_group, StageRow, StagesCsv};
pub use table::read_rows as read_csv;
pub use training::{RunsCsv, TrainingRun};

/// The file names in a run folder.
pub mod files {
    /// One row per finished training run (written by the learner).
    pub const RUNS: &str = "runs.csv";
    /// One row per learner status (written by the learner).
    pub const METRICS: &str = "metrics.csv";
    /// One row per stage (or family of generated stages) per learner status.
    pub const STAGES: &str = "stages.csv";
    /// One row per stage per evaluation during training (written by the evaluator).
    pub const EVAL: &str = "eval.csv";
    /// An evaluation's whole report (in `eval/<stage>-v<version>/`, beside its own `runs.csv`).
    pub const EVAL_SUMMARY: &str = "summary.json";
}

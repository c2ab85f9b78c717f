//! One module per subcommand; each has `Args` (clap) and `run`, and prints what the library
//! crates (mostly `rally_cluster` and `rally_studies`) do. Commands do not import each other; what they share is
//! in [`shared`] and [`printer`].

pub mod actor;
pub mod bench;
pub mod doctor;
pub mod drive;
pub mod eval;
pub mod evaluator;
pub mod experiment;
pub mod explain;
pub mod game;
pub mod learner;
pub mod monitor;
pub mod plot;
pub mod predict;
/// The evaluation console of eval and experiment (not a subcommand).
pub mod printer;
/// What several commands share (not a subcommand).
pub mod shared;
pub mod track;
pub mod train;
/// The flags' value parsers (not a subcommand).
pub mod values;

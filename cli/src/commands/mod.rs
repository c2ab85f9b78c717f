//! One module per subcommand; each has `Args` (clap) and `run`.

pub mod actor;
pub mod bench;
pub mod doctor;
pub mod drive;
pub mod eval;
pub mod experiment;
pub mod explain;
pub mod game;
pub mod learner;
pub mod monitor;
pub mod plot;
pub mod predict;
/// The configuration shared by train, learner and actor (not a subcommand).
pub mod run_config;
pub mod track;
pub mod train;

//! One module per subcommand; each has `Args` (clap) and `run`.

pub mod actor;
pub mod doctor;
pub mod drive;
pub mod game;
pub mod learner;
pub mod monitor;
/// The configuration shared by train, learner and actor (not a subcommand).
pub mod run_config;
pub mod track;
pub mod train;

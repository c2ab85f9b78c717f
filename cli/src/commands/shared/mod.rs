//! What several commands share at the command line: the run configuration's flags, as
//! overrides of the config file: the bus ones (`bus`), the network's and the driving ones
//! (`training`), and all of them with the config file ([`CommonArgs`]).

mod bus;
mod training;

use anyhow::Result;
use clap::Args;
use rally_cluster::{Overrides, RunConfig};
use std::path::PathBuf;

pub use bus::BusArgs;
pub use training::{ModelArgs, TrainingArgs};
// The values' parsers and spellings live in `values`; the commands take them from here too.
pub use super::values::{positive_minutes, RespawnArg};

/// The config file, the bus flags and the training flags: what `rally train`, `learner` and
/// `actor` take; each flag given overrides the config file.
#[derive(Args, Debug, Clone, Default)]
pub struct CommonArgs {
    /// TOML config file (see docs/training.md); flags override its values.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub bus: BusArgs,
    #[command(flatten)]
    pub training: TrainingArgs,
}

impl CommonArgs {
    /// The flags given, as the config keys they set.
    pub fn overrides(&self) -> Overrides {
        let mut o = self.bus.overrides();
        self.training.add_to(&mut o);
        o
    }

    /// The `rally train` defaults, the config file, then these flags.
    pub fn resolve(&self) -> Result<RunConfig> {
        Ok(RunConfig::resolve(
            self.config.as_deref(),
            &self.overrides(),
        )?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::commands::values::serde_name;
    use rally_actor::GradDtype;

    #[test]
    fn flags_become_overrides_of_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("config.toml");
        std::fs::write(&path, "[learner]\nmax_staleness = 7\n").unwrap();
        let args = CommonArgs {
            config: Some(path),
            bus: BusArgs::default(),
            training: TrainingArgs {
                model: ModelArgs {
                    image_size: Some(48),
                    ..Default::default()
                },
                grad_dtype: Some(GradDtype::F32),
                respawn: Some(RespawnArg::Start),
                seed: Some(9),
                ..Default::default()
            },
        };
        let c = args.resolve().unwrap();
        assert_eq!((c.learner.max_staleness, c.model.image_height), (7, 48));
        assert_eq!(
            (c.actor.grad_dtype, c.actor.respawn),
            (GradDtype::F32, rally_actor::Respawn::Start)
        );
        assert_eq!((c.actor.seed, c.learner.seed), (9, 9));
        assert!(serde_name::<GradDtype>("f16").unwrap_err().contains("bf16"));
    }
}

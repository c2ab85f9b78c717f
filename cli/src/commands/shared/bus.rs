//! The bus flags, as overrides of the config file's `run` and `[bus]` keys.

use clap::Args;
use rally_cluster::Overrides;
use std::path::PathBuf;

/// The bus flags: what every command on the bus takes (`rally monitor` takes only these,
/// and --config); each one given overrides the config file.
#[derive(Args, Debug, Clone, Default)]
pub struct BusArgs {
    /// Run name: bus keys live under rally/<run>/. In `rally train` the same as --name (the
    /// run folder's name), which it may stand for.
    #[arg(long)]
    pub run: Option<String>,
    /// zenoh endpoint to listen on (repeatable), e.g. tcp/0.0.0.0:7447.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// zenoh endpoint of a peer to connect to (repeatable), e.g. tcp/10.0.0.5:7447. `rally
    /// train` ends with an error when one does not accept a connection within 10 s.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Turn zenoh multicast scouting on (finds peers on the LAN).
    #[arg(long)]
    pub scouting: bool,
    /// zenoh config file (json5), used as the base of the session's configuration.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
}

impl BusArgs {
    /// The flags given, as the config keys they set.
    pub fn overrides(&self) -> Overrides {
        let mut o = Overrides::default();
        self.add_to(&mut o);
        o
    }

    fn add_to(&self, o: &mut Overrides) {
        o.set("run", self.run.as_ref())
            .set("bus.listen", Some(&self.listen).filter(|l| !l.is_empty()))
            .set("bus.connect", Some(&self.connect).filter(|c| !c.is_empty()))
            .set("bus.scouting", self.scouting.then_some(true))
            .set("bus.zenoh_config", self.zenoh_config.as_ref());
    }
}

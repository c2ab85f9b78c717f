//! The one configuration of a training run, shared by `rally train`, `rally learner` and
//! `rally actor`: a TOML file (the run folder's `config.toml`) with command-line overrides.

use anyhow::{bail, Context, Result};
use clap::Args;
use rally_actor::{ActorConfig, GradDtype, Respawn};
use rally_agent::{A3cConfig, EncoderKind, HeadKind, ModelConfig, RewardKind, RmsPropConfig};
use rally_bus::{BusConfig, Keys};
use rally_learner::LearnerConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tokio_util::sync::CancellationToken;

/// Everything a run is made of. Each section has the defaults of its crate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    /// The run's name: the bus keys live under `rally/<run>/`.
    pub run: String,
    pub bus: BusConfig,
    pub model: ModelConfig,
    pub a3c: A3cConfig,
    pub optimizer: RmsPropConfig,
    pub learner: LearnerConfig,
    pub actor: ActorConfig,
    pub train: TrainLimits,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            run: "default".into(),
            bus: BusConfig::default(),
            // Mnih et al.'s encoder by default: on a 2-core machine it trains ~3.7x faster than
            // the paper's (522 vs 142 env steps/s), which decides what a short run can learn.
            // `--encoder paper` (or `[model] encoder = "paper"`) is the paper's network.
            model: ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete),
            // 20-step rollouts rather than A3C's usual 5: a quarter of the updates, so the one
            // learner thread of a 2-core machine keeps up (with 5, the mean staleness reached 20-25
            // versions and training collapsed and recovered by turns; docs/training.md).
            a3c: A3cConfig {
                t_max: 20,
                ..A3cConfig::default()
            },
            optimizer: RmsPropConfig::default(),
            learner: LearnerConfig::default(),
            actor: ActorConfig::default(),
            train: TrainLimits::default(),
        }
    }
}

/// When `rally train` stops by itself (neither set: at Ctrl-C).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainLimits {
    /// Environment steps of the whole run (also the learning-rate annealing horizon).
    pub steps: Option<u64>,
    /// Wall-clock minutes of this invocation.
    pub minutes: Option<f64>,
}

impl RunConfig {
    /// The file's configuration, or the defaults without a file.
    pub fn load(path: Option<&Path>) -> Result<RunConfig> {
        let Some(path) = path else {
            return Ok(RunConfig::default());
        };
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the config file {}", path.display()))?;
        toml::from_str(&text).with_context(|| format!("config file {}", path.display()))
    }

    /// Writes the configuration as TOML (the run folder's record of what was used).
    pub fn save(&self, path: &Path) -> Result<()> {
        let text = toml::to_string_pretty(self).context("cannot write the config as TOML")?;
        std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
    }

    pub fn keys(&self) -> Result<Keys> {
        Keys::new(&self.run).with_context(|| format!("run name {:?}", self.run))
    }

    /// Checks what the crates would only find out later.
    pub fn validate(&self) -> Result<()> {
        self.model
            .validate()
            .context("the network does not fit the image size")?;
        if self.actor.action_repeat == 0 {
            bail!("actor.action_repeat must be at least 1");
        }
        if self.a3c.t_max == 0 {
            bail!("a3c.t_max must be at least 1");
        }
        Ok(())
    }
}

/// Options every service takes; each one given overrides the config file.
#[derive(Args, Debug, Clone, Default)]
pub struct CommonArgs {
    /// TOML config file (see docs/training.md); flags override its values.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Run name: bus keys live under rally/<run>/.
    #[arg(long)]
    pub run: Option<String>,
    /// zenoh endpoint to listen on (repeatable), e.g. tcp/0.0.0.0:7447.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// zenoh endpoint of a peer to connect to (repeatable), e.g. tcp/10.0.0.5:7447.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Turn zenoh multicast scouting on (finds peers on the LAN).
    #[arg(long)]
    pub scouting: bool,
    /// zenoh config file (json5), used as the base of the session's configuration.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// State encoder: paper or mnih.
    #[arg(long)]
    pub encoder: Option<EncoderKind>,
    /// Policy head: discrete or continuous.
    #[arg(long)]
    pub head: Option<HeadKind>,
    /// Square camera image side in pixels (the network's input).
    #[arg(long, value_name = "PIXELS")]
    pub image_size: Option<u32>,
    /// Reward: mnih, ours, ours-margin, ours-sigmoid.
    #[arg(long, value_parser = parse_reward)]
    pub reward: Option<RewardKind>,
    /// Where runs restart: start or random-checkpoint.
    #[arg(long, value_parser = parse_respawn)]
    pub respawn: Option<Respawn>,
    /// Precision of the gradients on the bus: f32 or bf16.
    #[arg(long, value_parser = parse_grad_dtype)]
    pub grad_dtype: Option<GradDtype>,
    /// Stage (built-in name or file) the games are asked for.
    #[arg(long)]
    pub track: Option<String>,
    /// Game frames each action is held for (1: decide every frame).
    #[arg(long, value_name = "FRAMES")]
    pub action_repeat: Option<u32>,
    /// Seed of the initial network, the workers' policies and the games.
    #[arg(long)]
    pub seed: Option<u64>,
}

impl CommonArgs {
    /// The config file (or defaults) with these flags applied.
    pub fn resolve(&self) -> Result<RunConfig> {
        let mut config = RunConfig::load(self.config.as_deref())?;
        self.apply(&mut config);
        Ok(config)
    }

    pub fn apply(&self, config: &mut RunConfig) {
        if let Some(run) = &self.run {
            config.run.clone_from(run);
        }
        if !self.listen.is_empty() {
            config.bus.listen.clone_from(&self.listen);
        }
        if !self.connect.is_empty() {
            config.bus.connect.clone_from(&self.connect);
        }
        if self.scouting {
            config.bus.scouting = true;
        }
        if let Some(path) = &self.zenoh_config {
            config.bus.zenoh_config = Some(path.clone());
        }
        if let Some(encoder) = self.encoder {
            config.model.encoder = encoder;
        }
        if let Some(head) = self.head {
            config.model.head = head;
        }
        if let Some(side) = self.image_size {
            config.model.image_width = i64::from(side);
            config.model.image_height = i64::from(side);
        }
        if let Some(reward) = self.reward {
            config.actor.reward = reward;
        }
        if let Some(respawn) = self.respawn {
            config.actor.respawn = respawn;
        }
        if let Some(dtype) = self.grad_dtype {
            config.actor.grad_dtype = dtype;
        }
        if let Some(track) = &self.track {
            config.actor.stage.clone_from(track);
        }
        if let Some(frames) = self.action_repeat {
            config.actor.action_repeat = frames;
        }
        if let Some(seed) = self.seed {
            config.actor.seed = seed;
            config.learner.seed = seed;
        }
    }
}

fn parse_reward(name: &str) -> Result<RewardKind, String> {
    RewardKind::ALL
        .into_iter()
        .find(|kind| kind.name() == name)
        .ok_or_else(|| format!("unknown reward {name:?} (mnih, ours, ours-margin, ours-sigmoid)"))
}

fn parse_respawn(name: &str) -> Result<Respawn, String> {
    match name {
        "start" => Ok(Respawn::Start),
        "random-checkpoint" => Ok(Respawn::RandomCheckpoint),
        _ => Err(format!(
            "unknown respawn {name:?} (start, random-checkpoint)"
        )),
    }
}

fn parse_grad_dtype(name: &str) -> Result<GradDtype, String> {
    match name {
        "f32" => Ok(GradDtype::F32),
        "bf16" => Ok(GradDtype::Bf16),
        _ => Err(format!("unknown gradient dtype {name:?} (f32, bf16)")),
    }
}

/// A token cancelled by the first Ctrl-C or SIGTERM; a second one exits at once.
pub fn shutdown_on_signals() -> Result<CancellationToken> {
    let token = CancellationToken::new();
    let handler_token = token.clone();
    ctrlc::set_handler(move || {
        if handler_token.is_cancelled() {
            eprintln!("second interrupt: exiting without a clean shutdown");
            std::process::exit(130);
        }
        eprintln!("stopping (Ctrl-C again to exit at once)...");
        handler_token.cancel();
    })
    .context("cannot install the Ctrl-C/SIGTERM handler")?;
    Ok(token)
}

/// `YYYYMMDD-HHMMSS` in UTC, for default run names.
pub fn utc_timestamp() -> String {
    let seconds = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let (days, rest) = (seconds / 86_400, seconds % 86_400);
    let (year, month, day) = civil_from_days(days as i64);
    format!(
        "{year:04}{month:02}{day:02}-{:02}{:02}{:02}",
        rest / 3600,
        rest % 3600 / 60,
        rest % 60
    )
}

/// The proleptic Gregorian date of a day count since 1970-01-01 (H. Hinnant's algorithm).
fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let month = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let year = yoe + era * 400 + i64::from(month <= 2);
    (year, month, day)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_round_trips_through_toml_and_flags_override() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("config.toml");
        let mut config = RunConfig {
            run: "coast-a".into(),
            ..Default::default()
        };
        config.learner.max_staleness = 7;
        config.actor.workers = 3;
        config.save(&path).unwrap();
        assert_eq!(RunConfig::load(Some(&path)).unwrap(), config);

        let args = CommonArgs {
            config: Some(path),
            run: Some("coast-b".into()),
            image_size: Some(48),
            grad_dtype: Some(GradDtype::F32),
            ..Default::default()
        };
        let resolved = args.resolve().unwrap();
        assert_eq!(resolved.run, "coast-b");
        assert_eq!(resolved.learner.max_staleness, 7);
        assert_eq!(resolved.actor.workers, 3);
        assert_eq!(resolved.model.image_width, 48);
        assert_eq!(resolved.actor.grad_dtype, GradDtype::F32);
    }

    #[test]
    fn unknown_keys_in_the_file_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("config.toml");
        std::fs::write(&path, "[learner]\nmax_stalenes = 3\n").unwrap();
        let err = RunConfig::load(Some(&path)).unwrap_err();
        assert!(format!("{err:#}").contains("max_stalenes"), "{err:#}");
    }

    #[test]
    fn dates_are_gregorian() {
        assert_eq!(civil_from_days(0), (1970, 1, 1));
        assert_eq!(civil_from_days(11_016), (2000, 2, 29));
        assert_eq!(civil_from_days(20_800), (2026, 12, 13));
    }
}

//! The one configuration of a training run, shared by `rally train`, `rally learner` and
//! `rally actor`, built in layers: the `rally train` defaults ([`RunConfig::default`]), then a
//! TOML file (the run folder's `config.toml`), then [`Overrides`] (the command-line flags).
//!
//! Layers merge key by key, so a file section that names one key keeps the other keys of the
//! layer below: `[a3c] gamma = 0.9` keeps the other keys of `[a3c]`.

use crate::ClusterError;
use rally_actor::ActorConfig;
use rally_agent::{A3cConfig, EncoderKind, HeadKind, LrSchedule, ModelConfig, RmsPropConfig};
use rally_bus::{BusConfig, Keys};
use rally_evaluator::EvaluatorConfig;
use rally_learner::LearnerConfig;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Everything a run is made of.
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
    /// The evaluation during training on held-out and training stages (`rally evaluator`,
    /// embedded in `rally train`).
    pub evaluator: EvaluatorConfig,
}

impl Default for RunConfig {
    /// The `rally train` defaults: each section's crate defaults, the encoder excepted. Why each
    /// differs from the paper's plain A3C (configs/paper.toml): docs/training.md, "Why these
    /// defaults".
    fn default() -> Self {
        RunConfig {
            run: "default".into(),
            bus: BusConfig::default(),
            // Mnih et al.'s encoder, not the crate's (the paper's): ~3.7x the env steps/s on a CPU.
            model: ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete),
            a3c: A3cConfig::default(),
            optimizer: RmsPropConfig::default(),
            learner: LearnerConfig::default(),
            actor: ActorConfig::default(),
            train: TrainLimits::default(),
            evaluator: EvaluatorConfig::default(),
        }
    }
}

/// `rally train`'s budget when neither `train.minutes` nor `train.steps` is set (nor
/// `train.forever`): the budget every figure of the docs was made with.
pub const DEFAULT_BUDGET_MINUTES: f64 = 30.0;

/// When `rally train` stops by itself: at the first of `minutes` and `steps` that is spent,
/// [`DEFAULT_BUDGET_MINUTES`] when neither is set, or only at Ctrl-C with `forever`. The
/// budget is also the learning rate's horizon (`optimizer.lr_schedule`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainLimits {
    /// Environment steps of the whole run.
    pub steps: Option<u64>,
    /// Wall-clock minutes of training, over every session of the run (a resumed run goes on
    /// with what is left).
    pub minutes: Option<f64>,
    /// No budget: train until stopped, at the constant rate `optimizer.lr` (a schedule needs
    /// a horizon).
    pub forever: bool,
}

impl TrainLimits {
    /// A budget must be positive: 0 or a negative number of minutes would stop at once.
    pub fn validate(&self) -> Result<(), ClusterError> {
        if self.steps == Some(0) {
            return Err(ClusterError::Config(
                "the step budget (--steps, train.steps) must be at least 1".into(),
            ));
        }
        if let Some(minutes) = self.minutes.filter(|m| !(m.is_finite() && *m > 0.0)) {
            return Err(ClusterError::Config(format!(
                "the time budget (--minutes, train.minutes) must be a positive number of minutes, got {minutes}"
            )));
        }
        if self.forever && (self.steps.is_some() || self.minutes.is_some()) {
            return Err(ClusterError::Config(
                "train.forever (--forever) trains without a budget: drop train.minutes and train.steps, or forever".into(),
            ));
        }
        Ok(())
    }

    /// These limits with the default budget filled in where none is set (and not `forever`).
    pub fn with_default_budget(mut self) -> TrainLimits {
        if !self.forever && self.steps.is_none() && self.minutes.is_none() {
            self.minutes = Some(DEFAULT_BUDGET_MINUTES);
        }
        self
    }

    /// Whether the run has a budget at all.
    pub fn bounded(&self) -> bool {
        self.steps.is_some() || self.minutes.is_some()
    }

    /// The budget and the learning rate it drives, in words (printed when training starts):
    /// e.g. `budget 30 min; learning rate 7.0e-4, 1.4e-4 at 7.5 min, 0 at 30 min`.
    pub fn describe(&self, lr: f64, schedule: &LrSchedule) -> String {
        let (budget, at): (String, Box<dyn Fn(f64) -> String>) = match (self.minutes, self.steps) {
            (None, None) => {
                return format!(
                    "no budget (train until Ctrl-C); learning rate constant at {lr:.1e} (a schedule needs a budget)"
                )
            }
            (Some(minutes), steps) => (
                match steps {
                    Some(steps) => format!("budget {} min or {steps} env steps, whichever ends first", fmt_num(minutes)),
                    None => format!("budget {} min", fmt_num(minutes)),
                },
                Box::new(move |f| format!("{} min", fmt_num(f * minutes))),
            ),
            (None, Some(steps)) => (
                format!("budget {steps} env steps"),
                Box::new(move |f| format!("{} env steps", (f * steps as f64).round() as u64)),
            ),
        };
        let points: Vec<String> = schedule
            .points()
            .iter()
            .enumerate()
            .map(|(i, [fraction, factor])| {
                let rate = if *factor == 0.0 {
                    "0".to_string()
                } else {
                    format!("{:.1e}", lr * factor)
                };
                if i == 0 && *fraction == 0.0 {
                    rate
                } else {
                    format!("{rate} at {}", at(*fraction))
                }
            })
            .collect();
        format!("{budget}; learning rate {}", points.join(", "))
    }
}

/// A number of minutes without trailing zeros (`30`, `7.5`, `0.25`).
fn fmt_num(x: f64) -> String {
    let text = format!("{x:.2}");
    text.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// Values set by dotted key (`"model.encoder"`), laid over a configuration as one layer.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Overrides {
    values: Vec<(String, toml::Value)>,
}

impl Overrides {
    /// Sets `key` (dotted, e.g. `actor.seed`) to `value` when there is one.
    pub fn set<T: Serialize>(&mut self, key: &str, value: Option<T>) -> &mut Self {
        if let Some(value) = value {
            match toml::Value::try_from(value) {
                Ok(value) => self.values.push((key.to_string(), value)),
                // Only maps with non-string keys fail; no flag is one.
                Err(err) => tracing::warn!("override {key}: {err}"),
            }
        }
        self
    }

    /// Sets every key of `keys` to the same `value` (one flag feeding several keys).
    pub fn set_all<T: Serialize + Clone>(&mut self, keys: &[&str], value: Option<T>) -> &mut Self {
        for key in keys {
            self.set(key, value.clone());
        }
        self
    }

    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    fn apply(&self, table: &mut toml::Table) {
        for (key, value) in &self.values {
            let mut parts: Vec<&str> = key.split('.').collect();
            let last = parts.pop().unwrap_or_default();
            let mut at = &mut *table;
            for part in parts {
                let entry = at
                    .entry(part.to_string())
                    .or_insert_with(|| toml::Value::Table(toml::Table::new()));
                if !entry.is_table() {
                    *entry = toml::Value::Table(toml::Table::new());
                }
                at = entry.as_table_mut().expect("made a table above");
            }
            at.insert(last.to_string(), value.clone());
        }
    }
}

/// Lays `upper` over `lower`: tables merge key by key, anything else replaces.
fn merge(lower: &mut toml::Table, upper: toml::Table) {
    for (key, value) in upper {
        if let toml::Value::Table(above) = value {
            if let Some(toml::Value::Table(below)) = lower.get_mut(&key) {
                merge(below, above);
                continue;
            }
            lower.insert(key, toml::Value::Table(above));
        } else {
            lower.insert(key, value);
        }
    }
}

impl RunConfig {
    /// The defaults, then `file` (if any), then `overrides`.
    pub fn resolve(file: Option<&Path>, overrides: &Overrides) -> Result<RunConfig, ClusterError> {
        RunConfig::resolve_over(RunConfig::default(), file, overrides)
    }

    /// `base` (in place of the defaults), then `file` (if any), then `overrides`.
    pub fn resolve_over(
        base: RunConfig,
        file: Option<&Path>,
        overrides: &Overrides,
    ) -> Result<RunConfig, ClusterError> {
        let mut table = match toml::Value::try_from(base) {
            Ok(toml::Value::Table(table)) => table,
            other => {
                let err = other.err().map(|e| e.to_string()).unwrap_or_default();
                return Err(ClusterError::Config(format!(
                    "the default configuration: {err}"
                )));
            }
        };
        if let Some(path) = file {
            merge(&mut table, read_file(path)?);
        }
        overrides.apply(&mut table);
        toml::Value::Table(table)
            .try_into::<RunConfig>()
            .map_err(|err| ClusterError::Config(format!("configuration: {}", one_line(&err))))
    }

    /// The file's configuration over the defaults (no overrides).
    pub fn load(path: Option<&Path>) -> Result<RunConfig, ClusterError> {
        RunConfig::resolve(path, &Overrides::default())
    }

    /// Writes the configuration as TOML (the run folder's record of what was used).
    pub fn save(&self, path: &Path) -> Result<(), ClusterError> {
        // Not `to_string_pretty`: it writes `lr_schedule`'s [fraction, factor] pairs one
        // number a line, badly indented; inline they read as the docs write them.
        let text = toml::to_string(self).map_err(|err| {
            ClusterError::Config(format!("cannot write the config as TOML: {err}"))
        })?;
        std::fs::write(path, text).map_err(ClusterError::io("cannot write", path))
    }

    /// Fills in the default budget where none is set and makes the budget the learning rate's
    /// horizon and the learner's stop: over the env steps of `train.steps` and the training
    /// minutes of `train.minutes`, whichever ends first.
    pub fn apply_budget(&mut self) {
        self.train = self.train.clone().with_default_budget();
        self.optimizer.anneal_env_steps = self.train.steps.unwrap_or(0);
        self.learner.anneal_minutes = self.train.minutes.unwrap_or(0.0);
        self.learner.stop_at_budget = self.train.bounded();
    }

    /// The budget and the learning rate it drives, in words.
    pub fn budget_line(&self) -> String {
        self.train
            .describe(self.optimizer.lr, &self.optimizer.lr_schedule)
    }

    pub fn keys(&self) -> Result<Keys, ClusterError> {
        Keys::new(&self.run).map_err(|err| ClusterError::Config(format!("run name: {err}")))
    }

    /// Checks what the crates would only find out later.
    pub fn validate(&self) -> Result<(), ClusterError> {
        self.model.validate().map_err(|err| {
            ClusterError::Config(format!("the network does not fit the image size: {err}"))
        })?;
        // Each section's own rules, checked by its crate.
        self.actor.validate().map_err(config_error)?;
        self.a3c.validate().map_err(config_error)?;
        self.learner.validate().map_err(config_error)?;
        self.optimizer
            .lr_schedule
            .validate()
            .map_err(|err| ClusterError::Config(format!("optimizer.lr_schedule: {err}")))?;
        // The rules across sections.
        if self.learner.kl_target > 0.0 && self.actor.probe_every_s == 0.0 {
            return Err(ClusterError::Config(
                "learner.kl_target needs the workers' probes: actor.probe_every_s is 0".into(),
            ));
        }
        self.evaluator.validate().map_err(config_error)?;
        self.train.validate()
    }
}

/// A section's error as the run's configuration error (its message names the key).
fn config_error(err: impl std::fmt::Display) -> ClusterError {
    ClusterError::Config(err.to_string())
}

/// A config file as a table, checked against [`RunConfig`] first so that an unknown key or a
/// wrong type is reported with its line.
fn read_file(path: &Path) -> Result<toml::Table, ClusterError> {
    let text = std::fs::read_to_string(path)
        .map_err(ClusterError::io("cannot read the config file", path))?;
    let bad = |err: toml::de::Error| {
        let section = err
            .span()
            .map_or(String::new(), |at| section_at(&text, at.start));
        ClusterError::Config(format!(
            "config file {}{section}: {}",
            path.display(),
            one_line(&err)
        ))
    };
    toml::from_str::<RunConfig>(&text).map_err(bad)?;
    text.parse::<toml::Table>().map_err(bad)
}

/// `, section [a3c]` for the table the byte `at` of a config file is in (toml's messages give
/// only the line, and `gama` reads the same in every section); `, top level` above the first.
fn section_at(text: &str, at: usize) -> String {
    let before = text.get(..at).unwrap_or(text);
    match before
        .lines()
        .rev()
        .map(str::trim)
        .find(|line| line.starts_with('['))
    {
        Some(header) => format!(
            ", section {}",
            header.split('#').next().unwrap_or(header).trim()
        ),
        None => ", top level".to_string(),
    }
}

/// toml's multi-line messages (with a caret under the spot) on one line.
fn one_line(err: &impl std::fmt::Display) -> String {
    let text = err.to_string();
    let lines: Vec<&str> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.chars().all(|c| c == '|' || c == '^' || c == ' '))
        .collect();
    lines.join("; ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use rally_actor::GradDtype;

    #[test]
    fn config_round_trips_through_toml_and_overrides_win() {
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

        let mut overrides = Overrides::default();
        overrides
            .set("run", Some("coast-b"))
            .set_all(&["model.image_width", "model.image_height"], Some(48))
            .set("actor.grad_dtype", Some(GradDtype::F32))
            .set("actor.seed", None::<u64>);
        let resolved = RunConfig::resolve(Some(&path), &overrides).unwrap();
        assert_eq!(resolved.run, "coast-b");
        assert_eq!(resolved.learner.max_staleness, 7);
        assert_eq!(resolved.actor.workers, 3);
        assert_eq!(
            (resolved.model.image_width, resolved.model.image_height),
            (48, 48)
        );
        assert_eq!(resolved.actor.grad_dtype, GradDtype::F32);
        assert_eq!(resolved.actor.seed, config.actor.seed);
    }

    #[test]
    fn a_partial_section_keeps_the_train_defaults() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("config.toml");
        std::fs::write(&path, "[model]\nlstm_size = 128\n\n[a3c]\ngamma = 0.9\n").unwrap();
        let config = RunConfig::load(Some(&path)).unwrap();
        let defaults = RunConfig::default();
        assert_eq!(config.model.lstm_size, 128);
        assert_eq!(
            config.model.encoder,
            EncoderKind::Mnih,
            "not the crate's paper encoder"
        );
        assert_eq!(config.a3c.gamma, 0.9);
        assert_eq!(config.a3c.t_max, 20, "not the paper's 5");
        assert_eq!(config.a3c.value_loss_coef, 0.1, "not the paper's 0.5");
        assert_eq!(config.actor, defaults.actor);
    }

    #[test]
    fn unknown_keys_and_bad_budgets_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("config.toml");
        std::fs::write(&path, "[learner]\nmax_stalenes = 3\n").unwrap();
        let err = RunConfig::load(Some(&path)).unwrap_err().to_string();
        assert!(
            err.contains("max_stalenes") && err.contains("config.toml"),
            "{err}"
        );
        assert!(!err.contains('\n'), "{err}");

        for minutes in [0.0, -1.0, f64::NAN] {
            let mut config = RunConfig::default();
            config.train.minutes = Some(minutes);
            let err = config.validate().unwrap_err().to_string();
            assert!(err.contains("--minutes"), "{err}");
        }
        let mut config = RunConfig::default();
        config.train.steps = Some(0);
        assert!(config.validate().is_err());
        config.train.steps = Some(1);
        config.actor.workers = 0;
        assert!(config
            .validate()
            .unwrap_err()
            .to_string()
            .contains("--workers"));

        let mut config = RunConfig::default();
        config.a3c.reward_scale = 0.0;
        let err = config.validate().unwrap_err().to_string();
        assert!(err.contains("a3c.reward_scale"), "{err}");
        for (coef, beta) in [(0.0, 0.01), (f64::NAN, 0.01), (0.1, -0.01)] {
            let mut config = RunConfig::default();
            (config.a3c.value_loss_coef, config.a3c.entropy_beta) = (coef, beta);
            let err = config.validate().unwrap_err().to_string();
            let key = if beta < 0.0 {
                "a3c.entropy_beta"
            } else {
                "a3c.value_loss_coef"
            };
            assert!(err.contains(key), "{err}");
        }
        let mut config = RunConfig::default();
        config.a3c.huber_delta = f64::NAN;
        let err = config.validate().unwrap_err().to_string();
        assert!(err.contains("a3c.huber_delta"), "{err}");
        let mut config = RunConfig::default();
        config.optimizer.lr_schedule = toml::from_str::<RunConfig>(
            "[optimizer]\nlr_schedule = [[0.0, 1.0], [0.5, 0.3], [0.4, 0.2], [1.0, 0.0]]\n",
        )
        .unwrap()
        .optimizer
        .lr_schedule;
        let err = config.validate().unwrap_err().to_string();
        assert!(
            err.contains("optimizer.lr_schedule") && err.contains("rise strictly"),
            "{err}"
        );
        let mut config = RunConfig::default();
        config.learner.kl_target = -1.0;
        let err = config.validate().unwrap_err().to_string();
        assert!(err.contains("learner.kl_target"), "{err}");
        config.learner.kl_target = 0.05;
        config.actor.probe_every_s = 0.0;
        let err = config.validate().unwrap_err().to_string();
        assert!(err.contains("actor.probe_every_s is 0"), "{err}");
        config.learner.kl_target = 0.0;
        config.a3c.gae_lambda = 1.5;
        let err = config.validate().unwrap_err().to_string();
        assert!(err.contains("a3c.gae_lambda"), "{err}");
        config.a3c.gae_lambda = 1.0;
        config.a3c.max_grad_norm = -40.0;
        let err = config.validate().unwrap_err().to_string();
        assert!(err.contains("a3c.max_grad_norm"), "{err}");
        let mut config = RunConfig::default();
        config.actor.crash_penalty = -1.0;
        let err = config.validate().unwrap_err().to_string();
        assert!(err.contains("actor.crash_penalty"), "{err}");
    }

    #[test]
    fn rally_train_has_a_default_budget_that_is_the_schedules_horizon() {
        let mut config = RunConfig::default();
        config.apply_budget();
        assert_eq!(config.train.minutes, Some(DEFAULT_BUDGET_MINUTES));
        assert_eq!(config.learner.anneal_minutes, DEFAULT_BUDGET_MINUTES);
        assert!(config.learner.stop_at_budget);
        assert_eq!(
            config.budget_line(),
            "budget 30 min; learning rate 7.0e-4, 1.4e-4 at 7.5 min, 0 at 30 min"
        );

        // A step budget alone is not also cut short by the default minutes.
        let mut steps = RunConfig::default();
        steps.train.steps = Some(1000);
        steps.apply_budget();
        assert_eq!(steps.train.minutes, None);
        assert_eq!(steps.optimizer.anneal_env_steps, 1000);
        assert!(steps.budget_line().starts_with("budget 1000 env steps;"));

        let mut forever = RunConfig::default();
        forever.train.forever = true;
        forever.apply_budget();
        assert!(!forever.learner.stop_at_budget);
        assert_eq!(forever.learner.anneal_minutes, 0.0);
        assert!(forever.budget_line().contains("constant at 7.0e-4"));
        forever.train.minutes = Some(5.0);
        let err = forever.validate().unwrap_err().to_string();
        assert!(err.contains("train.forever"), "{err}");
    }

    #[test]
    fn the_evaluator_section_is_checked_by_key() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("config.toml");
        std::fs::write(&path, "[evaluator]\nevery_minute = 3\n").unwrap();
        let err = RunConfig::load(Some(&path)).unwrap_err().to_string();
        assert!(err.contains("every_minute"), "{err}");
        std::fs::write(&path, "[evaluator]\nruns = 0\n").unwrap();
        let err = RunConfig::load(Some(&path))
            .unwrap()
            .validate()
            .unwrap_err();
        assert!(err.to_string().contains("evaluator.runs"), "{err}");
    }

    #[test]
    fn the_impala_encoder_and_random_shifts_are_config_names() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("config.toml");
        let text = "[model]\nencoder = \"impala\"\n\n[actor]\naugment = \"random-shift\"\n";
        std::fs::write(&path, text).unwrap();
        let config = RunConfig::load(Some(&path)).unwrap();
        assert_eq!(config.model.encoder, EncoderKind::Impala);
        assert_eq!(config.actor.augment, rally_agent::Augment::RandomShift);
        assert_eq!(
            RunConfig::default().actor.augment,
            rally_agent::Augment::None
        );
        std::fs::write(&path, "[actor]\naugment = \"crop\"\n").unwrap();
        let err = RunConfig::load(Some(&path)).unwrap_err().to_string();
        assert!(
            err.contains("crop") && err.contains("random-shift"),
            "{err}"
        );
    }
}

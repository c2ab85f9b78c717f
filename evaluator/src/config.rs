//! The evaluator's settings (`[evaluator]` in a run's config) and the stages they name.

use crate::EvaluatorError;
use rally_sim::{Stage, TrackPart, TrackSpec};
use serde::{Deserialize, Serialize};

/// How often, where and how the evaluator drives the newest policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvaluatorConfig {
    /// `rally train` runs an evaluator beside its learner (`--no-eval` turns it off).
    pub enabled: bool,
    /// Minutes between the starts of two evaluations (the first comes after one interval; one
    /// more when the budget ends).
    pub every_minutes: f64,
    /// Stages the run never trains on: built-in names, stage files or `generated:SEED`.
    pub held_out: Vec<String>,
    /// Also evaluate on the run's training stages (a generated pool by its first
    /// [`POOL_SAMPLE`] stages, where the run names no stage besides it).
    pub training: bool,
    /// Runs per stage and evaluation.
    pub runs: usize,
    /// A run ends (not as a crash) after this many game frames (30 per second).
    pub max_frames: u32,
    /// Seeds each stage's random-checkpoint starts and the policy's sampling, so every
    /// evaluation of a run drives the same starts.
    pub seed: u64,
    /// Pick the likeliest action instead of sampling. Off: A3C's policy is stochastic, trained
    /// sampling, and its argmax can lock into one class (an untrained network's does).
    pub greedy: bool,
    /// The share of one CPU core the evaluator may take: after each run it rests until its
    /// busy time is at most this share of the time since it started the evaluation.
    pub cpu_share: f64,
    /// Decisions of the first held-out run recorded as an animated GIF per evaluation (0: none).
    pub video_decisions: usize,
}

/// How many stages of a generated training pool stand for it in an evaluation.
pub const POOL_SAMPLE: u64 = 3;

impl Default for EvaluatorConfig {
    fn default() -> Self {
        EvaluatorConfig {
            enabled: true,
            every_minutes: 5.0,
            held_out: Stage::HELD_OUT.map(String::from).to_vec(),
            training: true,
            runs: 10,
            max_frames: 3000,
            seed: 1,
            greedy: false,
            cpu_share: 0.5,
            video_decisions: 300,
        }
    }
}

/// Whether a stage is one the run never trains on, or one of its training stages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StageGroup {
    HeldOut,
    Training,
}

impl StageGroup {
    pub fn name(self) -> &'static str {
        match self {
            StageGroup::HeldOut => "held-out",
            StageGroup::Training => "training",
        }
    }
}

impl EvaluatorConfig {
    /// Checks the numbers (stages are checked by [`EvaluatorConfig::stages`]).
    pub fn validate(&self) -> Result<(), EvaluatorError> {
        let bad = |key: &str, meaning: &str, value: String| {
            Err(EvaluatorError::Config(format!(
                "evaluator.{key} must be {meaning}, got {value}"
            )))
        };
        if !(self.every_minutes.is_finite() && self.every_minutes > 0.0) {
            return bad(
                "every_minutes",
                "a positive number of minutes",
                self.every_minutes.to_string(),
            );
        }
        if self.runs == 0 {
            return bad("runs", "at least 1", "0".into());
        }
        if self.max_frames == 0 {
            return bad("max_frames", "at least 1 game frame", "0".into());
        }
        if !(self.cpu_share.is_finite() && self.cpu_share > 0.0 && self.cpu_share <= 1.0) {
            return bad(
                "cpu_share",
                "a share of one core above 0 and at most 1",
                self.cpu_share.to_string(),
            );
        }
        if self.held_out.is_empty() && !self.training {
            return Err(EvaluatorError::Config(
                "evaluator.held_out is empty and evaluator.training is false: nothing to evaluate"
                    .into(),
            ));
        }
        Ok(())
    }

    /// The stages of an evaluation, held-out ones first, for a run training on `track` (its
    /// `actor.stage` spec; empty for a foreign game's default stage, which is not evaluated).
    /// A held-out stage the run trains on is an error: its figures would not say what the
    /// policy does on a stage it never saw.
    pub fn stages(&self, track: &str) -> Result<Vec<(String, StageGroup)>, EvaluatorError> {
        self.validate()?;
        let parts = match track {
            "" => Vec::new(),
            spec => TrackSpec::parse(spec)
                .map_err(|err| EvaluatorError::Config(err.to_string()))?
                .parts()
                .to_vec(),
        };
        let trained_on = |stage: &str| {
            parts.iter().any(|part| match part {
                TrackPart::Stage(name) => name == stage,
                TrackPart::GeneratedPool(pool) => stage
                    .strip_prefix("generated:")
                    .and_then(|seed| seed.parse::<u64>().ok())
                    .is_some_and(|seed| pool.contains(&seed)),
            })
        };
        let mut stages = Vec::new();
        for stage in &self.held_out {
            if trained_on(stage) {
                return Err(EvaluatorError::Config(format!(
                    "evaluator.held_out names {stage:?}, which the run trains on (actor.stage {track:?})"
                )));
            }
            stages.push((stage.clone(), StageGroup::HeldOut));
        }
        if self.training {
            // A pool stands for itself by its first stages only where no named stage does:
            // each stage costs an evaluation's worth of runs.
            let named = parts.iter().any(|p| matches!(p, TrackPart::Stage(_)));
            for part in &parts {
                match part {
                    TrackPart::Stage(name) => stages.push((name.clone(), StageGroup::Training)),
                    TrackPart::GeneratedPool(pool) if !named => stages.extend(
                        pool.clone()
                            .take(POOL_SAMPLE as usize)
                            .map(|seed| (format!("generated:{seed}"), StageGroup::Training)),
                    ),
                    TrackPart::GeneratedPool(_) => {}
                }
            }
        }
        stages.dedup();
        if stages.is_empty() {
            return Err(EvaluatorError::Config(
                "the evaluator has no stage to drive: evaluator.held_out is empty and the run's \
                 training stages are a game server's"
                    .into(),
            ));
        }
        Ok(stages)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn held_out_first_then_the_training_stages_and_a_pool_by_its_first_stages() {
        let config = EvaluatorConfig::default();
        let stages = config.stages("training").unwrap();
        let names: Vec<&str> = stages.iter().map(|(s, _)| s.as_str()).collect();
        assert_eq!(names, ["desert", "forest", "coast", "mountain", "snow"]);
        assert_eq!(stages[1].1, StageGroup::HeldOut);
        assert_eq!(stages[2].1, StageGroup::Training);

        let pool = config.stages("generated:10..100").unwrap();
        let names: Vec<&str> = pool.iter().map(|(s, _)| s.as_str()).collect();
        assert_eq!(
            names,
            [
                "desert",
                "forest",
                "generated:10",
                "generated:11",
                "generated:12"
            ]
        );
    }

    #[test]
    fn a_held_out_stage_the_run_trains_on_is_refused_by_name() {
        let config = EvaluatorConfig::default();
        let err = config.stages("desert").unwrap_err().to_string();
        assert!(
            err.contains("\"desert\"") && err.contains("trains on"),
            "{err}"
        );
        let pooled = EvaluatorConfig {
            held_out: vec!["generated:5".into()],
            ..EvaluatorConfig::default()
        };
        let err = pooled.stages("generated:0..100").unwrap_err().to_string();
        assert!(err.contains("generated:5"), "{err}");
        assert!(pooled.stages("generated:10..100").is_ok());
    }

    #[test]
    fn bad_numbers_name_their_key() {
        for (config, key) in [
            (
                EvaluatorConfig {
                    every_minutes: 0.0,
                    ..Default::default()
                },
                "evaluator.every_minutes",
            ),
            (
                EvaluatorConfig {
                    runs: 0,
                    ..Default::default()
                },
                "evaluator.runs",
            ),
            (
                EvaluatorConfig {
                    cpu_share: 1.5,
                    ..Default::default()
                },
                "evaluator.cpu_share",
            ),
            (
                EvaluatorConfig {
                    held_out: vec![],
                    training: false,
                    ..Default::default()
                },
                "nothing to evaluate",
            ),
        ] {
            let err = config.validate().unwrap_err().to_string();
            assert!(err.contains(key), "{err}");
        }
        let foreign = EvaluatorConfig {
            held_out: vec![],
            ..Default::default()
        };
        assert!(foreign.stages("").is_err(), "a foreign game's stages only");
    }
}

//! Which stages a training run drives (`rally train --track`): one stage, a list, the paper's
//! three training stages, or pools of generated stages; and which stage each game gets.
//!
//! | spec | means |
//! | --- | --- |
//! | `coast` | one built-in stage (or a stage file path) |
//! | `coast,mountain,snow` | several: game g of an actor drives part g mod 3 for the whole run |
//! | `training` | the paper's three training stages, [`Stage::TRAINING`] |
//! | `generated:A..B` | a pool: every run of the game draws `generated:S`, S in A..B (B excluded) |
//! | `generated` | the pool `generated:0..100` |
//!
//! A single generated stage is `generated:SEED`, as everywhere else (a Hello, `rally eval`,
//! `rally track show`); the pool needs the range so that the two never read alike.

use super::Stage;
use rand::Rng;

/// The pool `--track generated` names.
pub const DEFAULT_GENERATED_POOL: std::ops::Range<u64> = 0..100;

/// The largest pool a spec may name (far more than a run drives; a typo guard).
pub const MAX_POOL: u64 = 1_000_000;

/// One part of a track spec: games on it drive one stage, or a fresh draw from a pool per run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TrackPart {
    /// A stage name or file, driven for the whole run.
    Stage(String),
    /// Generated stages `generated:S` for S in the range, one drawn per run.
    GeneratedPool(std::ops::Range<u64>),
}

/// A parsed `--track`: its parts in order (never empty).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TrackSpec {
    parts: Vec<TrackPart>,
}

/// A track spec that does not parse: the spec and what is wrong with it.
#[derive(Debug, thiserror::Error)]
#[error("track {spec:?}: {problem}")]
pub struct TrackSpecError {
    pub spec: String,
    pub problem: String,
}

impl TrackPart {
    /// The stage a game on this part drives next: the stage itself, or a draw from the pool.
    pub fn next_stage(&self, rng: &mut impl Rng) -> String {
        match self {
            TrackPart::Stage(name) => name.clone(),
            TrackPart::GeneratedPool(pool) => {
                format!("generated:{}", rng.random_range(pool.clone()))
            }
        }
    }

    /// Whether every run draws its stage afresh.
    pub fn is_pool(&self) -> bool {
        matches!(self, TrackPart::GeneratedPool(_))
    }

    /// A stage of the part that stands for it (the first of a pool), to check it loads.
    pub fn example_stage(&self) -> String {
        match self {
            TrackPart::Stage(name) => name.clone(),
            TrackPart::GeneratedPool(pool) => format!("generated:{}", pool.start),
        }
    }
}

impl TrackSpec {
    /// Parses a spec (see the module's table).
    pub fn parse(spec: &str) -> Result<TrackSpec, TrackSpecError> {
        let invalid = |problem: String| TrackSpecError {
            spec: spec.to_string(),
            problem,
        };
        let mut parts = Vec::new();
        for item in spec.split(',').map(str::trim) {
            match item {
                "" => {
                    return Err(invalid(
                        "an empty stage name (two commas, or one at an end)".into(),
                    ))
                }
                "training" => parts.extend(Stage::TRAINING.map(|s| TrackPart::Stage(s.into()))),
                "generated" => parts.push(TrackPart::GeneratedPool(DEFAULT_GENERATED_POOL)),
                _ => match item
                    .strip_prefix("generated:")
                    .and_then(|r| r.split_once(".."))
                {
                    Some((first, end)) => parts.push(TrackPart::GeneratedPool(
                        parse_pool(first, end)
                            .map_err(|problem| invalid(format!("{item}: {problem}")))?,
                    )),
                    None => parts.push(TrackPart::Stage(item.to_string())),
                },
            }
        }
        Ok(TrackSpec { parts })
    }

    pub fn parts(&self) -> &[TrackPart] {
        &self.parts
    }

    /// The part game `game` of an actor drives (its games numbered across its workers).
    pub fn part_of_game(&self, game: usize) -> &TrackPart {
        &self.parts[game % self.parts.len()]
    }

    /// A short name for run folders: `coast`, `training`, `generated`, `coast-snow`,
    /// `training-generated` (the paper's three stages first, then others).
    pub fn short_name(&self) -> String {
        let training: Vec<TrackPart> = Stage::TRAINING
            .iter()
            .map(|s| TrackPart::Stage(s.to_string()))
            .collect();
        let (mut names, rest) = match self.parts.strip_prefix(training.as_slice()) {
            Some(rest) => (vec!["training".to_string()], rest),
            None => (Vec::new(), self.parts.as_slice()),
        };
        let others: Vec<String> = rest
            .iter()
            .map(|part| match part {
                TrackPart::Stage(name) => std::path::Path::new(name)
                    .file_stem()
                    .and_then(|s| s.to_str())
                    .unwrap_or("stage")
                    .replace(':', "-"),
                TrackPart::GeneratedPool(_) => "generated".into(),
            })
            .collect();
        names.extend(others);
        names.join("-")
    }
}

fn parse_pool(first: &str, end: &str) -> Result<std::ops::Range<u64>, String> {
    let number = |text: &str| {
        text.parse::<u64>()
            .map_err(|_| format!("{text:?} is not a whole number (a pool is generated:FIRST..END)"))
    };
    let (first, end) = (number(first)?, number(end)?);
    if end <= first {
        return Err(format!(
            "the pool {first}..{end} is empty (END is excluded)"
        ));
    }
    if end - first > MAX_POOL {
        return Err(format!(
            "a pool of {} stages is more than {MAX_POOL}",
            end - first
        ));
    }
    Ok(first..end)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn specs_parse_into_their_parts() {
        let parse = |s: &str| TrackSpec::parse(s).unwrap().parts().to_vec();
        assert_eq!(parse("coast"), vec![TrackPart::Stage("coast".into())]);
        assert_eq!(parse("training").len(), 3);
        assert_eq!(parse("generated"), vec![TrackPart::GeneratedPool(0..100)]);
        assert_eq!(
            parse("snow, generated:5..7"),
            vec![
                TrackPart::Stage("snow".into()),
                TrackPart::GeneratedPool(5..7)
            ]
        );
        // One generated stage is a stage, not a pool.
        assert_eq!(
            parse("generated:42"),
            vec![TrackPart::Stage("generated:42".into())]
        );
    }

    #[test]
    fn bad_specs_say_what_is_wrong() {
        for (spec, says) in [
            ("coast,,snow", "empty stage name"),
            ("generated:9..3", "is empty"),
            ("generated:a..3", "\"a\" is not a whole number"),
            ("generated:0..2000000", "more than"),
        ] {
            let err = TrackSpec::parse(spec).unwrap_err().to_string();
            assert!(err.contains(says) && err.contains(spec), "{spec}: {err}");
        }
    }

    #[test]
    fn games_spread_over_the_parts_and_pools_draw_in_range() {
        let spec = TrackSpec::parse("training").unwrap();
        let of = |g| spec.part_of_game(g).example_stage();
        assert_eq!(
            (of(0), of(1), of(2), of(3)),
            (
                "coast".into(),
                "mountain".into(),
                "snow".into(),
                "coast".into()
            )
        );
        assert_eq!(spec.short_name(), "training");
        let pool = TrackSpec::parse("generated:10..13").unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let drawn: std::collections::BTreeSet<String> = (0..100)
            .map(|_| pool.part_of_game(7).next_stage(&mut rng))
            .collect();
        let expected: std::collections::BTreeSet<String> =
            (10..13).map(|s| format!("generated:{s}")).collect();
        assert_eq!(drawn, expected);
        assert_eq!(pool.short_name(), "generated");
        let mix = TrackSpec::parse("training,generated").unwrap();
        assert_eq!(mix.short_name(), "training-generated");
        assert_eq!(mix.parts().len(), 4);
    }
}

//! Parsers of the flags' values that clap's own would get wrong for a person: a count of
//! `-1` read as an unknown flag, a `0` that fails later with a config key's name; and the
//! spellings several commands share (where runs start, serde names).

use clap::ValueEnum;
use rally_actor::Respawn;
use serde::de::{value::StrDeserializer, DeserializeOwned, IntoDeserializer};

/// A count that must be at least 1 (runs, frames, workers): `-1` and `0` are named as such
/// rather than read as a flag or accepted to fail later. Flags using it set
/// `allow_negative_numbers`, so that clap hands `-1` here.
pub fn at_least_one(text: &str) -> Result<usize, String> {
    whole(text, 1)
}

/// [`at_least_one`] for `u32` values (frames, pixels).
pub fn at_least_one_u32(text: &str) -> Result<u32, String> {
    whole(text, 1)
}

/// A count that may be 0 (0 meaning "no cap"), but not negative.
pub fn zero_or_more_u32(text: &str) -> Result<u32, String> {
    whole(text, 0)
}

/// A whole number of at least `min` that fits `T`.
fn whole<T: TryFrom<i128>>(text: &str, min: i128) -> Result<T, String> {
    match text.trim().parse::<i128>() {
        Ok(n) if n >= min => T::try_from(n).map_err(|_| format!("{text} is too large")),
        Ok(_) if min == 0 => Err(format!("must be 0 or more, got {text}")),
        Ok(_) => Err(format!("must be at least {min}, got {text}")),
        Err(_) => Err(format!("{text:?} is not a whole number")),
    }
}

/// A budget in minutes: a positive number (0 or less would stop at once).
pub fn positive_minutes(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(minutes) if minutes.is_finite() && minutes > 0.0 => Ok(minutes),
        _ => Err(format!("{text:?} is not a positive number of minutes")),
    }
}

/// Where runs start: one spelling for train, eval and drive (`random` is still accepted).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum RespawnArg {
    /// Every run from the start line.
    Start,
    /// Every run from a random checkpoint (seeded).
    #[value(alias = "random")]
    RandomCheckpoint,
}

impl RespawnArg {
    /// The actors' setting.
    pub fn strategy(self) -> Respawn {
        match self {
            RespawnArg::Start => Respawn::Start,
            RespawnArg::RandomCheckpoint => Respawn::RandomCheckpoint,
        }
    }

    /// Where an evaluation's runs start.
    pub fn eval_start(self) -> rally_eval::EvalStart {
        match self {
            RespawnArg::Start => rally_eval::EvalStart::Start,
            RespawnArg::RandomCheckpoint => rally_eval::EvalStart::Random,
        }
    }
}

/// A value by its serde name (as config files spell it), for enums without a parser.
pub fn serde_name<T: DeserializeOwned>(name: &str) -> Result<T, String> {
    let name: StrDeserializer<'_, serde::de::value::Error> = name.into_deserializer();
    T::deserialize(name).map_err(|err| err.to_string())
}

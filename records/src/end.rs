//! How a run ended, and the crash rule: a run is a crash when the car ended it (stuck, wrong
//! way, off the road), not when it reached the finish or a clock stopped it.

use strum::{Display, EnumString, IntoStaticStr, VariantArray};

/// The `end_reason` names of the records (as the game and the actors write them).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Display, EnumString, IntoStaticStr, VariantArray,
)]
#[strum(serialize_all = "snake_case")]
pub enum RunEnd {
    Finished,
    Stuck,
    WrongWay,
    OffRoad,
    /// The game's own time limit (20 minutes of game time).
    TimeLimit,
    /// A frame cap asked for (`--max-frames` of eval, explain and drive; rally_gym's
    /// `max_frames`): the same name wherever a cap stops a run.
    StepLimit,
    /// A game's own terminal state (`END_REASON_GAME_OVER`, a foreign game's `terminated`):
    /// terminal (no bootstrap), but no crash (no crash penalty, not counted as one).
    GameOver,
}

impl RunEnd {
    /// Whether the car ended the run: the crashes counted per 5 m segment and in the figures.
    pub fn is_crash(self) -> bool {
        matches!(self, RunEnd::Stuck | RunEnd::WrongWay | RunEnd::OffRoad)
    }

    /// Whether a clock cut the run short (the state itself was not terminal): the A3C returns
    /// bootstrap from the value of the last state there, as if the run went on, instead of 0.
    pub fn is_truncation(self) -> bool {
        matches!(self, RunEnd::TimeLimit | RunEnd::StepLimit)
    }
}

/// The crash rule on a record's `end_reason` (an unknown name is not a crash).
pub fn is_crash(end_reason: &str) -> bool {
    end_reason.parse::<RunEnd>().is_ok_and(RunEnd::is_crash)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_only_the_car_crashes() {
        for &end in RunEnd::VARIANTS {
            assert_eq!(end.to_string().parse::<RunEnd>().unwrap(), end);
        }
        let crashes: Vec<&str> = RunEnd::VARIANTS
            .iter()
            .filter(|e| e.is_crash())
            .map(|&e| e.into())
            .collect();
        assert_eq!(crashes, ["stuck", "wrong_way", "off_road"]);
        assert!(is_crash("off_road") && !is_crash("time_limit") && !is_crash("step_limit"));
        assert!(!is_crash("none") && !is_crash(""));
        assert!(!is_crash("game_over"));
        let over: RunEnd = "game_over".parse().unwrap();
        assert!(
            !over.is_crash() && !over.is_truncation(),
            "terminal, not a crash"
        );
    }
}

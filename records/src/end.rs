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

/// The car's last seconds before its run ended, as the runner sums them: the stuck rule's 5 s
/// (the game ends a run after 5 s without 1 m of progress), and for hits 1 s more, so that the
/// knock that stopped the car counts.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LastSeconds {
    /// Hits that began in the last 6 s.
    pub hits: u32,
    /// Share of the last 5 s's frames on the road.
    pub on_road_share: f64,
    /// Mean |angle between the car's heading and the road's| over the last 5 s, degrees.
    pub heading_error_deg: f64,
    pub max_speed_kmh: f64,
    /// Shares of the decisions of the last 5 s that pressed the gas, the brake, the hand
    /// brake; `None` for a driver that makes no decisions (the expert).
    pub gas_share: Option<f64>,
    pub brake_share: Option<f64>,
    pub hand_brake_share: Option<f64>,
    /// The critic's mean value over those decisions (`None` without a critic).
    pub mean_value: Option<f64>,
    /// Mean reward per frame over the last 5 s (0 where the runner computes none).
    pub reward_per_frame: f64,
}

/// Heading error beyond which a car counts as turned across the road, degrees.
pub const ACROSS_THE_ROAD_DEG: f64 = 60.0;

impl LastSeconds {
    /// What a car that ended its run stuck was doing, the first rule that holds in this order.
    pub fn stuck_situation(&self) -> StuckSituation {
        if self.hits > 0 {
            StuckSituation::AfterAHit
        } else if self.on_road_share < 0.5 {
            StuckSituation::OffTheRoad
        } else if self.heading_error_deg > ACROSS_THE_ROAD_DEG {
            StuckSituation::AcrossTheRoad
        } else {
            StuckSituation::StoppedOnTheRoad
        }
    }
}

/// Why a car ended its run stuck, from its [`LastSeconds`] (`stuck_situation` in runs.csv).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Display, EnumString, IntoStaticStr, VariantArray,
)]
#[strum(serialize_all = "snake_case")]
pub enum StuckSituation {
    /// It hit a barrier or a side object in its last 6 s and did not get going again (the car
    /// has no reverse gear).
    AfterAHit,
    /// Off the road for most of its last 5 s, no hit.
    OffTheRoad,
    /// On the road but turned across it, no hit.
    AcrossTheRoad,
    /// On the road, facing along it, no hit: it stopped or crept there.
    StoppedOnTheRoad,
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

    #[test]
    fn a_stuck_car_is_classed_by_the_first_rule_that_holds() {
        let on_road = LastSeconds {
            on_road_share: 1.0,
            heading_error_deg: 5.0,
            ..LastSeconds::default()
        };
        assert_eq!(on_road.stuck_situation(), StuckSituation::StoppedOnTheRoad);
        let across = LastSeconds {
            heading_error_deg: 90.0,
            ..on_road
        };
        assert_eq!(across.stuck_situation(), StuckSituation::AcrossTheRoad);
        let off = LastSeconds {
            on_road_share: 0.2,
            ..across
        };
        assert_eq!(off.stuck_situation(), StuckSituation::OffTheRoad);
        let hit = LastSeconds { hits: 1, ..off };
        assert_eq!(hit.stuck_situation(), StuckSituation::AfterAHit);
        for &s in StuckSituation::VARIANTS {
            assert_eq!(s.to_string().parse::<StuckSituation>().unwrap(), s);
        }
    }
}

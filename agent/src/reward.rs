//! The paper's four rewards (Jaritz et al. 2018, section III-C and IV-C), chosen by name.
//!
//! Units and scaling, all here:
//!
//! - `v` is the car's speed in m/s divided by [`SPEED_SCALE_MPS`] (100 km/h), so that driving
//!   straight down the middle of the road at 100 km/h earns 1 per frame (per env step, 1/30 s).
//!   The speed is taken as given (the game's speed along the car's heading; it may be negative
//!   when reversing).
//! - `a` is the angle between the car's heading and the road's direction, in radians.
//! - `d` is the distance from the middle of the road, in half road widths: `|offset| / (w / 2)`,
//!   so 0 on the centre line and 1 on either edge whatever the road's width. In these units the
//!   paper's `0.5 w` is 1: the margin reward starts penalising at the edge, the sigmoid reward is
//!   0.5 at the edge (0.018 at the centre, 0.98 one and a half half-widths out).
//!   Widths below [`MIN_ROAD_WIDTH_M`] are taken as that.
//!
//! With `gamma = 0.99` the returns are then at most about 100 x the per-frame reward, and the
//! per-frame reward of a good driver is O(1).
//!
//! | name | formula |
//! | --- | --- |
//! | `mnih` | `v cos a` |
//! | `ours` | `v (cos a - d)` |
//! | `ours-margin` | `v (cos a - max(d - 1, 0))` |
//! | `ours-sigmoid` | `v (cos a - 1 / (1 + exp(-4 (d - 1))))` |
//!
//! A non-finite input gives a reward of 0 (never a NaN into the returns).

use strum::VariantNames;

use crate::error::AgentError;

/// Speed that earns a reward of 1 per frame on the centre line: 100 km/h, in m/s.
pub const SPEED_SCALE_MPS: f32 = 100.0 / 3.6;
/// Narrowest road width used to normalise the lateral offset, m.
pub const MIN_ROAD_WIDTH_M: f32 = 1.0;
/// Steepness of the sigmoid reward's penalty, per half road width (the paper's 4).
pub const SIGMOID_STEEPNESS: f32 = 4.0;

/// Which of the paper's rewards to use, by the name used on the command line and in configs.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    Hash,
    serde::Serialize,
    serde::Deserialize,
    strum::Display,
    strum::EnumString,
    strum::IntoStaticStr,
    strum::VariantNames,
)]
#[serde(rename_all = "kebab-case")]
#[strum(
    serialize_all = "kebab-case",
    parse_err_ty = AgentError,
    parse_err_fn = RewardKind::unknown
)]
pub enum RewardKind {
    /// Mnih et al. 2016: `v cos a`.
    Mnih,
    /// The paper's: `v (cos a - d)`.
    #[default]
    Ours,
    /// Penalises the distance only off the road: `v (cos a - max(d - 1, 0))`.
    OursMargin,
    /// Smooth penalty: `v (cos a - sigmoid(4 (d - 1)))`.
    OursSigmoid,
}

impl RewardKind {
    pub const ALL: [RewardKind; 4] = [
        RewardKind::Mnih,
        RewardKind::Ours,
        RewardKind::OursMargin,
        RewardKind::OursSigmoid,
    ];

    /// The name used on the command line and in configs.
    pub fn name(self) -> &'static str {
        self.into()
    }

    fn unknown(name: &str) -> AgentError {
        AgentError::UnknownName {
            what: "reward",
            value: name.to_string(),
            expected: Self::VARIANTS,
        }
    }

    /// The reward of one frame; see the module documentation for the units.
    pub fn reward(
        self,
        speed_mps: f32,
        heading_error_rad: f32,
        lateral_offset_m: f32,
        road_width_m: f32,
    ) -> f32 {
        if !(speed_mps.is_finite() && heading_error_rad.is_finite() && lateral_offset_m.is_finite())
        {
            return 0.0;
        }
        let width = if road_width_m.is_finite() {
            road_width_m.max(MIN_ROAD_WIDTH_M)
        } else {
            MIN_ROAD_WIDTH_M
        };
        let v = speed_mps / SPEED_SCALE_MPS;
        let cos_a = heading_error_rad.cos();
        let d = lateral_offset_m.abs() / (0.5 * width);
        let penalty = match self {
            RewardKind::Mnih => 0.0,
            RewardKind::Ours => d,
            RewardKind::OursMargin => (d - 1.0).max(0.0),
            RewardKind::OursSigmoid => 1.0 / (1.0 + (-SIGMOID_STEEPNESS * (d - 1.0)).exp()),
        };
        v * (cos_a - penalty)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f32::consts::PI;

    const V100: f32 = SPEED_SCALE_MPS;

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() < 1e-5
    }

    #[test]
    fn names_round_trip() {
        for k in RewardKind::ALL {
            assert_eq!(k.to_string().parse::<RewardKind>().unwrap(), k);
        }
        let names: Vec<&str> = RewardKind::ALL.iter().map(|k| k.name()).collect();
        assert_eq!(names, ["mnih", "ours", "ours-margin", "ours-sigmoid"]);
        assert_eq!(RewardKind::VARIANTS, names);
        let err = "Ours".parse::<RewardKind>().unwrap_err();
        assert_eq!(
            err.to_string(),
            r#"unknown reward "Ours" (expected one of mnih, ours, ours-margin, ours-sigmoid)"#
        );
        let json = serde_json::to_string(&RewardKind::OursSigmoid).unwrap();
        assert_eq!(json, "\"ours-sigmoid\"");
    }

    #[test]
    fn centre_line_at_100_kmh_is_one_for_all_but_sigmoid() {
        for k in [RewardKind::Mnih, RewardKind::Ours, RewardKind::OursMargin] {
            assert!(close(k.reward(V100, 0.0, 0.0, 8.0), 1.0), "{k}");
        }
        let s = RewardKind::OursSigmoid.reward(V100, 0.0, 0.0, 8.0);
        assert!(close(s, 1.0 - 1.0 / (1.0 + 4f32.exp())));
    }

    #[test]
    fn formulas() {
        let (v, a, off, w) = (2.0 * V100, 0.3f32, -3.0f32, 8.0f32);
        let d = 3.0 / 4.0;
        assert!(close(RewardKind::Mnih.reward(v, a, off, w), 2.0 * a.cos()));
        assert!(close(
            RewardKind::Ours.reward(v, a, off, w),
            2.0 * (a.cos() - d)
        ));
        // Inside the road the margin reward is Mnih's; 2 m beyond the edge it is penalised by 0.5.
        assert!(close(
            RewardKind::OursMargin.reward(v, a, off, w),
            2.0 * a.cos()
        ));
        assert!(close(
            RewardKind::OursMargin.reward(v, a, 6.0, w),
            2.0 * (a.cos() - 0.5)
        ));
        let sig = 1.0 / (1.0 + (-4.0f32 * (d - 1.0)).exp());
        assert!(close(
            RewardKind::OursSigmoid.reward(v, a, off, w),
            2.0 * (a.cos() - sig)
        ));
        // On the edge the sigmoid is one half.
        assert!(close(
            RewardKind::OursSigmoid.reward(V100, 0.0, 4.0, 8.0),
            0.5
        ));
    }

    #[test]
    fn wrong_way_and_edge_cases() {
        assert!(close(RewardKind::Mnih.reward(V100, PI, 0.0, 8.0), -1.0));
        assert_eq!(RewardKind::Ours.reward(0.0, 0.0, 100.0, 8.0), 0.0);
        assert_eq!(RewardKind::Ours.reward(f32::NAN, 0.0, 0.0, 8.0), 0.0);
        // A zero width is taken as the minimum, not a division by zero.
        assert!(RewardKind::Ours.reward(V100, 0.0, 0.5, 0.0).is_finite());
        assert!(RewardKind::OursSigmoid
            .reward(V100, 0.0, 1e6, 8.0)
            .is_finite());
    }
}

//! Car controls and the paper's 32 discrete control classes (Jaritz et al. 2018, Table I),
//! shared by the game that interprets them and the agent whose policy picks among them.
//!
//! The game accepts either continuous [`Controls`] or a class index. This crate has no
//! dependencies, so the agent takes the table without taking the whole game (`rally-sim`
//! re-exports it as `rally_sim::controls`).

use std::fmt;

/// What the driver does during one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Controls {
    /// -1 (full right) to 1 (full left).
    pub steering: f32,
    /// 0 to 1.
    pub gas: f32,
    /// 0 or 1 in the paper's classes; values in between mean partial pressure.
    pub brake: f32,
    /// 0 or 1 in the paper's classes; locks the rear wheels.
    pub hand_brake: f32,
}

/// A control value out of its range, or not a number.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControlError {
    pub name: &'static str,
    pub value: f32,
    pub min: f32,
    pub max: f32,
}

// Written out rather than derived with thiserror: this crate stays free of dependencies.
impl fmt::Display for ControlError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "control {} = {} is out of range [{}, {}]",
            self.name, self.value, self.min, self.max
        )
    }
}

impl std::error::Error for ControlError {}

impl Controls {
    pub const fn new(steering: f32, gas: f32, brake: f32, hand_brake: f32) -> Self {
        Self {
            steering,
            gas,
            brake,
            hand_brake,
        }
    }

    /// Checks every value is finite and in range; the game refuses anything else.
    pub fn validate(self) -> Result<Self, ControlError> {
        let check = |name, value: f32, min, max| {
            if value.is_finite() && (min..=max).contains(&value) {
                Ok(())
            } else {
                Err(ControlError {
                    name,
                    value,
                    min,
                    max,
                })
            }
        };
        check("steering", self.steering, -1.0, 1.0)?;
        check("gas", self.gas, 0.0, 1.0)?;
        check("brake", self.brake, 0.0, 1.0)?;
        check("hand_brake", self.hand_brake, 0.0, 1.0)?;
        Ok(self)
    }
}

impl fmt::Display for Controls {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "steering {:+.2} gas {:.2} brake {:.0} hand brake {:.0}",
            self.steering, self.gas, self.brake, self.hand_brake
        )
    }
}

/// Number of discrete control classes.
pub const NUM_CLASSES: usize = 32;

/// The 32 classes in a fixed order: first the 27 of steering {-1, -0.75, ..., 1} x gas
/// {0, 0.5, 1} (steering-major), then hand brake with steering {-1, -0.5, 0.5, 1}, then brake.
pub const CONTROL_CLASSES: [Controls; NUM_CLASSES] = build_classes();

const fn build_classes() -> [Controls; NUM_CLASSES] {
    let mut classes = [Controls::new(0.0, 0.0, 0.0, 0.0); NUM_CLASSES];
    let steering = [-1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75, 1.0];
    let gas = [0.0, 0.5, 1.0];
    let mut i = 0;
    while i < 27 {
        classes[i] = Controls::new(steering[i / 3], gas[i % 3], 0.0, 0.0);
        i += 1;
    }
    let hand_brake_steering = [-1.0, -0.5, 0.5, 1.0];
    let mut j = 0;
    while j < 4 {
        classes[27 + j] = Controls::new(hand_brake_steering[j], 0.0, 0.0, 1.0);
        j += 1;
    }
    classes[31] = Controls::new(0.0, 0.0, 1.0, 0.0);
    classes
}

/// The controls of class `index`, or `None` past the table.
pub fn control_class(index: u32) -> Option<Controls> {
    CONTROL_CLASSES.get(index as usize).copied()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_matches_the_paper() {
        let rows: Vec<_> = CONTROL_CLASSES.iter().collect();
        let plain: Vec<_> = rows
            .iter()
            .filter(|c| c.brake == 0.0 && c.hand_brake == 0.0)
            .collect();
        assert_eq!(plain.len(), 27);
        for s in [-1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75, 1.0] {
            for g in [0.0, 0.5, 1.0] {
                assert_eq!(
                    plain
                        .iter()
                        .filter(|c| c.steering == s && c.gas == g)
                        .count(),
                    1
                );
            }
        }
        let hand: Vec<_> = rows.iter().filter(|c| c.hand_brake == 1.0).collect();
        assert_eq!(hand.len(), 4);
        assert!(hand.iter().all(|c| c.gas == 0.0 && c.brake == 0.0));
        let steer: Vec<f32> = hand.iter().map(|c| c.steering).collect();
        assert_eq!(steer, vec![-1.0, -0.5, 0.5, 1.0]);
        let brake: Vec<_> = rows.iter().filter(|c| c.brake == 1.0).collect();
        assert_eq!(brake.len(), 1);
        assert_eq!(*brake[0], &Controls::new(0.0, 0.0, 1.0, 0.0));
        // The paper stresses the prominence of acceleration: 18 classes with gas > 0.
        assert_eq!(rows.iter().filter(|c| c.gas > 0.0).count(), 18);
        assert!(rows.iter().all(|c| c.validate().is_ok()));
        assert_eq!(control_class(32), None);
    }

    #[test]
    fn out_of_range_and_nan_are_refused() {
        assert!(Controls::new(1.5, 0.0, 0.0, 0.0).validate().is_err());
        assert!(Controls::new(0.0, -0.1, 0.0, 0.0).validate().is_err());
        assert!(Controls::new(0.0, 0.0, f32::NAN, 0.0).validate().is_err());
        let err = Controls::new(0.0, 0.0, 0.0, 2.0).validate().unwrap_err();
        assert_eq!(err.name, "hand_brake");
        assert_eq!(
            err.to_string(),
            "control hand_brake = 2 is out of range [0, 1]"
        );
    }
}

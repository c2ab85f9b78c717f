//! What the policy chooses: one of the paper's 32 control classes (Table I), or continuous
//! controls from the optional continuous head.
//!
//! The table itself lives in the dependency-free `rally-controls` crate, shared with the game that
//! interprets it; it is re-exported here so that the services need only this crate.

pub use rally_controls::{control_class, Controls, CONTROL_CLASSES, NUM_CLASSES};

/// One action of the policy.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Action {
    /// Index into [`CONTROL_CLASSES`] (discrete head).
    Class(u32),
    /// Steering in [-1, 1], gas in [0, 1], brake and hand brake 0 or 1 (continuous head).
    Continuous(Controls),
}

impl Action {
    /// The controls sent to the game. A class index past the table (which the policy never
    /// produces) maps to all zeros.
    pub fn controls(&self) -> Controls {
        match *self {
            Action::Class(i) => control_class(i).unwrap_or_default(),
            Action::Continuous(c) => c,
        }
    }

    /// The class of a discrete action, or for continuous controls the nearest class of the table
    /// (squared distance over the four controls; the first one on a tie).
    pub fn class(&self) -> u32 {
        match *self {
            Action::Class(i) => i,
            Action::Continuous(c) => nearest_class(c),
        }
    }
}

/// The class of [`CONTROL_CLASSES`] nearest to `c`.
pub fn nearest_class(c: Controls) -> u32 {
    let d = |k: &Controls| {
        (k.steering - c.steering).powi(2)
            + (k.gas - c.gas).powi(2)
            + (k.brake - c.brake).powi(2)
            + (k.hand_brake - c.hand_brake).powi(2)
    };
    let mut best = 0;
    for (i, k) in CONTROL_CLASSES.iter().enumerate() {
        if d(k) < d(&CONTROL_CLASSES[best]) {
            best = i;
        }
    }
    best as u32
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Table I of the paper, row by row in our order: (steering, gas, brake, hand brake).
    #[test]
    fn table_is_the_papers() {
        let mut expected = Vec::new();
        for s in [-1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75, 1.0] {
            for g in [0.0, 0.5, 1.0] {
                expected.push(Controls::new(s, g, 0.0, 0.0));
            }
        }
        for s in [-1.0, -0.5, 0.5, 1.0] {
            expected.push(Controls::new(s, 0.0, 0.0, 1.0));
        }
        expected.push(Controls::new(0.0, 0.0, 1.0, 0.0));
        assert_eq!(NUM_CLASSES, 32);
        assert_eq!(CONTROL_CLASSES.to_vec(), expected);
        assert_eq!(CONTROL_CLASSES.iter().filter(|c| c.gas > 0.0).count(), 18);
    }

    #[test]
    fn actions_map_to_controls_and_back() {
        for i in 0..NUM_CLASSES as u32 {
            let a = Action::Class(i);
            assert_eq!(a.controls(), CONTROL_CLASSES[i as usize]);
            assert_eq!(Action::Continuous(a.controls()).class(), i);
        }
        assert_eq!(Action::Class(99).controls(), Controls::default());
        let near = Action::Continuous(Controls::new(0.9, 0.6, 0.0, 0.0));
        assert_eq!(near.controls().steering, 0.9);
        assert_eq!(
            CONTROL_CLASSES[near.class() as usize],
            Controls::new(1.0, 0.5, 0.0, 0.0)
        );
    }
}

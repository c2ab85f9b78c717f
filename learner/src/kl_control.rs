//! An adaptive learning rate that holds the policy's change near a target. After each status
//! interval the workers' probes say how far the policy moved on fixed states (the KL between a
//! worker's measurements, about a second apart; `rally_agent::probe`); a move beyond twice the
//! target divides the rate's scale by 1.5, one below half of it multiplies the scale by 1.5, up
//! to 1: the control only ever slows the configured schedule, never speeds it up. It is PPO's
//! adaptive KL coefficient (Schulman et al. 2017, section 4) applied to the learning rate.

/// Factor by which the scale moves after an interval outside the target's band.
const STEP: f64 = 1.5;

/// The lowest scale: a rate that never quite stops, so that the probes keep seeing the policy
/// move and the scale can come back.
const MIN_SCALE: f64 = 0.01;

/// The scale on the learning rate, driven by the probes' KL.
#[derive(Debug, Clone, PartialEq)]
pub struct KlControl {
    /// KL per probe measurement to hold (nats); `None`: off, the scale stays 1.
    target: Option<f64>,
    scale: f64,
}

impl KlControl {
    /// A control holding `target` (0: off).
    pub fn new(target: f64) -> Self {
        Self {
            target: (target > 0.0).then_some(target),
            scale: 1.0,
        }
    }

    /// The factor on the learning rate from now on (1 when off or not yet needed).
    pub fn scale(&self) -> f64 {
        self.scale
    }

    /// After an interval whose probes moved the policy by `kl` (None: no measurement in it).
    pub fn observe(&mut self, kl: Option<f64>) {
        let (Some(target), Some(kl)) = (self.target, kl.filter(|kl| kl.is_finite())) else {
            return;
        };
        if kl > 2.0 * target {
            self.scale = (self.scale / STEP).max(MIN_SCALE);
        } else if kl < target / 2.0 {
            self.scale = (self.scale * STEP).min(1.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn off_it_never_moves() {
        let mut control = KlControl::new(0.0);
        control.observe(Some(10.0));
        assert_eq!(control.scale(), 1.0);
    }

    /// Too fast slows it down, to a floor; too slow brings it back, to 1 at most; within the
    /// band, or without a measurement, or with a non-finite one, it stays.
    #[test]
    fn it_slows_the_rate_while_the_policy_moves_too_fast() {
        let mut control = KlControl::new(0.05);
        control.observe(Some(0.2));
        assert!((control.scale() - 1.0 / 1.5).abs() < 1e-12);
        for kl in [Some(0.07), None, Some(f64::NAN), Some(0.03)] {
            control.observe(kl);
            assert!((control.scale() - 1.0 / 1.5).abs() < 1e-12, "{kl:?}");
        }
        control.observe(Some(0.01));
        assert_eq!(control.scale(), 1.0);
        control.observe(Some(0.0));
        assert_eq!(control.scale(), 1.0);
        for _ in 0..100 {
            control.observe(Some(1.0));
        }
        assert_eq!(control.scale(), MIN_SCALE);
    }
}

//! A host-level reducer: sums the gradients messages of one host's workers into one message,
//! so that the learner applies one update per host and period instead of one per worker
//! (docs/scaling.md). Pure Rust over the wire tensors (bf16 or f32 in, f32 sums, `dtype` out):
//! no libtorch, no network copy.

use rally_proto::bus::{self, Dtype, LearningStats};

/// Why a message cannot join a sum.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ReduceError {
    #[error("model {got:?}, the sum has {want:?}")]
    Model { want: String, got: String },
    #[error("learner incarnation {got:016x}, the sum has {want:016x}")]
    Incarnation { want: u64, got: u64 },
    #[error("tensor {name}: {reason}")]
    Tensor { name: String, reason: String },
}

/// The running sum of some gradients messages of one model and learner incarnation.
#[derive(Debug, Default)]
pub struct GradientSum {
    first: Option<bus::Gradients>,
    sums: Vec<Vec<f32>>,
    parts: u32,
    /// The loss terms (each message's are sums over its steps), added in f64.
    losses: [f64; 3],
}

impl GradientSum {
    pub fn new() -> GradientSum {
        GradientSum::default()
    }

    /// Messages summed since the last [`GradientSum::take`].
    pub fn parts(&self) -> u32 {
        self.parts
    }

    /// The learner incarnation of the messages in the sum, if any.
    pub fn incarnation(&self) -> Option<u64> {
        self.first.as_ref().map(|g| g.incarnation)
    }

    /// Adds one message. Its tensors must have the names and shapes of the first message's;
    /// a message of another model or learner incarnation is refused (take the sum first).
    pub fn add(&mut self, message: &bus::Gradients) -> Result<(), ReduceError> {
        let Some(first) = &mut self.first else {
            self.sums = message
                .tensors
                .iter()
                .map(|t| values(t).map(|v| v.collect()))
                .collect::<Result<_, _>>()?;
            let mut head = message.clone();
            head.tensors.iter_mut().for_each(|t| t.data = Vec::new());
            self.first = Some(head);
            self.parts = 1;
            self.losses = losses(message);
            return Ok(());
        };
        if message.model != first.model {
            return Err(ReduceError::Model {
                want: first.model.clone(),
                got: message.model.clone(),
            });
        }
        if message.incarnation != first.incarnation {
            return Err(ReduceError::Incarnation {
                want: first.incarnation,
                got: message.incarnation,
            });
        }
        if message.tensors.len() != first.tensors.len() {
            return Err(ReduceError::Tensor {
                name: "*".into(),
                reason: format!(
                    "{} tensors, the sum has {}",
                    message.tensors.len(),
                    first.tensors.len()
                ),
            });
        }
        for (t, want) in message.tensors.iter().zip(&first.tensors) {
            if t.name != want.name || t.shape != want.shape {
                return Err(ReduceError::Tensor {
                    name: t.name.clone(),
                    reason: format!(
                        "{} {:?}, the sum has {} {:?}",
                        t.name, t.shape, want.name, want.shape
                    ),
                });
            }
        }
        for (t, sum) in message.tensors.iter().zip(&mut self.sums) {
            for (s, v) in sum.iter_mut().zip(values(t)?) {
                *s += v;
            }
        }
        // The oldest weights any part was computed on: the learner's staleness check is then
        // never too lenient.
        first.base_version = first.base_version.min(message.base_version);
        first.env_steps += message.env_steps;
        first.rollouts += message.rollouts;
        add_learning(&mut first.learning, message.learning.as_ref());
        let l = losses(message);
        for (sum, x) in self.losses.iter_mut().zip(l) {
            *sum += x;
        }
        self.parts += 1;
        Ok(())
    }

    /// The sum as one message with tensors in `dtype` (sequence 0: the sender numbers it), and
    /// an empty sum again; `None` when nothing was added.
    pub fn take(&mut self, dtype: Dtype) -> Option<bus::Gradients> {
        let mut message = self.first.take()?;
        let sums = std::mem::take(&mut self.sums);
        for (t, sum) in message.tensors.iter_mut().zip(sums) {
            t.dtype = dtype as i32;
            t.data = bytes(&sum, dtype);
        }
        // Sums over the steps, like the learning sums: the learner divides by the steps.
        message.policy_loss = self.losses[0] as f32;
        message.value_loss = self.losses[1] as f32;
        message.entropy = self.losses[2] as f32;
        if let Some(learning) = &mut message.learning {
            // A norm per part was summed: its mean per part.
            learning.grad_norm /= self.parts.max(1) as f32;
        }
        message.sequence = 0;
        self.parts = 0;
        self.losses = [0.0; 3];
        Some(message)
    }
}

fn losses(message: &bus::Gradients) -> [f64; 3] {
    [
        f64::from(message.policy_loss),
        f64::from(message.value_loss),
        f64::from(message.entropy),
    ]
}

fn add_learning(sum: &mut Option<LearningStats>, part: Option<&LearningStats>) {
    let (Some(s), Some(p)) = (sum.as_mut(), part) else {
        if sum.is_none() {
            *sum = part.cloned();
        }
        return;
    };
    s.steps += p.steps;
    s.grad_norm += p.grad_norm;
    s.clipped |= p.clipped;
    s.return_sum += p.return_sum;
    s.return_sq_sum += p.return_sq_sum;
    s.value_sum += p.value_sum;
    s.advantage_sum += p.advantage_sum;
    s.advantage_sq_sum += p.advantage_sq_sum;
    s.features_zero_sum += p.features_zero_sum;
    s.lstm_saturated_sum += p.lstm_saturated_sum;
    s.features_abs_sum += p.features_abs_sum;
    s.hidden_abs_sum += p.hidden_abs_sum;
    s.probe_steps += p.probe_steps;
    s.probe_entropy_sum += p.probe_entropy_sum;
    s.probe_value_sum += p.probe_value_sum;
    s.probe_hidden_abs_sum += p.probe_hidden_abs_sum;
    s.probe_kl_steps += p.probe_kl_steps;
    s.probe_kl_sum += p.probe_kl_sum;
}

/// The values of a wire tensor as f32.
fn values(t: &bus::Tensor) -> Result<Box<dyn Iterator<Item = f32> + '_>, ReduceError> {
    let bad = |reason: String| ReduceError::Tensor {
        name: t.name.clone(),
        reason,
    };
    let count: i64 = t.shape.iter().product();
    let width = match Dtype::try_from(t.dtype) {
        Ok(Dtype::Bf16) => 2,
        Ok(Dtype::F32) | Ok(Dtype::Unspecified) => 4,
        Err(_) => return Err(bad(format!("unknown dtype {}", t.dtype))),
    };
    if t.data.len() as i64 != count * width {
        return Err(bad(format!(
            "{} bytes for {count} values of {width} bytes",
            t.data.len()
        )));
    }
    Ok(if width == 2 {
        Box::new(
            t.data
                .chunks_exact(2)
                .map(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f32()),
        )
    } else {
        Box::new(
            t.data
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        )
    })
}

fn bytes(values: &[f32], dtype: Dtype) -> Vec<u8> {
    if dtype == Dtype::Bf16 {
        values
            .iter()
            .flat_map(|&v| half::bf16::from_f32(v).to_le_bytes())
            .collect()
    } else {
        values.iter().flat_map(|v| v.to_le_bytes()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn message(values: &[f32], base_version: u64, incarnation: u64) -> bus::Gradients {
        bus::Gradients {
            base_version,
            model: "m".into(),
            env_steps: 10,
            rollouts: 1,
            incarnation,
            policy_loss: values[0],
            tensors: vec![bus::Tensor {
                name: "w".into(),
                shape: vec![values.len() as i64],
                dtype: Dtype::Bf16 as i32,
                data: bytes(values, Dtype::Bf16),
            }],
            learning: Some(LearningStats {
                steps: 10,
                grad_norm: 2.0,
                return_sum: 1.5,
                ..Default::default()
            }),
            sequence: 7,
            ..Default::default()
        }
    }

    #[test]
    fn sums_tensors_and_counts_and_keeps_the_oldest_base() {
        let mut sum = GradientSum::new();
        assert!(sum.take(Dtype::Bf16).is_none());
        sum.add(&message(&[1.0, -2.0, 0.5], 12, 9)).unwrap();
        sum.add(&message(&[3.0, 2.0, 0.25], 10, 9)).unwrap();
        assert_eq!(sum.parts(), 2);
        let refused = sum.add(&message(&[0.0; 3], 12, 8)).unwrap_err();
        assert!(matches!(refused, ReduceError::Incarnation { .. }));
        let refused = sum.add(&message(&[0.0; 2], 12, 9)).unwrap_err();
        assert!(matches!(refused, ReduceError::Tensor { .. }));
        let out = sum.take(Dtype::F32).unwrap();
        assert_eq!(out.base_version, 10);
        assert_eq!((out.env_steps, out.rollouts, out.sequence), (20, 2, 0));
        // Loss terms are sums over a message's steps (rally_agent::a3c::LossStats): they add up,
        // so the learner's per-step means (sum / steps) come out the same as for the parts.
        assert_eq!(out.policy_loss, 4.0);
        let learning = out.learning.unwrap();
        assert_eq!((learning.steps, learning.grad_norm), (20, 2.0));
        assert_eq!(learning.return_sum, 3.0);
        let got: Vec<f32> = values(&out.tensors[0]).unwrap().collect();
        assert_eq!(got, vec![4.0, 0.0, 0.75]);
        assert_eq!(sum.parts(), 0);
        assert!(sum.take(Dtype::Bf16).is_none());
    }
}

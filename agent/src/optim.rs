//! RMSProp for the learner, written over the parameter tensors (tch has no `set_grad`), with one
//! set of statistics shared by every gradient applied (Mnih et al. 2016's "shared RMSProp"):
//!
//! ```text
//! ms = alpha * ms + (1 - alpha) * g^2
//! p  = p - lr(t) * g / sqrt(ms + eps)          (eps inside the square root)
//! lr(t) = lr * max(0, 1 - t / anneal_env_steps)  (t: env steps so far; constant when 0)
//! ```

use tch::{Device, Kind, Tensor};

use crate::a3c::Gradients;
use crate::error::AgentError;
use crate::model::ActorCritic;

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct RmsPropConfig {
    /// Initial learning rate.
    pub lr: f64,
    pub alpha: f64,
    pub eps: f64,
    /// Env steps over which the learning rate falls linearly to 0 (the run's length); 0 keeps it
    /// constant.
    pub anneal_env_steps: u64,
}

impl Default for RmsPropConfig {
    fn default() -> Self {
        Self {
            lr: 7e-4,
            alpha: 0.99,
            eps: 0.1,
            anneal_env_steps: 0,
        }
    }
}

/// Shared RMSProp; its state is one mean-square tensor per parameter, sorted by name.
#[derive(Debug)]
pub struct RmsProp {
    config: RmsPropConfig,
    names: Vec<String>,
    square_avg: Vec<Tensor>,
}

impl RmsProp {
    /// Zero statistics for every parameter of `model`.
    pub fn new(model: &ActorCritic, config: RmsPropConfig) -> Self {
        let (names, square_avg) = model
            .parameters()
            .iter()
            .map(|(n, p)| (n.clone(), p.detach().zeros_like()))
            .unzip();
        Self {
            config,
            names,
            square_avg,
        }
    }

    pub fn config(&self) -> &RmsPropConfig {
        &self.config
    }

    pub fn set_config(&mut self, config: RmsPropConfig) {
        self.config = config;
    }

    /// The learning rate after `env_steps` environment steps.
    pub fn lr_at(&self, env_steps: u64) -> f64 {
        let c = &self.config;
        if c.anneal_env_steps == 0 {
            return c.lr;
        }
        c.lr * (1.0 - env_steps as f64 / c.anneal_env_steps as f64).max(0.0)
    }

    /// The mean squares, with the parameter names, sorted by name.
    pub fn state(&self) -> impl Iterator<Item = (&str, &Tensor)> {
        self.names.iter().map(String::as_str).zip(&self.square_avg)
    }

    /// Replaces the mean square of parameter `name` (when loading a checkpoint).
    pub fn set_state(&mut self, name: &str, value: &Tensor) -> Result<(), AgentError> {
        let i = self
            .names
            .binary_search_by(|n| n.as_str().cmp(name))
            .map_err(|_| AgentError::Mismatch(format!("no optimizer state for {name}")))?;
        if self.square_avg[i].size() != value.size() {
            return Err(AgentError::Mismatch(format!(
                "optimizer state {name}: shape {:?}, expected {:?}",
                value.size(),
                self.square_avg[i].size()
            )));
        }
        tch::no_grad(|| self.square_avg[i].copy_(value));
        Ok(())
    }

    /// Applies one gradient to `model` with the learning rate of `env_steps_so_far`.
    pub fn apply(
        &mut self,
        model: &mut ActorCritic,
        grads: &Gradients,
        env_steps_so_far: u64,
    ) -> Result<(), AgentError> {
        if grads.names() != self.names.as_slice()
            || model.parameters().len() != self.names.len()
            || model
                .parameters()
                .iter()
                .zip(&self.names)
                .any(|((n, _), m)| n != m)
        {
            return Err(AgentError::Mismatch(
                "gradients, optimizer and model have different parameters".into(),
            ));
        }
        for ((name, p), g) in model.parameters().iter().zip(grads.tensors()) {
            if g.size() != p.size() {
                return Err(AgentError::Mismatch(format!(
                    "gradient {name}: shape {:?}, parameter {:?}",
                    g.size(),
                    p.size()
                )));
            }
        }
        let lr = self.lr_at(env_steps_so_far);
        let (alpha, eps) = (self.config.alpha, self.config.eps);
        tch::no_grad(|| {
            for (((_, p), ms), g) in model
                .parameters()
                .iter()
                .zip(&mut self.square_avg)
                .zip(grads.tensors())
            {
                if !fused_step(p, ms, g, lr, alpha, eps) {
                    tensor_step(p, ms, g, lr, alpha, eps);
                }
            }
        });
        Ok(())
    }
}

/// The update as tensor operations (any device, any layout).
fn tensor_step(p: &Tensor, ms: &mut Tensor, g: &Tensor, lr: f64, alpha: f64, eps: f64) {
    let _ = ms.g_mul_scalar_(alpha);
    let _ = ms.addcmul_(&(g * (1.0 - alpha)), g);
    let step = g / (&*ms + eps).sqrt() * lr;
    let _ = p.shallow_clone().g_sub_(&step);
}

/// The update in one pass over the three arrays, for contiguous f32 tensors on the CPU (the
/// learner's case); false (nothing done) otherwise. About five times faster than the tensor
/// expression, which makes five temporaries the size of the parameter.
fn fused_step(p: &Tensor, ms: &mut Tensor, g: &Tensor, lr: f64, alpha: f64, eps: f64) -> bool {
    let usable =
        |t: &Tensor| t.device() == Device::Cpu && t.kind() == Kind::Float && t.is_contiguous();
    if !(usable(p) && usable(ms) && usable(g)) {
        return false;
    }
    let n = p.numel();
    if n == 0 || ms.numel() != n || g.numel() != n {
        return n == 0;
    }
    // SAFETY: the three tensors are distinct, contiguous f32 CPU tensors of n elements: the
    // parameter (owned by the model, which the caller borrows mutably), the optimizer's own
    // state, and the gradient (only read). Nothing else reads or writes them meanwhile: a model
    // belongs to one thread. No autograd graph is alive on the learner's model, so bypassing the
    // version counter is harmless.
    let (p, ms, g) = unsafe {
        (
            std::slice::from_raw_parts_mut(p.data_ptr() as *mut f32, n),
            std::slice::from_raw_parts_mut(ms.data_ptr() as *mut f32, n),
            std::slice::from_raw_parts(g.data_ptr() as *const f32, n),
        )
    };
    let (a, b, lr, eps) = (alpha as f32, (1.0 - alpha) as f32, lr as f32, eps as f32);
    for ((p, m), &g) in p.iter_mut().zip(ms.iter_mut()).zip(g) {
        let m2 = a * *m + b * g * g;
        *m = m2;
        *p -= lr * g / (m2 + eps).sqrt();
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{EncoderKind, HeadKind, ModelConfig};

    #[test]
    fn annealing() {
        let m = ActorCritic::new(
            &ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete),
            Device::Cpu,
        );
        let mut o = RmsProp::new(
            &m,
            RmsPropConfig {
                anneal_env_steps: 1000,
                ..Default::default()
            },
        );
        assert_eq!(o.lr_at(0), 7e-4);
        assert!((o.lr_at(250) - 7e-4 * 0.75).abs() < 1e-12);
        assert_eq!(o.lr_at(5000), 0.0);
        o.set_config(RmsPropConfig::default());
        assert_eq!(o.lr_at(u64::MAX), 7e-4);
    }

    /// Two steps by hand on one scalar, against the formulas.
    #[test]
    fn update_rule() {
        let mut m = ActorCritic::new(
            &ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete),
            Device::Cpu,
        );
        let mut o = RmsProp::new(
            &m,
            RmsPropConfig {
                lr: 0.01,
                ..Default::default()
            },
        );
        let name = "value.bias";
        let p0 = m.parameter(name).unwrap().double_value(&[0]);
        let grads = Gradients::zeros_like(&m);
        let _ = grads.get(name).unwrap().shallow_clone().fill_(2.0);
        o.apply(&mut m, &grads, 0).unwrap();
        o.apply(&mut m, &grads, 0).unwrap();
        let ms1 = 0.01 * 4.0;
        let ms2 = 0.99 * ms1 + 0.01 * 4.0;
        let expected = p0 - 0.01 * 2.0 / (ms1 + 0.1f64).sqrt() - 0.01 * 2.0 / (ms2 + 0.1f64).sqrt();
        let got = m.parameter(name).unwrap().double_value(&[0]);
        assert!((got - expected).abs() < 1e-6, "{got} vs {expected}");
        // Zero gradients leave the other parameters alone.
        let w = m.parameter("value.weight").unwrap();
        assert_eq!(w.isfinite().all().int64_value(&[]), 1);
        let (_, ms) = o.state().find(|(n, _)| *n == name).unwrap();
        assert!((ms.double_value(&[0]) - ms2).abs() < 1e-6);
        assert_eq!(
            o.state()
                .map(|(_, t)| t.sum(Kind::Float).double_value(&[]))
                .sum::<f64>() as f32,
            ms2 as f32
        );
    }

    #[test]
    fn fused_and_tensor_paths_agree() {
        tch::manual_seed(9);
        let opts = (Kind::Float, Device::Cpu);
        let p = Tensor::randn([64, 33], opts);
        let ms = Tensor::rand([64, 33], opts);
        // A transposed (non-contiguous) gradient takes the tensor path.
        let g = Tensor::randn([33, 64], opts).transpose(0, 1);
        let (p1, mut ms1) = (p.copy(), ms.copy());
        let (p2, mut ms2) = (p.copy(), ms.copy());
        assert!(!fused_step(&p1, &mut ms1, &g, 0.01, 0.99, 0.1));
        tensor_step(&p1, &mut ms1, &g, 0.01, 0.99, 0.1);
        assert!(fused_step(&p2, &mut ms2, &g.contiguous(), 0.01, 0.99, 0.1));
        let diff = |a: &Tensor, b: &Tensor| (a - b).abs().max().double_value(&[]);
        assert!(diff(&ms1, &ms2) < 1e-6 && diff(&p1, &p2) < 1e-6);
        assert!(diff(&p1, &p) > 1e-3, "the parameters moved");
    }
}

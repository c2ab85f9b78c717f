//! RMSProp for the learner, written over the parameter tensors (tch has no `set_grad`), with one
//! set of statistics shared by every gradient applied (Mnih et al. 2016's "shared RMSProp"):
//!
//! ```text
//! ms = alpha * ms + (1 - alpha) * g^2
//! d  = lr(t) * g / sqrt(ms + eps)              (eps inside the square root)
//! p  = p - d * min(1, max_update_norm / |d|)   (|d|: the L2 norm over every parameter;
//!                                               no cap when max_update_norm is 0)
//! lr(t) = lr * f(t / anneal_env_steps)          (t: env steps so far; constant when 0)
//! ```
//!
//! `f` is the [`LrSchedule`]: a piecewise-linear factor over the fraction of the budget spent,
//! `[[0, 1], [1, 0]]` (a linear fall to 0) unless the config says otherwise.
//!
//! `|d|` is what one update moves the network by; [`RmsProp::apply`] returns it (before the
//! cap) for the learner's diagnostics.

use std::ops::Range;
use tch::{Kind, Tensor};

use crate::a3c::Gradients;
use crate::codec::{self, CheckedGradients, WireValues};
use crate::error::AgentError;
use crate::model::ActorCritic;

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
// Unknown keys are errors: a typo in a config file (`gama`) must not train with the default.
#[serde(default, deny_unknown_fields)]
pub struct RmsPropConfig {
    /// Initial learning rate.
    pub lr: f64,
    pub alpha: f64,
    pub eps: f64,
    /// Env steps over which the learning rate follows `lr_schedule` (the run's length); 0 keeps
    /// it constant.
    pub anneal_env_steps: u64,
    /// The largest L2 norm of one update's parameter step; a longer step is scaled down to it
    /// (a trust region on the step rather than on the gradient). 0: no cap (plain RMSProp).
    pub max_update_norm: f64,
    /// The learning rate's shape over a budget (env steps here, minutes in the learner).
    pub lr_schedule: LrSchedule,
}

/// The factor on the learning rate over the fraction of a budget spent: points
/// `[fraction, factor]` from fraction 0 to fraction 1, linear between them. In a config file:
/// `lr_schedule = [[0.0, 1.0], [0.25, 0.2], [1.0, 0.0]]`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(transparent)]
pub struct LrSchedule(Vec<[f64; 2]>);

impl Default for LrSchedule {
    /// To a fifth by the first quarter, then to 0 (Mnih et al.'s straight line to 0,
    /// `[[0.0, 1.0], [1.0, 0.0]]`, is the paper's: docs/training.md, "Why these defaults").
    fn default() -> Self {
        Self(vec![[0.0, 1.0], [0.25, 0.2], [1.0, 0.0]])
    }
}

impl LrSchedule {
    /// Checks the points: at least two, fractions rising strictly from 0 to 1, factors from 0
    /// to 1 (the schedule only ever slows the configured rate).
    pub fn new(points: Vec<[f64; 2]>) -> Result<Self, String> {
        if points.len() < 2 {
            return Err(format!(
                "needs at least two [fraction, factor] points, got {}",
                points.len()
            ));
        }
        if points[0][0] != 0.0 || points[points.len() - 1][0] != 1.0 {
            return Err(format!(
                "its fractions must run from 0.0 to 1.0, got {} to {}",
                points[0][0],
                points[points.len() - 1][0]
            ));
        }
        if let Some(w) = points.windows(2).find(|w| {
            // A NaN fraction compares as nothing: refused like a fall.
            w[1][0].partial_cmp(&w[0][0]) != Some(std::cmp::Ordering::Greater)
        }) {
            return Err(format!(
                "its fractions must rise strictly, got {} then {}",
                w[0][0], w[1][0]
            ));
        }
        if let Some(p) = points.iter().find(|p| !(0.0..=1.0).contains(&p[1])) {
            return Err(format!(
                "its factors must be 0 to 1, got {} at fraction {}",
                p[1], p[0]
            ));
        }
        Ok(Self(points))
    }

    /// The `[fraction, factor]` points, in order.
    pub fn points(&self) -> &[[f64; 2]] {
        &self.0
    }

    /// Checks a schedule read from a file (serde does not call [`LrSchedule::new`]).
    pub fn validate(&self) -> Result<(), String> {
        Self::new(self.0.clone()).map(|_| ())
    }

    /// The factor at `fraction` of the budget (clamped to 0..1; a NaN counts as the start).
    pub fn factor(&self, fraction: f64) -> f64 {
        let x = if fraction.is_nan() {
            0.0
        } else {
            fraction.clamp(0.0, 1.0)
        };
        for w in self.0.windows(2) {
            let ([x0, y0], [x1, y1]) = (w[0], w[1]);
            if x <= x1 {
                let t = (x - x0) / (x1 - x0);
                // Weighted this way the ends are exact (y1 at t = 1), never a hair below 0.
                return y0 * (1.0 - t) + y1 * t;
            }
        }
        self.0.last().map_or(1.0, |p| p[1])
    }
}

impl Default for RmsPropConfig {
    fn default() -> Self {
        Self {
            lr: 7e-4,
            alpha: 0.99,
            // Inside the square root; the paper's 0.1: docs/training.md, "Why these defaults".
            eps: 1e-5,
            anneal_env_steps: 0,
            max_update_norm: 0.0,
            lr_schedule: LrSchedule::default(),
        }
    }
}

/// What one update did to the parameters.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateStep {
    /// The L2 norm, over every parameter, of the step RMSProp proposed (`|d|`, before the cap).
    pub norm: f64,
    /// The factor the step was scaled by: 1, or `max_update_norm / norm` when capped.
    pub scale: f64,
}

impl UpdateStep {
    pub fn capped(&self) -> bool {
        self.scale < 1.0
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
        c.lr * c
            .lr_schedule
            .factor(env_steps as f64 / c.anneal_env_steps as f64)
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

    /// Applies one gradient to `model` with the learning rate of `env_steps_so_far` and says
    /// how far it moved the parameters: one pass over each parameter without a cap; with
    /// `max_update_norm`, two (the mean squares and the step's norm, then the capped step).
    pub fn apply(
        &mut self,
        model: &mut ActorCritic,
        grads: &Gradients,
        env_steps_so_far: u64,
    ) -> Result<UpdateStep, AgentError> {
        if grads.names() != self.names.as_slice() {
            return Err(AgentError::Mismatch(
                "gradients and optimizer have different parameters".into(),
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
        let tensors = grads.tensors();
        self.step(model, |i| Grad::Tensor(&tensors[i]), env_steps_so_far)
    }

    /// [`RmsProp::apply`] reading the gradient straight from a checked message's bytes: on the
    /// learner's CPU f32 parameters that is one pass over the wire values, the mean squares and
    /// the parameters, with no f32 copy of the gradient written and read back; elsewhere each
    /// tensor is decoded first. The same arithmetic either way, so the same parameters bit for
    /// bit.
    pub fn apply_checked(
        &mut self,
        model: &mut ActorCritic,
        grads: &CheckedGradients,
        env_steps_so_far: u64,
    ) -> Result<UpdateStep, AgentError> {
        // The message was checked against a model's names and shapes: this one's, unless the
        // caller mixed models up, which must not reach the tensor path's copy.
        let params = model.parameters();
        if grads.len() != self.names.len()
            || (0..grads.len()).any(|i| {
                params
                    .get(i)
                    .is_none_or(|(_, p)| grads.values(i).len() != p.numel())
            })
        {
            return Err(AgentError::Mismatch(
                "gradients and optimizer have different parameters".into(),
            ));
        }
        self.step(model, |i| Grad::Wire(grads.values(i)), env_steps_so_far)
    }

    /// The update, with `grad(i)` the gradient of the model's `i`-th parameter (of its shape).
    fn step<'g>(
        &mut self,
        model: &mut ActorCritic,
        grad: impl Fn(usize) -> Grad<'g>,
        env_steps_so_far: u64,
    ) -> Result<UpdateStep, AgentError> {
        if model.parameters().len() != self.names.len()
            || model
                .parameters()
                .iter()
                .zip(&self.names)
                .any(|((n, _), m)| n != m)
        {
            return Err(AgentError::Mismatch(
                "model and optimizer have different parameters".into(),
            ));
        }
        let lr = self.lr_at(env_steps_so_far);
        let (alpha, eps) = (self.config.alpha, self.config.eps);
        let cap = self.config.max_update_norm;
        let params = model.parameters();
        let square_avg = &mut self.square_avg;
        // The tensor path's sums stay tensors until one read at the end: one device sync per
        // update, not one per parameter.
        let (mut sum_sq, mut on_device) = (0.0, Vec::new());
        tch::no_grad(|| {
            if cap <= 0.0 {
                // No cap: one pass, the step's norm summed on the way.
                for (i, ((_, p), ms)) in params.iter().zip(square_avg.iter_mut()).enumerate() {
                    let g = grad(i);
                    match fused_step(p, ms, g, lr, alpha, eps) {
                        Some(s) => sum_sq += s,
                        None => {
                            let g = g.tensor(p);
                            on_device.push(tensor_square_avg(ms, &g, alpha, eps));
                            tensor_descend(p, ms, &g, lr, eps);
                        }
                    }
                }
                let norm = lr * total(sum_sq, &on_device).sqrt();
                return Ok(UpdateStep { norm, scale: 1.0 });
            }
            // A cap: the step's norm must be known before any parameter moves.
            for (i, ((_, p), ms)) in params.iter().zip(square_avg.iter_mut()).enumerate() {
                let g = grad(i);
                match fused_square_avg(ms, g, alpha, eps) {
                    Some(s) => sum_sq += s,
                    None => on_device.push(tensor_square_avg(ms, &g.tensor(p), alpha, eps)),
                }
            }
            let norm = lr * total(sum_sq, &on_device).sqrt();
            let scale = if norm > cap { cap / norm } else { 1.0 };
            for (i, ((_, p), ms)) in params.iter().zip(square_avg.iter()).enumerate() {
                let g = grad(i);
                if !fused_descend(p, ms, g, lr * scale, eps) {
                    tensor_descend(p, ms, &g.tensor(p), lr * scale, eps);
                }
            }
            Ok(UpdateStep { norm, scale })
        })
    }
}

/// Adds a checked message's values to the model's parameters: the learner taking an actor
/// host's weights change (`GradientsKind::WeightsChange`), which the host's own RMSProp made.
/// One pass over the wire values and the parameters. Returns the change's L2 norm.
pub fn add_checked(model: &mut ActorCritic, change: &CheckedGradients) -> Result<f64, AgentError> {
    let params = model.parameters();
    if change.len() != params.len()
        || params
            .iter()
            .enumerate()
            .any(|(i, (_, p))| change.values(i).len() != p.numel())
    {
        return Err(AgentError::Mismatch(
            "the weights change and the model have different parameters".into(),
        ));
    }
    let mut sum_sq = 0.0;
    tch::no_grad(|| {
        for (i, (_, p)) in params.iter().enumerate() {
            let values = change.values(i);
            // SAFETY: the model is borrowed mutably and no graph depends on its parameters.
            let fused = unsafe { codec::cpu_f32_mut(p) }.is_some_and(|dst| {
                let n = dst.len();
                for_each_block(Grad::Wire(values), n, |r, v| {
                    sum_sq += add_block(&mut dst[r], v)
                })
            });
            if !fused {
                let t = values.to_tensor(&p.size(), p.device());
                sum_sq += t.square().sum(Kind::Double).double_value(&[]);
                let _ = p.shallow_clone().f_add_(&t);
            }
        }
    });
    Ok(sum_sq.sqrt())
}

/// One parameter's gradient, as the optimizer reads it.
#[derive(Clone, Copy)]
enum Grad<'a> {
    Tensor(&'a Tensor),
    /// The values in a checked message, of the parameter's size.
    Wire(WireValues<'a>),
}

impl Grad<'_> {
    /// The gradient as a tensor of `param`'s shape on its device (for the tensor path).
    fn tensor(self, param: &Tensor) -> Tensor {
        match self {
            Grad::Tensor(g) => g.shallow_clone(),
            Grad::Wire(values) => values.to_tensor(&param.size(), param.device()),
        }
    }
}

/// `sum` plus the 0-dim tensors of the tensor path, read once.
fn total(sum: f64, on_device: &[Tensor]) -> f64 {
    if on_device.is_empty() {
        return sum;
    }
    sum + Tensor::stack(on_device, 0)
        .sum(Kind::Double)
        .double_value(&[])
}

/// `ms = alpha ms + (1 - alpha) g^2` as tensor operations (any device, any layout); returns
/// `sum (g / sqrt(ms + eps))^2` with the new `ms`, as a 0-dim f64 tensor on `ms`'s device.
fn tensor_square_avg(ms: &mut Tensor, g: &Tensor, alpha: f64, eps: f64) -> Tensor {
    let _ = ms.g_mul_scalar_(alpha);
    let _ = ms.addcmul_(&(g * (1.0 - alpha)), g);
    (g.square() / (&*ms + eps)).sum(Kind::Double)
}

/// `p = p - lr g / sqrt(ms + eps)` as tensor operations.
fn tensor_descend(p: &Tensor, ms: &Tensor, g: &Tensor, lr: f64, eps: f64) {
    let step = g / (ms + eps).sqrt() * lr;
    let _ = p.shallow_clone().g_sub_(&step);
}

/// The values of a contiguous f32 CPU tensor (the learner's case), to read: such tensors are
/// updated in one pass over their arrays, about five times faster than the tensor
/// expressions, which make temporaries the size of the parameter. None for any other tensor
/// (or an empty one).
///
/// SAFETY (of the callers): nothing writes the tensor while the slice lives.
unsafe fn cpu_f32(t: &Tensor) -> Option<&[f32]> {
    codec::cpu_f32_mut(t).map(|s| &*s)
}

/// The one-pass loops run over BLOCK values at a time (a wire gradient is widened into a
/// buffer of that many f32 on the stack), and sum a block's squared steps in LANES independent
/// f32 sums, added into the f64 total per block: the compiler turns the lanes into vector
/// instructions, where one running f64 sum would serialise the loop on its additions and keep
/// the square roots and divisions, most of the update's time, one at a time.
const BLOCK: usize = 512;
const LANES: usize = 8;

/// Calls `f(range, values)` for each block of the gradient's `n` values; false (nothing done)
/// when [`cpu_f32`] cannot read a tensor gradient or the sizes differ.
fn for_each_block(g: Grad, n: usize, mut f: impl FnMut(Range<usize>, &[f32])) -> bool {
    let blocks = (0..n)
        .step_by(BLOCK)
        .map(|start| start..(start + BLOCK).min(n));
    match g {
        Grad::Tensor(t) => {
            // SAFETY: the gradient is only read, and nothing writes it meanwhile.
            let Some(values) = (unsafe { cpu_f32(t) }).filter(|v| v.len() == n) else {
                return false;
            };
            blocks.for_each(|r| f(r.clone(), &values[r]));
        }
        Grad::Wire(values) => {
            if values.len() != n {
                return false;
            }
            let mut buffer = [0.0f32; BLOCK];
            for r in blocks {
                let widened = &mut buffer[..r.len()];
                values.range(r.clone()).write(widened);
                f(r, widened);
            }
        }
    }
    true
}

/// The arrays of a [`fused_square_avg`], [`fused_step`] or [`fused_descend`]: its parameter's
/// and mean squares' values.
///
/// SAFETY (of the callers): `p` and `ms` are distinct tensors (the model's parameter, which
/// the caller borrows mutably, and the optimizer's own state); nothing else touches them
/// meanwhile: a model belongs to one thread. No autograd graph is alive on the learner's
/// model, so bypassing the version counter is harmless.
// A tensor handle is a shared reference to mutable storage, hence &Tensor -> &mut [f32].
#[allow(clippy::mut_from_ref)]
unsafe fn arrays<'t>(p: &'t Tensor, ms: &'t Tensor) -> Option<(&'t mut [f32], &'t mut [f32])> {
    let (p, ms) = (codec::cpu_f32_mut(p)?, codec::cpu_f32_mut(ms)?);
    (p.len() == ms.len()).then_some((p, ms))
}

/// [`tensor_square_avg`] in one pass; None (nothing done) when [`cpu_f32`] cannot read a tensor.
fn fused_square_avg(ms: &mut Tensor, g: Grad, alpha: f64, eps: f64) -> Option<f64> {
    // SAFETY: the optimizer's own state, borrowed mutably; the gradient is another tensor.
    let ms = unsafe { codec::cpu_f32_mut(ms) }?;
    let k = Constants::new(0.0, alpha, eps);
    let mut sum_sq = 0.0f64;
    let done = for_each_block(g, ms.len(), |r, g| {
        sum_sq += square_avg_block(&mut ms[r], g, k)
    });
    done.then_some(sum_sq)
}

/// [`tensor_square_avg`] then [`tensor_descend`] in one pass over the three arrays (no cap);
/// returns `sum (g / sqrt(ms + eps))^2`, or None (nothing done) when [`cpu_f32`] cannot read a
/// tensor.
fn fused_step(p: &Tensor, ms: &mut Tensor, g: Grad, lr: f64, alpha: f64, eps: f64) -> Option<f64> {
    // SAFETY: see `arrays`; the optimizer's state is borrowed mutably here.
    let (p, ms) = unsafe { arrays(p, ms) }?;
    let k = Constants::new(lr, alpha, eps);
    let mut sum_sq = 0.0f64;
    let done = for_each_block(g, p.len(), |r, g| {
        sum_sq += step_block(&mut p[r.clone()], &mut ms[r], g, k)
    });
    done.then_some(sum_sq)
}

/// The step's constants in f32.
#[derive(Clone, Copy)]
struct Constants {
    lr: f32,
    alpha: f32,
    one_minus_alpha: f32,
    eps: f32,
}

impl Constants {
    fn new(lr: f64, alpha: f64, eps: f64) -> Self {
        Self {
            lr: lr as f32,
            alpha: alpha as f32,
            one_minus_alpha: (1.0 - alpha) as f32,
            eps: eps as f32,
        }
    }
}

// The block functions are not inlined: as functions their slices cannot alias (so the
// compiler may load and store them in vectors), which inlined into a closure it lost.

/// `p += v` over one block; returns `sum v^2`.
#[inline(never)]
fn add_block(p: &mut [f32], v: &[f32]) -> f64 {
    let mut lanes = [0.0f32; LANES];
    let (mut p8, mut v8) = (p.chunks_exact_mut(LANES), v.chunks_exact(LANES));
    for (p, v) in (&mut p8).zip(&mut v8) {
        for ((l, p), &v) in lanes.iter_mut().zip(p).zip(v) {
            *p += v;
            *l += v * v;
        }
    }
    let mut sum: f64 = lanes.iter().map(|&l| f64::from(l)).sum();
    for (p, &v) in p8.into_remainder().iter_mut().zip(v8.remainder()) {
        *p += v;
        sum += f64::from(v * v);
    }
    sum
}

/// The mean squares of one block; returns its `sum (g / sqrt(ms + eps))^2`.
#[inline(never)]
fn square_avg_block(ms: &mut [f32], g: &[f32], k: Constants) -> f64 {
    let mut lanes = [0.0f32; LANES];
    let (mut m8, mut g8) = (ms.chunks_exact_mut(LANES), g.chunks_exact(LANES));
    for (m, g) in (&mut m8).zip(&mut g8) {
        for ((l, m), &g) in lanes.iter_mut().zip(m).zip(g) {
            *m = k.alpha * *m + k.one_minus_alpha * g * g;
            *l += g * g / (*m + k.eps);
        }
    }
    for (m, &g) in m8.into_remainder().iter_mut().zip(g8.remainder()) {
        *m = k.alpha * *m + k.one_minus_alpha * g * g;
        lanes[0] += g * g / (*m + k.eps);
    }
    lanes.iter().map(|&l| f64::from(l)).sum()
}

/// The mean squares and the parameters of one block; returns its `sum (g / sqrt(ms + eps))^2`.
#[inline(never)]
fn step_block(p: &mut [f32], ms: &mut [f32], g: &[f32], k: Constants) -> f64 {
    let step = |p: &mut f32, m: &mut f32, g: f32| {
        *m = k.alpha * *m + k.one_minus_alpha * g * g;
        let u = g / (*m + k.eps).sqrt();
        *p -= k.lr * u;
        u * u
    };
    let mut lanes = [0.0f32; LANES];
    let (mut p8, mut m8, mut g8) = (
        p.chunks_exact_mut(LANES),
        ms.chunks_exact_mut(LANES),
        g.chunks_exact(LANES),
    );
    for ((p, m), g) in (&mut p8).zip(&mut m8).zip(&mut g8) {
        for (((l, p), m), &g) in lanes.iter_mut().zip(p).zip(m).zip(g) {
            *l += step(p, m, g);
        }
    }
    let rest = p8.into_remainder().iter_mut().zip(m8.into_remainder());
    for ((p, m), &g) in rest.zip(g8.remainder()) {
        lanes[0] += step(p, m, g);
    }
    lanes.iter().map(|&l| f64::from(l)).sum()
}

/// [`tensor_descend`] in one pass; false (nothing done) when [`cpu_f32`] cannot read a tensor.
fn fused_descend(p: &Tensor, ms: &Tensor, g: Grad, lr: f64, eps: f64) -> bool {
    // SAFETY: see `arrays`; the mean squares are only read.
    let Some((p, ms)) = (unsafe { arrays(p, ms) }) else {
        return false;
    };
    let (lr, eps) = (lr as f32, eps as f32);
    for_each_block(g, p.len(), |r, g| {
        for ((p, &m), &g) in p[r.clone()].iter_mut().zip(&ms[r]).zip(g) {
            *p -= lr * g / (m + eps).sqrt();
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{EncoderKind, HeadKind, ModelConfig};
    use tch::Device;

    #[test]
    fn annealing() {
        let m = ActorCritic::new(
            &ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete),
            Device::Cpu,
        );
        let linear = LrSchedule::new(vec![[0.0, 1.0], [1.0, 0.0]]).unwrap();
        let mut o = RmsProp::new(
            &m,
            RmsPropConfig {
                anneal_env_steps: 1000,
                lr_schedule: linear,
                ..Default::default()
            },
        );
        assert_eq!(o.lr_at(0), 7e-4);
        assert!((o.lr_at(250) - 7e-4 * 0.75).abs() < 1e-12);
        assert_eq!(o.lr_at(5000), 0.0);
        o.set_config(RmsPropConfig::default());
        assert_eq!(o.lr_at(u64::MAX), 7e-4);

        // The default: a quarter of the budget down to 0.2, then linear to 0.
        let shaped = LrSchedule::default();
        assert_eq!(
            shaped,
            LrSchedule::new(vec![[0.0, 1.0], [0.25, 0.2], [1.0, 0.0]]).unwrap()
        );
        o.set_config(RmsPropConfig {
            anneal_env_steps: 1000,
            lr_schedule: shaped,
            ..Default::default()
        });
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(close(o.lr_at(125), 7e-4 * 0.6));
        assert!(close(o.lr_at(250), 7e-4 * 0.2));
        assert!(close(o.lr_at(625), 7e-4 * 0.1));
        assert_eq!(o.lr_at(1000), 0.0);
        assert_eq!(o.lr_at(5000), 0.0);
    }

    #[test]
    fn bad_schedules_are_refused_by_name() {
        let bad = |points: Vec<[f64; 2]>, what: &str| {
            let err = LrSchedule::new(points).unwrap_err();
            assert!(err.contains(what), "{err}");
        };
        bad(vec![[0.0, 1.0]], "at least two");
        bad(vec![[0.1, 1.0], [1.0, 0.0]], "from 0.0 to 1.0");
        bad(vec![[0.0, 1.0], [0.9, 0.0]], "from 0.0 to 1.0");
        bad(
            vec![[0.0, 1.0], [0.5, 0.5], [0.5, 0.2], [1.0, 0.0]],
            "rise strictly",
        );
        bad(
            vec![[0.0, 1.0], [f64::NAN, 0.5], [1.0, 0.0]],
            "rise strictly",
        );
        bad(vec![[0.0, 1.5], [1.0, 0.0]], "factors must be 0 to 1");
        bad(vec![[0.0, 1.0], [1.0, -0.1]], "factors must be 0 to 1");
        let linear = LrSchedule::new(vec![[0.0, 1.0], [1.0, 0.0]]).unwrap();
        assert_eq!(linear.factor(0.5), 0.5);
        assert_eq!(linear.factor(f64::NAN), 1.0);
        assert_eq!(linear.factor(-1.0), 1.0);
        assert_eq!(linear.factor(2.0), 0.0);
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
                eps: 0.1, // the paper's: eps then weighs in the formula below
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
        let p = Tensor::randn([67, 33], opts);
        let ms = Tensor::rand([67, 33], opts);
        // 2,211 values: four blocks and a part, and a part of a lane group at the end. A
        // transposed (non-contiguous) gradient takes the tensor path.
        let g = Tensor::randn([33, 67], opts).transpose(0, 1);
        let (p1, mut ms1) = (p.copy(), ms.copy());
        let (p2, mut ms2) = (p.copy(), ms.copy());
        assert_eq!(
            fused_square_avg(&mut ms1, Grad::Tensor(&g), 0.99, 0.1),
            None
        );
        let s1 = tensor_square_avg(&mut ms1, &g, 0.99, 0.1).double_value(&[]);
        assert!(!fused_descend(&p1, &ms1, Grad::Tensor(&g), 0.01, 0.1));
        tensor_descend(&p1, &ms1, &g, 0.01, 0.1);
        let g = g.contiguous();
        let (p3, mut ms3) = (p2.copy(), ms2.copy());
        let s2 = fused_square_avg(&mut ms2, Grad::Tensor(&g), 0.99, 0.1).unwrap();
        assert!(fused_descend(&p2, &ms2, Grad::Tensor(&g), 0.01, 0.1));
        assert!((s1 - s2).abs() < 1e-6 * s1, "{s1} vs {s2}");
        // The one-pass step (no cap) does both at once.
        let s3 = fused_step(&p3, &mut ms3, Grad::Tensor(&g), 0.01, 0.99, 0.1).unwrap();
        assert!((s1 - s3).abs() < 1e-6 * s1, "{s1} vs {s3}");
        let diff = |a: &Tensor, b: &Tensor| (a - b).abs().max().double_value(&[]);
        assert!(diff(&ms1, &ms2) < 1e-6 && diff(&p1, &p2) < 1e-6);
        assert!(diff(&ms1, &ms3) < 1e-6 && diff(&p1, &p3) < 1e-6);
        assert!(diff(&p1, &p) > 1e-3, "the parameters moved");
    }

    /// The step's norm is the distance the parameters moved; a cap shortens it to the cap.
    #[test]
    fn the_step_norm_is_reported_and_capped() {
        tch::manual_seed(4);
        let mut m = ActorCritic::new(
            &ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete),
            Device::Cpu,
        );
        let grads = Gradients::zeros_like(&m);
        for (_, g) in grads.iter() {
            g.shallow_clone().copy_(&g.randn_like());
        }
        // The first step from zero mean squares: d = lr g / sqrt((1 - alpha) g^2 + eps).
        let (lr, eps) = (7e-4, 1e-5);
        let expected = grads
            .iter()
            .map(|(_, g)| {
                (g.square() / (g.square() * 0.01 + eps))
                    .sum(Kind::Double)
                    .double_value(&[])
            })
            .sum::<f64>()
            .sqrt()
            * lr;
        for cap in [0.0, 0.05] {
            let before: Vec<Tensor> = m.parameters().iter().map(|(_, p)| p.copy()).collect();
            let mut o = RmsProp::new(
                &m,
                RmsPropConfig {
                    lr,
                    eps,
                    max_update_norm: cap,
                    ..Default::default()
                },
            );
            let step = o.apply(&mut m, &grads, 0).unwrap();
            let moved = before
                .iter()
                .zip(m.parameters())
                .map(|(b, (_, p))| (p - b).square().sum(Kind::Double).double_value(&[]))
                .sum::<f64>()
                .sqrt();
            assert!(
                (step.norm - expected).abs() < 1e-4 * expected,
                "{step:?} vs {expected}"
            );
            if cap == 0.0 {
                assert_eq!(step.scale, 1.0);
                assert!((moved - expected).abs() < 1e-3 * expected, "moved {moved}");
            } else {
                assert!(step.capped() && expected > cap);
                assert!((moved - cap).abs() < 1e-3 * cap, "moved {moved}, cap {cap}");
            }
        }
    }

    /// The learner's path, straight from a message's bytes, moves the parameters and the mean
    /// squares exactly as decoding into tensors first does, in both wire dtypes, with and
    /// without a cap.
    #[test]
    fn a_checked_message_is_applied_like_its_decoded_tensors() {
        use crate::codec::{check_gradients, decode_gradients, encode_gradients, GradientsMeta};
        tch::manual_seed(11);
        let cfg = ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete);
        let start = ActorCritic::new(&cfg, Device::Cpu);
        let grads = Gradients::zeros_like(&start);
        for (_, g) in grads.iter() {
            g.shallow_clone().copy_(&(g.randn_like() * 0.1));
        }
        let meta = GradientsMeta {
            model: start.id(),
            ..Default::default()
        };
        for dtype in [crate::Dtype::Bf16, crate::Dtype::F32] {
            let msg = encode_gradients(&grads, dtype, &meta);
            for cap in [0.0, 1e-3] {
                let config = RmsPropConfig {
                    max_update_norm: cap,
                    ..Default::default()
                };
                let (mut a, mut b) = (
                    ActorCritic::new(&cfg, Device::Cpu),
                    ActorCritic::new(&cfg, Device::Cpu),
                );
                a.copy_from(&start).unwrap();
                b.copy_from(&start).unwrap();
                let (mut oa, mut ob) = (RmsProp::new(&a, config.clone()), RmsProp::new(&b, config));
                let (mut sa, mut sb) = (UpdateStep::default(), UpdateStep::default());
                // Twice: the second step starts from non-zero mean squares.
                for _ in 0..2 {
                    let decoded = decode_gradients(&a, &msg).unwrap();
                    sa = oa.apply(&mut a, &decoded, 0).unwrap();
                    let checked = check_gradients(&b, &msg).unwrap();
                    sb = ob.apply_checked(&mut b, &checked, 0).unwrap();
                }
                assert_eq!(sa, sb, "{dtype:?}, cap {cap}");
                assert_eq!(sa.capped(), cap > 0.0, "{sa:?}");
                for ((n, pa), (_, pb)) in a.parameters().iter().zip(b.parameters()) {
                    assert!(pa.equal(pb), "{n} differs ({dtype:?}, cap {cap})");
                }
                for ((n, ma), (_, mb)) in oa.state().zip(ob.state()) {
                    assert!(ma.equal(mb), "mean square of {n} differs");
                }
                let moved = a.parameter("value.bias").unwrap();
                assert!(!moved.equal(start.parameter("value.bias").unwrap()));
            }
        }
    }

    /// A message checked against another network (same names, other shapes) is refused, not
    /// copied into tensors of the wrong size.
    #[test]
    fn a_message_checked_for_another_network_is_refused() {
        use crate::codec::{check_gradients, encode_gradients, GradientsMeta};
        let big = ActorCritic::new(
            &ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete),
            Device::Cpu,
        );
        let mut small_cfg = ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete);
        small_cfg.image_width = 32;
        small_cfg.image_height = 32;
        let mut small = ActorCritic::new(&small_cfg, Device::Cpu);
        let meta = GradientsMeta {
            model: big.id(),
            ..Default::default()
        };
        let msg = encode_gradients(&Gradients::zeros_like(&big), crate::Dtype::Bf16, &meta);
        let checked = check_gradients(&big, &msg).unwrap();
        let mut o = RmsProp::new(&small, RmsPropConfig::default());
        let before = small.parameter("value.bias").unwrap().copy();
        let err = o.apply_checked(&mut small, &checked, 0).unwrap_err();
        assert!(matches!(err, AgentError::Mismatch(_)), "{err}");
        assert!(small.parameter("value.bias").unwrap().equal(&before));
    }
}

//! Guided backpropagation (Springenberg et al. 2015, "Striving for Simplicity"): which pixels of
//! the input image push one policy output up, as the paper's Fig. 6 and Fig. 8 show them.
//!
//! The gradient of the output goes back layer by layer. Through the LSTM and the heads it is the
//! ordinary gradient (autograd). At each ReLU of the encoder (every convolution's and the fully
//! connected layer's) the guided rule lets a gradient through only where the ReLU's input was
//! positive on the forward pass *and* the gradient coming down is positive; through the max
//! pooling and the linear maps it is the ordinary gradient of that layer alone.
//!
//! [`guided_backprop`] runs this on an [`ActorCritic`] for one observation; the
//! network-independent part, [`guided_gradients`], works on any stack of [`Layer`]s.

use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use crate::error::AgentError;
use crate::model::{ActorCritic, HeadKind, LstmState, PolicyInput};

/// One block of an encoder: a linear map followed by a ReLU and, for a convolution with
/// `pool > 1`, a `pool x pool` max pooling of stride `pool`.
#[derive(Clone, Copy, Debug)]
pub enum Layer<'a> {
    Conv {
        conv: &'a nn::Conv2D,
        pool: i64,
    },
    /// Flattens its input (all but the batch dimension) first.
    Linear(&'a nn::Linear),
}

impl Layer<'_> {
    fn linear_part(&self, x: &Tensor) -> Tensor {
        match self {
            Layer::Conv { conv, .. } => conv.forward(x),
            Layer::Linear(fc) => fc.forward(&x.flatten(1, -1)),
        }
    }

    fn pool(&self, x: &Tensor) -> Tensor {
        match *self {
            Layer::Conv { pool, .. } if pool > 1 => {
                x.max_pool2d([pool, pool], [pool, pool], [0, 0], [1, 1], false)
            }
            _ => x.shallow_clone(),
        }
    }

    fn has_pool(&self) -> bool {
        matches!(*self, Layer::Conv { pool, .. } if pool > 1)
    }
}

/// How a gradient goes back through a ReLU.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReluRule {
    /// The ordinary gradient: through where the ReLU's input was positive.
    Plain,
    /// Guided backpropagation: through where the input was positive and the gradient is positive.
    Guided,
}

/// The result of [`guided_gradients`].
#[derive(Debug)]
pub struct Gradients {
    /// Gradient of the output with respect to the input, the input's shape.
    pub input: Tensor,
    /// For each layer, the gradient with respect to its ReLU's input (after the rule), bottom
    /// layer first.
    pub relu_inputs: Vec<Tensor>,
}

fn leaf(t: &Tensor) -> Tensor {
    t.detach().set_requires_grad(true)
}

/// Gradient of `grad_out . f(x)` with respect to `x`, on a graph holding only `f`.
fn vjp(x: &Tensor, grad_out: &Tensor, f: impl Fn(&Tensor) -> Tensor) -> Result<Tensor, AgentError> {
    let x = leaf(x);
    let y = f(&x);
    let dot = (y * grad_out).sum(Kind::Float);
    let mut grads = Tensor::f_run_backward(&[dot], &[&x], false, false)?;
    Ok(grads.remove(0))
}

/// Backpropagates the scalar `top(encoded)` through `layers` down to `input`, each ReLU by
/// `rule`, one layer's graph at a time. `top` maps the output of the last layer (after its ReLU
/// and pooling) to a scalar; it is differentiated with autograd.
pub fn guided_gradients(
    layers: &[Layer],
    input: &Tensor,
    rule: ReluRule,
    top: impl Fn(&Tensor) -> Result<Tensor, AgentError>,
) -> Result<Gradients, AgentError> {
    // Forward, keeping each layer's input and pre-ReLU activation (no graph kept).
    let mut inputs = Vec::with_capacity(layers.len());
    let mut pre_relu = Vec::with_capacity(layers.len());
    let mut x = input.detach();
    for layer in layers {
        let z = tch::no_grad(|| layer.linear_part(&x));
        let out = tch::no_grad(|| layer.pool(&z.relu()));
        inputs.push(x);
        pre_relu.push(z);
        x = out;
    }
    // d top / d encoded, with autograd through the rest of the network.
    let encoded = leaf(&x);
    let scalar = top(&encoded)?;
    if scalar.numel() != 1 {
        return Err(AgentError::Input(format!(
            "guided backpropagation needs a scalar output, got shape {:?}",
            scalar.size()
        )));
    }
    let mut grad =
        Tensor::f_run_backward(&[scalar.sum(Kind::Float)], &[&encoded], false, false)?.remove(0);
    let mut relu_inputs = Vec::with_capacity(layers.len());
    for (i, layer) in layers.iter().enumerate().rev() {
        let z = &pre_relu[i];
        let grad_relu_out = if layer.has_pool() {
            vjp(&z.relu(), &grad, |r| layer.pool(r))?
        } else {
            grad
        };
        let through = z.gt(0.0);
        let mask = match rule {
            ReluRule::Plain => through,
            ReluRule::Guided => through.logical_and(&grad_relu_out.gt(0.0)),
        };
        let grad_z = grad_relu_out * mask.to_kind(Kind::Float);
        grad = vjp(&inputs[i], &grad_z, |a| layer.linear_part(a))?;
        relu_inputs.push(grad_z);
    }
    relu_inputs.reverse();
    Ok(Gradients {
        input: grad,
        relu_inputs,
    })
}

/// Guided backpropagation of one policy output for one observation of an [`ActorCritic`].
#[derive(Clone, Debug, PartialEq)]
pub struct Saliency {
    pub width: usize,
    pub height: usize,
    /// Gradient with respect to the input image (in the network's `x / 255 - 0.5` units),
    /// height x width x 3, top row first (the layout of [`PolicyInput::image`]).
    pub gradient: Vec<f32>,
    /// The policy output explained: a class index (discrete head) or 0, the steering mean
    /// (continuous head).
    pub output: usize,
}

impl Saliency {
    /// Per pixel, the sum over the colour channels of the positive part of the gradient,
    /// height x width: what the picture of guided backpropagation shows.
    pub fn positive_map(&self) -> Vec<f32> {
        self.gradient
            .chunks_exact(3)
            .map(|rgb| rgb.iter().map(|g| g.max(0.0)).sum())
            .collect()
    }
}

/// Guided backpropagation of the policy output `output` (the logit of a class for the discrete
/// head; 0 to 3 for the continuous head's steering mean, gas mean, brake and hand brake logits)
/// for `observation` with the LSTM in `state`.
pub fn guided_backprop(
    model: &ActorCritic,
    observation: &PolicyInput,
    state: &LstmState,
    output: usize,
) -> Result<Saliency, AgentError> {
    let outputs = model.config().head.policy_outputs() as usize;
    if output >= outputs {
        let head = model.config().head;
        return Err(AgentError::Input(format!(
            "policy output {output} past the {outputs} outputs of the {head} head"
        )));
    }
    if model.impala.is_some() {
        // The layer-by-layer guided rule needs a chain of layers; a residual block's skip
        // connection adds a second path around its ReLUs.
        return Err(AgentError::Input(format!(
            "guided backpropagation works on the paper and mnih encoders, not on the {} encoder's residual blocks",
            model.config().encoder
        )));
    }
    let mut layers: Vec<Layer> = model
        .convs
        .iter()
        .map(|(conv, l)| Layer::Conv { conv, pool: l.pool })
        .collect();
    layers.push(Layer::Linear(&model.fc));
    let image = model.images_tensor(&[observation.image.as_slice()])?;
    let extras = model.extras_tensor(&[observation]);
    let device = model.device();
    let state = LstmState {
        h: state.h.detach().to_device(device),
        c: state.c.detach().to_device(device),
    };
    let grads = guided_gradients(&layers, &image, ReluRule::Guided, |features| {
        let input = Tensor::cat(&[features, &extras], 1);
        let next = model.lstm_step(&input, &state);
        let (policy, _) = model.heads(&next.h);
        Ok(policy.select(1, output as i64).sum(Kind::Float))
    })?;
    // [1, 3, H, W] -> H x W x 3.
    let hwc = grads
        .input
        .squeeze_dim(0)
        .permute([1, 2, 0])
        .contiguous()
        .to_device(Device::Cpu)
        .flatten(0, -1);
    let cfg = model.config();
    Ok(Saliency {
        width: cfg.image_width as usize,
        height: cfg.image_height as usize,
        gradient: Vec::<f32>::try_from(hwc)?,
        output,
    })
}

/// The policy output [`guided_backprop`] explains for an action of this head: the class for the
/// discrete head, the steering mean for the continuous one.
pub fn explained_output(head: HeadKind, class: u32) -> usize {
    match head {
        HeadKind::Discrete => class as usize,
        HeadKind::Continuous => 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{EncoderKind, ModelConfig};

    /// A two-convolution net (with a pooling) and a fully connected layer, on 1x3x12x12.
    struct Tiny {
        _vs: nn::VarStore,
        c1: nn::Conv2D,
        c2: nn::Conv2D,
        fc: nn::Linear,
        head: Tensor,
    }

    impl Tiny {
        fn new(positive: bool) -> Tiny {
            let vs = nn::VarStore::new(Device::Cpu);
            let root = vs.root();
            let c1 = nn::conv2d(&root / "c1", 3, 4, 3, Default::default());
            let c2 = nn::conv2d(&root / "c2", 4, 5, 2, Default::default());
            // 12 -> 10 -> pool 5 -> 4: 5 x 4 x 4 = 80.
            let fc = nn::linear(&root / "fc", 80, 16, Default::default());
            let head = root.randn("head", &[16], 0.0, 1.0);
            // A bias of 1 keeps some of the fully connected ReLUs open whatever the seed (with
            // PyTorch's initialisation all 16 can start closed, and every gradient is 0).
            tch::no_grad(|| {
                let _ = fc.bs.as_ref().expect("bias").shallow_clone().fill_(1.0);
            });
            if positive {
                tch::no_grad(|| {
                    for (_, mut p) in vs.variables() {
                        let _ = p.abs_().g_add_scalar_(0.01);
                    }
                });
            }
            Tiny {
                _vs: vs,
                c1,
                c2,
                fc,
                head,
            }
        }

        fn layers(&self) -> Vec<Layer<'_>> {
            vec![
                Layer::Conv {
                    conv: &self.c1,
                    pool: 2,
                },
                Layer::Conv {
                    conv: &self.c2,
                    pool: 1,
                },
                Layer::Linear(&self.fc),
            ]
        }

        fn top(&self, x: &Tensor) -> Result<Tensor, AgentError> {
            Ok((x * &self.head).sum(Kind::Float))
        }

        /// The ordinary gradient, with autograd over the whole net in one graph.
        fn plain_gradient(&self, input: &Tensor) -> Tensor {
            let x = leaf(input);
            let a = self.c1.forward(&x).relu();
            let a = a.max_pool2d([2, 2], [2, 2], [0, 0], [1, 1], false);
            let a = self.c2.forward(&a).relu();
            let a = self.fc.forward(&a.flatten(1, -1)).relu();
            let out = self.top(&a).unwrap();
            Tensor::run_backward(&[out], &[&x], false, false).remove(0)
        }
    }

    fn max_abs_diff(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    #[test]
    fn plain_rule_layer_by_layer_is_the_autograd_gradient() {
        tch::manual_seed(3);
        let net = Tiny::new(false);
        let input = Tensor::randn([1, 3, 12, 12], (Kind::Float, Device::Cpu));
        let g = guided_gradients(&net.layers(), &input, ReluRule::Plain, |x| net.top(x)).unwrap();
        let plain = net.plain_gradient(&input);
        assert_eq!(g.input.size(), input.size());
        assert!(plain.abs().max().double_value(&[]) > 0.0);
        assert!(max_abs_diff(&g.input, &plain) < 1e-5);
    }

    #[test]
    fn guided_equals_plain_when_every_relu_input_and_gradient_is_positive() {
        tch::manual_seed(4);
        let net = Tiny::new(true);
        let _ = tch::no_grad(|| net.head.shallow_clone().abs_());
        let input = Tensor::rand([1, 3, 12, 12], (Kind::Float, Device::Cpu));
        let g = guided_gradients(&net.layers(), &input, ReluRule::Guided, |x| net.top(x)).unwrap();
        let plain = net.plain_gradient(&input);
        // Non-negative everywhere (0 where the max pooling dropped a pixel's only paths).
        assert!(plain.min().double_value(&[]) >= 0.0);
        assert!(plain.max().double_value(&[]) > 0.0);
        assert!(max_abs_diff(&g.input, &plain) < 1e-5);
    }

    #[test]
    fn guided_gradients_are_positive_only_where_relus_passed_and_differ_from_plain() {
        tch::manual_seed(5);
        let net = Tiny::new(false);
        let input = Tensor::randn([1, 3, 12, 12], (Kind::Float, Device::Cpu));
        let g = guided_gradients(&net.layers(), &input, ReluRule::Guided, |x| net.top(x)).unwrap();
        let plain =
            guided_gradients(&net.layers(), &input, ReluRule::Plain, |x| net.top(x)).unwrap();
        // Recompute the pre-ReLU activations to check the masks.
        let z1 = net.c1.forward(&input);
        let a1 = z1.relu().max_pool2d([2, 2], [2, 2], [0, 0], [1, 1], false);
        let z2 = net.c2.forward(&a1);
        let z3 = net.fc.forward(&z2.relu().flatten(1, -1));
        for (grad, z) in g.relu_inputs.iter().zip([&z1, &z2, &z3]) {
            assert_eq!(grad.size(), z.size());
            assert!(
                grad.min().double_value(&[]) >= 0.0,
                "negative guided gradient"
            );
            let leaked = (grad * z.le(0.0).to_kind(Kind::Float))
                .abs()
                .sum(Kind::Float);
            assert_eq!(
                leaked.double_value(&[]),
                0.0,
                "gradient through a closed ReLU"
            );
        }
        // The plain rule lets negative gradients through, so the two differ.
        assert!(plain.relu_inputs[0].min().double_value(&[]) < 0.0);
        assert!(max_abs_diff(&g.input, &plain.input) > 1e-4);
        // With non-negative first-layer weights the input gradient is non-negative too.
        let _ = tch::no_grad(|| net.c1.ws.shallow_clone().abs_());
        let g = guided_gradients(&net.layers(), &input, ReluRule::Guided, |x| net.top(x)).unwrap();
        assert!(g.input.min().double_value(&[]) >= 0.0);
        assert!(g.input.max().double_value(&[]) > 0.0);
    }

    #[test]
    fn actor_critic_saliency_has_the_image_shape_and_checks_the_output() {
        tch::manual_seed(6);
        for head in [HeadKind::Discrete, HeadKind::Continuous] {
            let cfg = ModelConfig::new(EncoderKind::Mnih, head);
            let model = ActorCritic::new(&cfg, Device::Cpu);
            let obs = PolicyInput {
                image: (0..cfg.image_bytes())
                    .map(|i| (i * 7 % 253) as u8)
                    .collect(),
                speed_mps: 8.0,
                prev_action: None,
            };
            let state = model.initial_state();
            let s = guided_backprop(&model, &obs, &state, 1).unwrap();
            assert_eq!((s.width, s.height), (84, 84));
            assert_eq!(s.gradient.len(), cfg.image_bytes());
            assert!(s.gradient.iter().all(|g| g.is_finite()));
            let map = s.positive_map();
            assert_eq!(map.len(), 84 * 84);
            assert!(map.iter().all(|&m| m >= 0.0));
            assert!(map.iter().any(|&m| m > 0.0), "{head}: empty saliency");
            let outputs = head.policy_outputs() as usize;
            assert!(guided_backprop(&model, &obs, &state, outputs).is_err());
            // Nothing was accumulated into the parameters.
            assert!(model.parameters().iter().all(|(_, p)| !p.grad().defined()));
        }
    }
}

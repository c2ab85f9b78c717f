//! The IMPALA encoder's convolutions (Espeholt et al. 2018, the "deep" network, as Procgen uses
//! it): residual stacks, each a convolution, a 3x3 max pooling of stride 2 and two residual
//! blocks. Its sizes are [`IMPALA_STACKS`] and [`IMPALA_RESIDUAL_BLOCKS`].
//!
//! Parameter names are those of the PyTorch modules in `agent/tests/pytorch_reference.py`:
//! `stack1.conv.weight`, `stack1.res1.conv1.weight`, `stack1.res1.conv2.weight`,
//! `stack1.res2.conv1.weight`, ..., `stack3.res2.conv2.bias`.

use tch::nn::{self, Module};
use tch::Tensor;

use super::architecture::{IMPALA_RESIDUAL_BLOCKS, IMPALA_STACKS};

/// Kernel of every convolution and of the pooling; every convolution has padding 1, stride 1.
const KERNEL: i64 = 3;

/// Height or width after one stack: the convolution keeps it, the pooling (3x3, stride 2,
/// padding 1) halves it, rounding up (84 -> 42 -> 21 -> 11).
pub fn stack_output(side: i64) -> i64 {
    (side + 2 - KERNEL) / 2 + 1
}

/// `x + conv2(relu(conv1(relu(x))))`, channels kept.
#[derive(Debug)]
struct ResidualBlock {
    conv1: nn::Conv2D,
    conv2: nn::Conv2D,
}

impl ResidualBlock {
    fn new(path: nn::Path, channels: i64) -> Self {
        Self {
            conv1: same_conv(&path / "conv1", channels, channels),
            conv2: same_conv(&path / "conv2", channels, channels),
        }
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        x + self.conv2.forward(&self.conv1.forward(&x.relu()).relu())
    }
}

/// One stack: convolution, max pooling, residual blocks.
#[derive(Debug)]
struct Stack {
    conv: nn::Conv2D,
    blocks: Vec<ResidualBlock>,
}

/// A 3x3 convolution of stride 1 and padding 1 (the image size is kept).
fn same_conv(path: nn::Path, in_channels: i64, out_channels: i64) -> nn::Conv2D {
    let cfg = nn::ConvConfig {
        padding: 1,
        ..Default::default()
    };
    nn::conv2d(path, in_channels, out_channels, KERNEL, cfg)
}

/// The IMPALA encoder's convolutional part: `[N, 3, H, W]` -> `[N, 32, h, w]` (after the final
/// ReLU, before flattening).
#[derive(Debug)]
pub struct ImpalaConvs {
    stacks: Vec<Stack>,
}

impl ImpalaConvs {
    /// Creates the parameters under `root` (`stack1`, `stack2`, ...) with PyTorch's default
    /// initialisation.
    pub fn new(root: &nn::Path, in_channels: i64) -> Self {
        let mut stacks = Vec::with_capacity(IMPALA_STACKS.len());
        let mut channels = in_channels;
        for (i, &out) in IMPALA_STACKS.iter().enumerate() {
            let path = root / format!("stack{}", i + 1);
            let blocks = (0..IMPALA_RESIDUAL_BLOCKS)
                .map(|b| ResidualBlock::new(&path / format!("res{}", b + 1), out))
                .collect();
            stacks.push(Stack {
                conv: same_conv(&path / "conv", channels, out),
                blocks,
            });
            channels = out;
        }
        Self { stacks }
    }

    pub fn forward(&self, images: &Tensor) -> Tensor {
        let mut x = images.shallow_clone();
        for stack in &self.stacks {
            x = stack
                .conv
                .forward(&x)
                .max_pool2d([KERNEL, KERNEL], [2, 2], [1, 1], [1, 1], false);
            for block in &stack.blocks {
                x = block.forward(&x);
            }
        }
        x.relu()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn shapes_and_names() {
        assert_eq!(
            [84, 42, 21].map(stack_output),
            [42, 21, 11],
            "84 -> 42 -> 21 -> 11"
        );
        let vs = nn::VarStore::new(Device::Cpu);
        let convs = ImpalaConvs::new(&vs.root(), 3);
        let out = convs.forward(&Tensor::zeros([2, 3, 84, 84], (Kind::Float, Device::Cpu)));
        assert_eq!(out.size(), [2, 32, 11, 11]);
        let mut names: Vec<String> = vs.variables().into_keys().collect();
        names.sort();
        assert_eq!(names.len(), 3 * (1 + 2 * IMPALA_RESIDUAL_BLOCKS) * 2);
        assert!(names.contains(&"stack1.conv.weight".to_string()));
        assert!(names.contains(&"stack3.res2.conv2.bias".to_string()));
    }
}

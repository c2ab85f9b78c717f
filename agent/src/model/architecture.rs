//! The layers of the two state encoders and the two policy heads, and their names.
//!
//! All layer sizes are in this file's constants ([`PAPER_CONVS`], [`MNIH_CONVS`],
//! [`IMPALA_STACKS`], [`IMPALA_RESIDUAL_BLOCKS`], [`FC_SIZE`]); `docs/agent.md` gives the
//! reasoning. The IMPALA encoder's layers are built in `impala.rs`.

use strum::VariantNames;

use crate::actions::NUM_CLASSES;
use crate::error::AgentError;

/// One convolution of an encoder, followed by a ReLU and, when `pool > 1`, a `pool x pool` max
/// pooling of stride `pool`. No padding.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvLayer {
    pub out_channels: i64,
    pub kernel: i64,
    pub stride: i64,
    pub pool: i64,
}

/// The paper's encoder (Jaritz et al. 2018, after Kempka et al.'s ViZDoom network): dense filtering
/// (stride 1), each convolution followed by 2x2 max pooling. On 84x84: 78 -> 39, 35 -> 17,
/// 14 -> 7, so 64 x 7 x 7 = 3136 features into the fully connected layer.
pub const PAPER_CONVS: [ConvLayer; 3] = [
    ConvLayer {
        out_channels: 32,
        kernel: 7,
        stride: 1,
        pool: 2,
    },
    ConvLayer {
        out_channels: 32,
        kernel: 5,
        stride: 1,
        pool: 2,
    },
    ConvLayer {
        out_channels: 64,
        kernel: 4,
        stride: 1,
        pool: 2,
    },
];

/// Mnih et al. 2016's encoder: 16@8x8 stride 4, 32@4x4 stride 2, no pooling. On 84x84: 20, 9,
/// so 32 x 9 x 9 = 2592 features.
pub const MNIH_CONVS: [ConvLayer; 2] = [
    ConvLayer {
        out_channels: 16,
        kernel: 8,
        stride: 4,
        pool: 1,
    },
    ConvLayer {
        out_channels: 32,
        kernel: 4,
        stride: 2,
        pool: 1,
    },
];

/// Output channels of the IMPALA encoder's three stacks (Espeholt et al. 2018's "deep" network,
/// as in Procgen, Cobbe et al. 2019). Each stack: a 3x3 convolution (stride 1, padding 1), a 3x3
/// max pooling of stride 2 (padding 1), then [`IMPALA_RESIDUAL_BLOCKS`] residual blocks. On
/// 84x84: 42, 21, 11, so 32 x 11 x 11 = 3872 features.
pub const IMPALA_STACKS: [i64; 3] = [16, 32, 32];

/// Residual blocks per IMPALA stack, each `x + conv(relu(conv(relu(x))))` with 3x3 convolutions.
pub const IMPALA_RESIDUAL_BLOCKS: usize = 2;

/// Width of the fully connected layer after the convolutions (every encoder).
pub const FC_SIZE: i64 = 256;

/// Scale of the policy head's initial weights (PyTorch's default initialisation times this), so
/// that the initial policy is close to uniform.
pub const POLICY_INIT_SCALE: f64 = 0.01;

/// Which state encoder. Its name (`paper`, `mnih`, `impala`) is the same in configs, on the command line
/// and in model ids.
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
#[serde(rename_all = "lowercase")]
#[strum(
    serialize_all = "lowercase",
    parse_err_ty = AgentError,
    parse_err_fn = EncoderKind::unknown
)]
pub enum EncoderKind {
    /// The paper's: three dense (stride 1) convolutions with max pooling ([`PAPER_CONVS`]).
    #[default]
    Paper,
    /// Mnih et al. 2016's ([`MNIH_CONVS`]).
    Mnih,
    /// Espeholt et al. 2018's residual network, Procgen's choice for generalising to unseen
    /// levels ([`IMPALA_STACKS`]).
    Impala,
}

impl EncoderKind {
    pub fn name(self) -> &'static str {
        self.into()
    }

    fn unknown(name: &str) -> AgentError {
        AgentError::UnknownName {
            what: "encoder",
            value: name.to_string(),
            expected: Self::VARIANTS,
        }
    }

    /// The plain convolutions of the paper's and Mnih's encoders; empty for the IMPALA encoder,
    /// whose residual stacks are not a chain of [`ConvLayer`]s.
    pub fn conv_layers(self) -> &'static [ConvLayer] {
        match self {
            EncoderKind::Paper => &PAPER_CONVS,
            EncoderKind::Mnih => &MNIH_CONVS,
            EncoderKind::Impala => &[],
        }
    }
}

/// Which policy head (`discrete`, `continuous`).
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
#[serde(rename_all = "lowercase")]
#[strum(
    serialize_all = "lowercase",
    parse_err_ty = AgentError,
    parse_err_fn = HeadKind::unknown
)]
pub enum HeadKind {
    /// Softmax over the 32 control classes.
    #[default]
    Discrete,
    /// Steering and gas from squashed Gaussians (tanh and sigmoid of a normal sample with a
    /// learned, state-independent standard deviation), brake and hand brake from Bernoullis.
    Continuous,
}

impl HeadKind {
    pub fn name(self) -> &'static str {
        self.into()
    }

    fn unknown(name: &str) -> AgentError {
        AgentError::UnknownName {
            what: "head",
            value: name.to_string(),
            expected: Self::VARIANTS,
        }
    }

    /// Outputs of the policy layer: 32 logits, or (steering mean, gas mean, brake logit,
    /// hand brake logit).
    pub fn policy_outputs(self) -> i64 {
        match self {
            HeadKind::Discrete => NUM_CLASSES as i64,
            HeadKind::Continuous => 4,
        }
    }

    /// Width of the previous-action input of the LSTM.
    pub fn action_inputs(self) -> i64 {
        match self {
            HeadKind::Discrete => NUM_CLASSES as i64,
            HeadKind::Continuous => 4,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_and_print_the_same() {
        for kind in [EncoderKind::Paper, EncoderKind::Mnih, EncoderKind::Impala] {
            assert_eq!(kind.name().parse::<EncoderKind>().unwrap(), kind);
            assert_eq!(kind.to_string(), kind.name());
        }
        for kind in [HeadKind::Discrete, HeadKind::Continuous] {
            assert_eq!(kind.name().parse::<HeadKind>().unwrap(), kind);
        }
        assert_eq!(EncoderKind::Paper.name(), "paper");
        assert_eq!(HeadKind::Continuous.name(), "continuous");
        let err = "lstm".parse::<EncoderKind>().unwrap_err();
        assert_eq!(
            err.to_string(),
            r#"unknown encoder "lstm" (expected one of paper, mnih, impala)"#
        );
        assert!("Discrete".parse::<HeadKind>().is_err());
    }
}

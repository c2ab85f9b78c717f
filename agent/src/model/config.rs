//! What network to build ([`ModelConfig`]) and the id that names it on the bus.

use super::architecture::{EncoderKind, HeadKind, FC_SIZE, IMPALA_STACKS};
use super::impala;
use crate::error::AgentError;

/// What network to build. The id ([`ModelConfig::id`]) goes into every bus message.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
// Unknown keys are errors: a typo in a config file (`gama`) must not train with the default.
#[serde(default, deny_unknown_fields)]
pub struct ModelConfig {
    pub encoder: EncoderKind,
    pub head: HeadKind,
    pub image_width: i64,
    pub image_height: i64,
    pub lstm_size: i64,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            encoder: EncoderKind::Paper,
            head: HeadKind::Discrete,
            image_width: 84,
            image_height: 84,
            lstm_size: 256,
        }
    }
}

impl ModelConfig {
    pub fn new(encoder: EncoderKind, head: HeadKind) -> Self {
        Self {
            encoder,
            head,
            ..Self::default()
        }
    }

    /// `"<encoder>/<head>"`, plus `"/<w>x<h>/lstm<n>"` when the image size or LSTM size are not
    /// the defaults: two networks with the same id have the same parameters.
    pub fn id(&self) -> String {
        let mut id = format!("{}/{}", self.encoder, self.head);
        let d = Self::default();
        if (self.image_width, self.image_height, self.lstm_size)
            != (d.image_width, d.image_height, d.lstm_size)
        {
            id.push_str(&format!(
                "/{}x{}/lstm{}",
                self.image_width, self.image_height, self.lstm_size
            ));
        }
        id
    }

    /// Bytes of one RGB8 image.
    pub fn image_bytes(&self) -> usize {
        (self.image_width * self.image_height * 3) as usize
    }

    /// (channels, height, width) after the convolutions, or an error when the image is too small.
    pub fn conv_output(&self) -> Result<(i64, i64, i64), AgentError> {
        let (mut c, mut h, mut w) = (3, self.image_height, self.image_width);
        if self.encoder == EncoderKind::Impala {
            // Every stack keeps the size in its convolutions and halves it in its pooling.
            for _ in IMPALA_STACKS {
                (h, w) = (impala::stack_output(h), impala::stack_output(w));
            }
            return Ok((IMPALA_STACKS[IMPALA_STACKS.len() - 1], h, w));
        }
        for (i, l) in self.encoder.conv_layers().iter().enumerate() {
            // Checked before dividing: integer division truncates toward zero, so a map one
            // pixel narrower than the kernel would otherwise pass as one pixel wide.
            let fits = h >= l.kernel && w >= l.kernel;
            h = (h - l.kernel) / l.stride + 1;
            w = (w - l.kernel) / l.stride + 1;
            if l.pool > 1 {
                h /= l.pool;
                w /= l.pool;
            }
            c = l.out_channels;
            if !fits || h < 1 || w < 1 {
                return Err(AgentError::Input(format!(
                    "image {}x{} too small for the {} encoder (nothing left after conv{})",
                    self.image_width,
                    self.image_height,
                    self.encoder,
                    i + 1
                )));
            }
        }
        Ok((c, h, w))
    }

    /// Width of the LSTM input: FC features, speed, previous action.
    pub fn lstm_input(&self) -> i64 {
        FC_SIZE + 1 + self.head.action_inputs()
    }

    pub fn validate(&self) -> Result<(), AgentError> {
        if self.lstm_size < 1 {
            return Err(AgentError::Input(format!(
                "lstm_size {} < 1",
                self.lstm_size
            )));
        }
        self.conv_output().map(|_| ())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_and_json() {
        assert_eq!(ModelConfig::default().id(), "paper/discrete");
        assert_eq!(
            ModelConfig::new(EncoderKind::Mnih, HeadKind::Continuous).id(),
            "mnih/continuous"
        );
        let small = ModelConfig {
            image_width: 64,
            lstm_size: 32,
            ..Default::default()
        };
        assert_eq!(small.id(), "paper/discrete/64x84/lstm32");
        let back: ModelConfig = serde_json::from_str(r#"{"encoder":"mnih"}"#).unwrap();
        assert_eq!(
            back,
            ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete)
        );
    }

    #[test]
    fn sizes() {
        assert_eq!(ModelConfig::default().conv_output().unwrap(), (64, 7, 7));
        let mnih = ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete);
        assert_eq!(mnih.conv_output().unwrap(), (32, 9, 9));
        let impala = ModelConfig::new(EncoderKind::Impala, HeadKind::Discrete);
        assert_eq!(impala.conv_output().unwrap(), (32, 11, 11));
        assert_eq!(impala.id(), "impala/discrete");
        let tiny = ModelConfig {
            image_width: 20,
            image_height: 20,
            ..Default::default()
        };
        assert!(tiny.validate().is_err());
        // 16 px: conv1 leaves 3x3, one short of conv2's 4x4 kernel, which (3 - 4) / 2 + 1
        // would have passed as 1x1 and libtorch refused at the first forward pass.
        let sixteen = ModelConfig {
            image_width: 16,
            image_height: 16,
            ..Default::default()
        };
        let err = sixteen.validate().unwrap_err().to_string();
        assert!(
            err.contains("16x16 too small") && err.contains("conv2"),
            "{err}"
        );
    }
}

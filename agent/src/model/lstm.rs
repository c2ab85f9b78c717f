//! The LSTM's recurrent state and parameters (PyTorch's `nn.LSTMCell` layout, gates in the order
//! i, f, g, o).

use tch::{Device, Kind, Tensor};

use crate::error::AgentError;

/// The LSTM's hidden and cell state, each `[N, lstm_size]` with one row per game (N = 1 for one
/// game), carried across the rollouts of one episode (reset to [`ActorCritic::initial_state`](super::ActorCritic::initial_state) when an episode starts). Never part of a
/// graph: [`compute_gradients`](crate::a3c::compute_gradients) returns a detached copy.
#[derive(Debug)]
pub struct LstmState {
    pub h: Tensor,
    pub c: Tensor,
}

impl Clone for LstmState {
    fn clone(&self) -> Self {
        Self {
            h: self.h.detach().copy(),
            c: self.c.detach().copy(),
        }
    }
}

impl LstmState {
    pub fn zeros(lstm_size: i64, device: Device) -> Self {
        let z = || Tensor::zeros([1, lstm_size], (Kind::Float, device));
        Self { h: z(), c: z() }
    }

    /// A copy detached from any graph.
    pub fn detached(&self) -> Self {
        self.clone()
    }

    /// The states of several games as one batch, rows in the order given.
    pub fn cat(states: &[&LstmState]) -> Self {
        let h: Vec<&Tensor> = states.iter().map(|s| &s.h).collect();
        let c: Vec<&Tensor> = states.iter().map(|s| &s.c).collect();
        Self {
            h: Tensor::cat(&h, 0),
            c: Tensor::cat(&c, 0),
        }
    }

    /// Row `i` of a batch: one game's state, `[1, lstm_size]`, detached.
    pub fn row(&self, i: usize) -> Self {
        let pick = |t: &Tensor| t.detach().narrow(0, i as i64, 1).copy();
        Self {
            h: pick(&self.h),
            c: pick(&self.c),
        }
    }

    /// Number of games (rows).
    pub fn batch_size(&self) -> usize {
        self.h.size().first().copied().unwrap_or(0) as usize
    }

    /// (h, c) as plain vectors (to move the state between threads or save it).
    pub fn to_vecs(&self) -> (Vec<f32>, Vec<f32>) {
        let v = |t: &Tensor| Vec::<f32>::try_from(t.detach().to_device(Device::Cpu).flatten(0, -1));
        (
            v(&self.h).unwrap_or_default(),
            v(&self.c).unwrap_or_default(),
        )
    }

    pub fn from_vecs(h: &[f32], c: &[f32], device: Device) -> Result<Self, AgentError> {
        if h.len() != c.len() || h.is_empty() {
            return Err(AgentError::Input(format!(
                "LSTM state of {} and {} values",
                h.len(),
                c.len()
            )));
        }
        let t = |v: &[f32]| {
            Tensor::from_slice(v)
                .reshape([1, v.len() as i64])
                .to_device(device)
        };
        Ok(Self { h: t(h), c: t(c) })
    }

    pub(super) fn to(&self, device: Device) -> Self {
        Self {
            h: self.h.to_device(device),
            c: self.c.to_device(device),
        }
    }
}

/// The LSTM's parameters, named as PyTorch's `nn.LSTMCell` names them.
pub(super) struct Lstm {
    pub(super) weight_ih: Tensor,
    pub(super) weight_hh: Tensor,
    pub(super) bias_ih: Tensor,
    pub(super) bias_hh: Tensor,
}

impl Lstm {
    /// One step (PyTorch's LSTMCell, gates in the order i, f, g, o).
    pub(super) fn step(&self, input: &Tensor, state: &LstmState) -> LstmState {
        let (h, c) = input.lstm_cell(
            &[&state.h, &state.c],
            &self.weight_ih,
            &self.weight_hh,
            Some(&self.bias_ih),
            Some(&self.bias_hh),
        );
        LstmState { h, c }
    }

    /// Consecutive steps `[T, G, input]` of G games from `state` (`[G, hidden]`) in one call:
    /// libtorch computes the input projection of all steps in one matrix product, then steps the
    /// recurrence. Returns the outputs `[T, G, hidden]` and the state after the last step.
    pub(super) fn sequence(&self, inputs: &Tensor, state: &LstmState) -> (Tensor, LstmState) {
        let params = [
            &self.weight_ih,
            &self.weight_hh,
            &self.bias_ih,
            &self.bias_hh,
        ];
        let (out, h, c) = inputs.lstm(
            &[&state.h.unsqueeze(0), &state.c.unsqueeze(0)],
            &params,
            true,
            1,
            0.0,
            false,
            false,
            false,
        );
        (
            out,
            LstmState {
                h: h.squeeze_dim(0),
                c: c.squeeze_dim(0),
            },
        )
    }
}

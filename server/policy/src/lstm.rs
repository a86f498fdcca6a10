//! A single-layer LSTM with the four gates fused into one matrix each for the input and the
//! recurrence, and a per-step reset mask, so that one sequence may cross episode ends.
//!
//! burn's own `Lstm` runs a whole `[batch, seq, in]` sequence with no reset, and computes eight
//! small matrix products per step; here the input projection of every step is one product, and
//! each step adds one `[batch, h] x [h, 4h]` product. Gate order: input, forget, cell, output.
//! Initialisation per CleanRL's LSTM details: orthogonal weights per gate block, zero biases.

use burn::module::{Module, Param};
use burn::nn::{Initializer, Linear};
use burn::tensor::activation::{sigmoid, tanh};
use burn::tensor::{Device, Tensor};

/// Hidden and cell state, each `[batch, hidden]`.
#[derive(Clone, Debug)]
pub struct LstmState {
    /// Hidden state h.
    pub hidden: Tensor<2>,
    /// Cell state c.
    pub cell: Tensor<2>,
}

impl LstmState {
    /// All zeros (the state at an episode's start).
    pub fn zeros(batch: usize, hidden: usize, device: &Device) -> Self {
        Self {
            hidden: Tensor::zeros([batch, hidden], device),
            cell: Tensor::zeros([batch, hidden], device),
        }
    }

    /// Cut from the autodiff graph.
    pub fn detach(self) -> Self {
        Self {
            hidden: self.hidden.detach(),
            cell: self.cell.detach(),
        }
    }
}

/// The recurrent layer.
#[derive(Module, Debug)]
pub struct FusedLstm {
    /// Input to the four gates, `[in, 4h]`, with bias.
    pub input: Linear,
    /// Hidden state to the four gates, `[h, 4h]`, without bias.
    pub recurrent: Linear,
    /// Hidden size h.
    pub hidden: usize,
}

/// A `[rows, 4 * cols]` weight made of four orthogonal blocks.
fn gate_blocks(rows: usize, cols: usize, device: &Device) -> Param<Tensor<2>> {
    let blocks: Vec<Tensor<2>> = (0..4)
        .map(|_| {
            Initializer::Orthogonal { gain: 1.0 }
                .init::<2, _>([rows, cols], device)
                .into_value()
        })
        .collect();
    Param::from_tensor(Tensor::cat(blocks, 1).detach())
}

impl FusedLstm {
    /// An LSTM from `d_input` to `hidden`.
    pub fn new(d_input: usize, hidden: usize, device: &Device) -> Self {
        let input = Linear {
            weight: gate_blocks(d_input, hidden, device),
            bias: Some(Initializer::Zeros.init([4 * hidden], device)),
        };
        let recurrent = Linear {
            weight: gate_blocks(hidden, hidden, device),
            bias: None,
        };
        Self {
            input,
            recurrent,
            hidden,
        }
    }

    /// Runs the sequence; `starts[b, t] = 1` zeroes the state before step t (an episode begins).
    ///
    /// # Shapes
    /// - x: `[batch, seq, in]`
    /// - starts: `[batch, seq]`
    /// - output: `[batch, seq, hidden]`, and the state after the last step
    pub fn forward(
        &self,
        x: Tensor<3>,
        starts: Tensor<2>,
        state: LstmState,
    ) -> (Tensor<3>, LstmState) {
        let [batch, seq, _] = x.dims();
        let h = self.hidden;
        let projected = self.input.forward(x); // [batch, seq, 4h]
        let keep = starts.neg().add_scalar(1.0); // [batch, seq]
        let LstmState {
            mut hidden,
            mut cell,
        } = state;
        let mut outputs = Vec::with_capacity(seq);
        for t in 0..seq {
            let k = keep.clone().narrow(1, t, 1); // [batch, 1]
            hidden = hidden.mul(k.clone());
            cell = cell.mul(k);
            let gates = projected
                .clone()
                .narrow(1, t, 1)
                .reshape([batch, 4 * h])
                .add(self.recurrent.forward(hidden));
            let i = sigmoid(gates.clone().narrow(1, 0, h));
            let f = sigmoid(gates.clone().narrow(1, h, h));
            let g = tanh(gates.clone().narrow(1, 2 * h, h));
            let o = sigmoid(gates.narrow(1, 3 * h, h));
            cell = f.mul(cell).add(i.mul(g));
            hidden = o.mul(tanh(cell.clone()));
            outputs.push(hidden.clone());
        }
        (Tensor::stack(outputs, 1), LstmState { hidden, cell })
    }
}

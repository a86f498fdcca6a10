//! The fused training pass: the concept policy network's forward pass in training mode and its
//! backward pass, written out by hand on flat `f32` buffers, for the PPO update on the CPU.
//!
//! Why: on burn's flex backend one minibatch update (32 sequences x 50 steps) spent most of its
//! time outside arithmetic: a graph of about 1,500 small tensor operations, each allocating,
//! copying and recording its backward step (profile in the README's speed section). Here the same
//! network (model.rs: FC, FC, the fused LSTM of lstm.rs with episode resets, the bottleneck,
//! IterNorm of iternorm.rs in training mode, the group softmax, the two heads; paper Section 4.2,
//! appendix D) is a fixed sequence of large matrix products (the `gemm` crate, as flex uses) and
//! vectorised loops, like cuDNN's fused LSTM. Its gradients equal burn's autodiff gradients of the
//! same loss to rounding; `tests/fused_gradients.rs` checks every parameter.
//!
//! Threads: the minibatch's sequences are split into `parts` contiguous groups, each run on its
//! own thread, with IterNorm's batch statistics (which couple all rows) taken between the phases.
//! Each part sums its own parameter gradients and the parts are added in order, so a result
//! depends on the number of parts, never on scheduling.
//!
//! burn stays the reference: inference, checkpoints, Adam and the GPU path all use the burn
//! module, and [`Params::from_net`] / [`Params::gradients`] move values between the two.

mod mat;

use crate::model::{ConceptPolicy, Head, PolicyNet};
use burn::module::Param;
use burn::nn::Linear;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use intervene_sim::Action;
use mat::{m, m_strided, matmul, matmul_strided};

/// One head's parameters (FC, FC, output), weights row-major `[in, out]` as burn stores them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct HeadParams {
    /// `[d, h]`
    pub w1: Vec<f32>,
    /// `[h]`
    pub b1: Vec<f32>,
    /// `[h, h]`
    pub w2: Vec<f32>,
    /// `[h]`
    pub b2: Vec<f32>,
    /// `[h, out]`
    pub w3: Vec<f32>,
    /// `[out]`
    pub b3: Vec<f32>,
}

/// Every trainable parameter of a [`PolicyNet`] as flat vectors; also their gradients.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Params {
    /// `[obs, h]`
    pub fc1_w: Vec<f32>,
    /// `[h]`
    pub fc1_b: Vec<f32>,
    /// `[h, h]`
    pub fc2_w: Vec<f32>,
    /// `[h]`
    pub fc2_b: Vec<f32>,
    /// LSTM input to gates, `[h, 4h]`.
    pub lstm_wi: Vec<f32>,
    /// `[4h]`
    pub lstm_bi: Vec<f32>,
    /// LSTM hidden state to gates, `[h, 4h]`.
    pub lstm_wr: Vec<f32>,
    /// Concept and residual layer, `[h, d]`.
    pub bottleneck_w: Vec<f32>,
    /// `[d]`
    pub bottleneck_b: Vec<f32>,
    /// IterNorm scale, `[d]`.
    pub gamma: Vec<f32>,
    /// IterNorm shift, `[d]`.
    pub beta: Vec<f32>,
    /// The policy head.
    pub policy: HeadParams,
    /// The value head.
    pub value: HeadParams,
}

fn values<const D: usize>(p: &Param<Tensor<D>>) -> Vec<f32> {
    p.val()
        .into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .expect("an f32 parameter")
}

fn linear_values(l: &Linear) -> (Vec<f32>, Vec<f32>) {
    let bias = l.bias.as_ref().expect("the fused pass needs a bias here");
    (values(&l.weight), values(bias))
}

fn head_values(head: &Head) -> HeadParams {
    let (w1, b1) = linear_values(&head.l1);
    let (w2, b2) = linear_values(&head.l2);
    let (w3, b3) = linear_values(&head.out);
    HeadParams {
        w1,
        b1,
        w2,
        b2,
        w3,
        b3,
    }
}

impl HeadParams {
    fn slices(&self) -> [&Vec<f32>; 6] {
        [&self.w1, &self.b1, &self.w2, &self.b2, &self.w3, &self.b3]
    }
    fn slices_mut(&mut self) -> [&mut Vec<f32>; 6] {
        [
            &mut self.w1,
            &mut self.b1,
            &mut self.w2,
            &mut self.b2,
            &mut self.w3,
            &mut self.b3,
        ]
    }
}

impl Params {
    /// The parameters of `net`.
    pub fn from_net(net: &PolicyNet) -> Self {
        let (fc1_w, fc1_b) = linear_values(&net.fc1);
        let (fc2_w, fc2_b) = linear_values(&net.fc2);
        let (lstm_wi, lstm_bi) = linear_values(&net.lstm.input);
        let (bottleneck_w, bottleneck_b) = linear_values(&net.bottleneck);
        Self {
            fc1_w,
            fc1_b,
            fc2_w,
            fc2_b,
            lstm_wi,
            lstm_bi,
            lstm_wr: values(&net.lstm.recurrent.weight),
            bottleneck_w,
            bottleneck_b,
            gamma: values(&net.norm.gamma),
            beta: values(&net.norm.beta),
            policy: head_values(&net.policy),
            value: head_values(&net.value),
        }
    }

    /// All vectors, in a fixed order.
    pub fn slices(&self) -> Vec<&Vec<f32>> {
        let mut out = vec![
            &self.fc1_w,
            &self.fc1_b,
            &self.fc2_w,
            &self.fc2_b,
            &self.lstm_wi,
            &self.lstm_bi,
            &self.lstm_wr,
            &self.bottleneck_w,
            &self.bottleneck_b,
            &self.gamma,
            &self.beta,
        ];
        out.extend(self.policy.slices());
        out.extend(self.value.slices());
        out
    }

    fn slices_mut(&mut self) -> Vec<&mut Vec<f32>> {
        let mut out = vec![
            &mut self.fc1_w,
            &mut self.fc1_b,
            &mut self.fc2_w,
            &mut self.fc2_b,
            &mut self.lstm_wi,
            &mut self.lstm_bi,
            &mut self.lstm_wr,
            &mut self.bottleneck_w,
            &mut self.bottleneck_b,
            &mut self.gamma,
            &mut self.beta,
        ];
        out.extend(self.policy.slices_mut());
        out.extend(self.value.slices_mut());
        out
    }

    /// The same shapes, all zero.
    pub fn zeros_like(&self) -> Self {
        let mut z = self.clone();
        for v in z.slices_mut() {
            v.fill(0.0);
        }
        z
    }

    /// Adds `other` elementwise.
    pub fn add(&mut self, other: &Params) {
        for (a, b) in self.slices_mut().into_iter().zip(other.slices()) {
            for (x, y) in a.iter_mut().zip(b) {
                *x += y;
            }
        }
    }

    /// The sum of squares of every value (in f64).
    pub fn squared_norm(&self) -> f64 {
        self.slices()
            .iter()
            .flat_map(|v| v.iter())
            .map(|&x| (x as f64) * (x as f64))
            .sum()
    }

    /// Multiplies every value by `factor`.
    pub fn scale(&mut self, factor: f32) {
        for v in self.slices_mut() {
            v.iter_mut().for_each(|x| *x *= factor);
        }
    }

    /// Reads burn gradients of `net`'s parameters (absent ones as zeros) into the same layout.
    pub fn from_gradients(grads: &GradientsParams, net: &PolicyNet) -> Self {
        let like = Self::from_net(net);
        let mut out = like.zeros_like();
        let read2 = |p: &Param<Tensor<2>>, into: &mut Vec<f32>| {
            if let Some(g) = grads.get::<2>(p.id) {
                *into = g
                    .into_data()
                    .convert::<f32>()
                    .try_to_vec::<f32>()
                    .expect("f32");
            }
        };
        read2(&net.fc1.weight, &mut out.fc1_w);
        read2(&net.fc2.weight, &mut out.fc2_w);
        read2(&net.lstm.input.weight, &mut out.lstm_wi);
        read2(&net.lstm.recurrent.weight, &mut out.lstm_wr);
        read2(&net.bottleneck.weight, &mut out.bottleneck_w);
        for (head, g) in [(&net.policy, &mut out.policy), (&net.value, &mut out.value)] {
            read2(&head.l1.weight, &mut g.w1);
            read2(&head.l2.weight, &mut g.w2);
            read2(&head.out.weight, &mut g.w3);
        }
        let read1 = |p: &Param<Tensor<1>>, into: &mut Vec<f32>| {
            if let Some(g) = grads.get::<1>(p.id) {
                *into = g
                    .into_data()
                    .convert::<f32>()
                    .try_to_vec::<f32>()
                    .expect("f32");
            }
        };
        let bias = |l: &Linear| l.bias.clone().expect("bias");
        read1(&bias(&net.fc1), &mut out.fc1_b);
        read1(&bias(&net.fc2), &mut out.fc2_b);
        read1(&bias(&net.lstm.input), &mut out.lstm_bi);
        read1(&bias(&net.bottleneck), &mut out.bottleneck_b);
        read1(&net.norm.gamma, &mut out.gamma);
        read1(&net.norm.beta, &mut out.beta);
        for (head, g) in [(&net.policy, &mut out.policy), (&net.value, &mut out.value)] {
            read1(&bias(&head.l1), &mut g.b1);
            read1(&bias(&head.l2), &mut g.b2);
            read1(&bias(&head.out), &mut g.b3);
        }
        out
    }

    /// The names of [`Params::slices`]' vectors, in order.
    pub const NAMES: [&'static str; 23] = [
        "fc1.weight",
        "fc1.bias",
        "fc2.weight",
        "fc2.bias",
        "lstm.input.weight",
        "lstm.input.bias",
        "lstm.recurrent.weight",
        "bottleneck.weight",
        "bottleneck.bias",
        "norm.gamma",
        "norm.beta",
        "policy.l1.weight",
        "policy.l1.bias",
        "policy.l2.weight",
        "policy.l2.bias",
        "policy.out.weight",
        "policy.out.bias",
        "value.l1.weight",
        "value.l1.bias",
        "value.l2.weight",
        "value.l2.bias",
        "value.out.weight",
        "value.out.bias",
    ];

    /// These values as burn gradients of `net`'s parameters, on `device` (the inner, non-autodiff
    /// device), for burn's optimisers.
    pub fn gradients(&self, net: &PolicyNet, device: &Device) -> GradientsParams {
        let mut grads = GradientsParams::new();
        let mut put2 = |p: &Param<Tensor<2>>, v: &[f32]| {
            let dims = p.val().dims();
            grads.register(
                p.id,
                Tensor::<2>::from_data(TensorData::new(v.to_vec(), dims), device),
            );
        };
        put2(&net.fc1.weight, &self.fc1_w);
        put2(&net.fc2.weight, &self.fc2_w);
        put2(&net.lstm.input.weight, &self.lstm_wi);
        put2(&net.lstm.recurrent.weight, &self.lstm_wr);
        put2(&net.bottleneck.weight, &self.bottleneck_w);
        let heads = [(&net.policy, &self.policy), (&net.value, &self.value)];
        for (head, g) in heads {
            put2(&head.l1.weight, &g.w1);
            put2(&head.l2.weight, &g.w2);
            put2(&head.out.weight, &g.w3);
        }
        let mut put1 = |p: &Param<Tensor<1>>, v: &[f32]| {
            grads.register(
                p.id,
                Tensor::<1>::from_data(TensorData::new(v.to_vec(), [v.len()]), device),
            );
        };
        let bias = |l: &Linear| l.bias.clone().expect("bias");
        put1(&bias(&net.fc1), &self.fc1_b);
        put1(&bias(&net.fc2), &self.fc2_b);
        put1(&bias(&net.lstm.input), &self.lstm_bi);
        put1(&bias(&net.bottleneck), &self.bottleneck_b);
        put1(&net.norm.gamma, &self.gamma);
        put1(&net.norm.beta, &self.beta);
        for (head, g) in heads {
            put1(&bias(&head.l1), &g.b1);
            put1(&bias(&head.l2), &g.b2);
            put1(&bias(&head.out), &g.b3);
        }
        grads
    }
}

/// A minibatch of sequences to replay: rows are `sequence * seq_len + step`.
#[derive(Clone, Copy, Debug)]
pub struct Minibatch<'a> {
    /// Sequences.
    pub sequences: usize,
    /// Steps per sequence.
    pub seq_len: usize,
    /// `[rows, obs_len]`
    pub obs: &'a [f32],
    /// `[rows]`, 1 where an episode starts (the state is zeroed before that step).
    pub starts: &'a [f32],
    /// LSTM hidden state before each sequence's first step, `[sequences, h]`.
    pub hidden: &'a [f32],
    /// LSTM cell state before each sequence's first step, `[sequences, h]`.
    pub cell: &'a [f32],
}

/// The network's sizes.
#[derive(Clone, Copy, Debug)]
struct Dims {
    obs: usize,
    h: usize,
    /// Concept nodes j.
    j: usize,
    /// j + residual.
    d: usize,
}

/// One part's share of the minibatch and everything its forward pass keeps for the backward.
#[derive(Default)]
struct Part {
    sequences: usize,
    rows: usize,
    obs: Vec<f32>,
    starts: Vec<f32>,
    h0: Vec<f32>,
    c0: Vec<f32>,
    a1: Vec<f32>,
    a2: Vec<f32>,
    /// Gate activations (i, f, g, o) per row in the forward; their pre-activation gradients after
    /// the backward.
    gates: Vec<f32>,
    /// tanh of the cell state after each step.
    tanh_cell: Vec<f32>,
    /// The LSTM's output per row.
    hs: Vec<f32>,
    /// The (reset-masked) hidden and cell state each step started from.
    h_prev: Vec<f32>,
    c_prev: Vec<f32>,
    /// The bottleneck before IterNorm, then centred.
    xc: Vec<f32>,
    /// Whitened, before the affine.
    u: Vec<f32>,
    /// After the affine.
    z: Vec<f32>,
    /// The heads' input: z with its concept nodes through the group softmax.
    head_in: Vec<f32>,
    q1: Vec<f32>,
    q2: Vec<f32>,
    v1: Vec<f32>,
    v2: Vec<f32>,
    logits: Vec<f32>,
    value: Vec<f32>,
    /// Column sums of the bottleneck, then of the centred bottleneck.
    column_sums: Vec<f32>,
    // Backward.
    d_logits: Vec<f32>,
    d_value: Vec<f32>,
    d_predicted: Vec<f32>,
    d_xc: Vec<f32>,
    d_whitening: Vec<f32>,
    d_u_sums: Vec<f32>,
    grads: Params,
}

/// What the forward pass keeps: IterNorm's batch statistics and each part's activations.
pub struct Tape {
    parts: Vec<Part>,
    /// IterNorm's batch mean, `[d]`.
    pub mean: Vec<f32>,
    /// IterNorm's batch whitening matrix W, `[d, d]`.
    pub whitening: Vec<f32>,
    /// Sigma + eps I, `[d, d]`.
    sigma: Vec<f32>,
    sigma_n: Vec<f32>,
    trace: f32,
    /// P_k, P_k^2 and P_k^3 of each Newton-Schulz step, and P_T.
    newton: Vec<[Vec<f32>; 3]>,
    p_last: Vec<f32>,
}

impl Tape {
    fn gather(&self, field: impl Fn(&Part) -> &Vec<f32>) -> Vec<f32> {
        self.parts
            .iter()
            .flat_map(|p| field(p).iter().copied())
            .collect()
    }

    /// `[rows, 6]` action logits.
    pub fn logits(&self) -> Vec<f32> {
        self.gather(|p| &p.logits)
    }

    /// `[rows]` value estimates.
    pub fn value(&self) -> Vec<f32> {
        self.gather(|p| &p.value)
    }

    /// `[rows, j]` predicted concepts (after IterNorm and the group softmax); empty for base.
    pub fn predicted(&self, j: usize) -> Vec<f32> {
        self.parts
            .iter()
            .flat_map(|p| p.head_in.chunks_exact(p.head_in.len() / p.rows.max(1)))
            .flat_map(|row| row[..j].iter().copied())
            .collect()
    }
}

/// The fused pass of one policy, with a copy of its parameters.
pub struct FusedPass {
    /// The parameters the pass computes with.
    pub params: Params,
    dims: Dims,
    /// Softmax groups `(offset, len)` among the concept nodes.
    groups: Vec<(usize, usize)>,
    iterations: usize,
    eps: f32,
    parts: usize,
}

/// Runs `f` on every part, each on its own thread (the first on the calling one).
fn for_parts<F: Fn(&mut Part) + Sync>(parts: &mut [Part], f: F) {
    match parts {
        [] => {}
        [only] => f(only),
        [first, rest @ ..] => std::thread::scope(|s| {
            for p in rest {
                let f = &f;
                s.spawn(move || f(p));
            }
            f(first);
        }),
    }
}

/// `a b` for square `[d, d]` matrices into a new vector.
fn square(a: mat::M, b: mat::M, d: usize) -> Vec<f32> {
    let mut out = vec![0.0; d * d];
    matmul(&mut out, a, b, false);
    out
}

impl FusedPass {
    /// The pass for `policy`'s current parameters, splitting minibatches into `parts` (at least 1).
    pub fn new(policy: &ConceptPolicy, parts: usize) -> Self {
        let c = &policy.config;
        let j = policy.n_concepts();
        Self {
            params: Params::from_net(&policy.net),
            dims: Dims {
                obs: c.obs_len,
                h: c.hidden,
                j,
                d: j + c.residual,
            },
            groups: policy.loss_layout().0,
            iterations: c.iternorm_iterations,
            eps: c.iternorm_eps as f32,
            parts: parts.max(1),
        }
    }

    /// Replaces the parameters by `policy`'s (after an optimiser step).
    pub fn reload(&mut self, policy: &ConceptPolicy) {
        self.params = Params::from_net(&policy.net);
    }

    /// The forward pass in training mode (IterNorm on the batch's statistics).
    pub fn forward(&self, mb: &Minibatch) -> Tape {
        let Dims { obs, h, d, .. } = self.dims;
        let t_len = mb.seq_len;
        let rows = mb.sequences * t_len;
        assert_eq!(mb.obs.len(), rows * obs, "observations");
        assert_eq!(mb.starts.len(), rows, "starts");
        assert_eq!(mb.hidden.len(), mb.sequences * h, "hidden state");
        assert_eq!(mb.cell.len(), mb.sequences * h, "cell state");
        let n_parts = self.parts.min(mb.sequences).max(1);
        let mut parts: Vec<Part> = Vec::with_capacity(n_parts);
        let mut first = 0;
        for p in 0..n_parts {
            let seqs = (mb.sequences - first) / (n_parts - p);
            let (r0, r1) = (first * t_len, (first + seqs) * t_len);
            parts.push(Part {
                sequences: seqs,
                rows: r1 - r0,
                obs: mb.obs[r0 * obs..r1 * obs].to_vec(),
                starts: mb.starts[r0..r1].to_vec(),
                h0: mb.hidden[first * h..(first + seqs) * h].to_vec(),
                c0: mb.cell[first * h..(first + seqs) * h].to_vec(),
                ..Part::default()
            });
            first += seqs;
        }
        for_parts(&mut parts, |p| self.forward_features(p, t_len));

        // IterNorm's batch statistics (iternorm.rs `batch_statistics`).
        let mut mean = vec![0.0f32; d];
        for p in &parts {
            mean.iter_mut()
                .zip(&p.column_sums)
                .for_each(|(m, s)| *m += s);
        }
        mean.iter_mut().for_each(|m| *m /= rows as f32);
        let mut sigma = vec![0.0f32; d * d];
        for p in &mut parts {
            p.column_sums.fill(0.0);
            for row in p.xc.chunks_exact_mut(d) {
                for ((x, m), s) in row.iter_mut().zip(&mean).zip(p.column_sums.iter_mut()) {
                    *x -= m;
                    *s += *x;
                }
            }
            matmul(
                &mut sigma,
                m(&p.xc, p.rows, d).t(),
                m(&p.xc, p.rows, d),
                true,
            );
        }
        for (i, s) in sigma.iter_mut().enumerate() {
            *s /= rows as f32;
            if i % (d + 1) == 0 {
                *s += self.eps;
            }
        }
        let trace: f32 = (0..d).map(|i| sigma[i * (d + 1)]).sum();
        let sigma_n: Vec<f32> = sigma.iter().map(|s| s / trace).collect();
        let mut p_k = vec![0.0f32; d * d];
        (0..d).for_each(|i| p_k[i * (d + 1)] = 1.0);
        let mut newton = Vec::with_capacity(self.iterations);
        for _ in 0..self.iterations {
            let p2 = square(m(&p_k, d, d), m(&p_k, d, d), d);
            let p3 = square(m(&p2, d, d), m(&p_k, d, d), d);
            let p3s = square(m(&p3, d, d), m(&sigma_n, d, d), d);
            let next: Vec<f32> = p_k
                .iter()
                .zip(&p3s)
                .map(|(p, q)| 1.5 * p - 0.5 * q)
                .collect();
            newton.push([std::mem::replace(&mut p_k, next), p2, p3]);
        }
        let root = trace.sqrt();
        let whitening: Vec<f32> = p_k.iter().map(|p| p / root).collect();

        for_parts(&mut parts, |p| self.forward_heads(p, &whitening));
        Tape {
            parts,
            mean,
            whitening,
            sigma,
            sigma_n,
            trace,
            newton,
            p_last: p_k,
        }
    }

    /// FC, FC, LSTM and the bottleneck for one part; leaves the bottleneck in `xc` and its column
    /// sums in `column_sums`.
    fn forward_features(&self, p: &mut Part, t_len: usize) {
        let Dims { obs, h, d, .. } = self.dims;
        let w = &self.params;
        let n = p.rows;
        p.a1 = vec![0.0; n * h];
        matmul(&mut p.a1, m(&p.obs, n, obs), m(&w.fc1_w, obs, h), false);
        mat::add_bias(&mut p.a1, &w.fc1_b);
        mat::relu(&mut p.a1);
        p.a2 = vec![0.0; n * h];
        matmul(&mut p.a2, m(&p.a1, n, h), m(&w.fc2_w, h, h), false);
        mat::add_bias(&mut p.a2, &w.fc2_b);
        mat::relu(&mut p.a2);
        let g4 = 4 * h;
        p.gates = vec![0.0; n * g4];
        matmul(&mut p.gates, m(&p.a2, n, h), m(&w.lstm_wi, h, g4), false);
        mat::add_bias(&mut p.gates, &w.lstm_bi);

        p.h_prev = vec![0.0; n * h];
        p.c_prev = vec![0.0; n * h];
        p.tanh_cell = vec![0.0; n * h];
        p.hs = vec![0.0; n * h];
        let mut hidden = p.h0.clone();
        let mut cell = p.c0.clone();
        for t in 0..t_len {
            for b in 0..p.sequences {
                let row = b * t_len + t;
                let keep = 1.0 - p.starts[row];
                let state = b * h..(b + 1) * h;
                let at = row * h..(row + 1) * h;
                for ((dst, src), (cdst, csrc)) in p.h_prev[at.clone()]
                    .iter_mut()
                    .zip(&hidden[state.clone()])
                    .zip(p.c_prev[at.clone()].iter_mut().zip(&cell[state]))
                {
                    *dst = src * keep;
                    *cdst = csrc * keep;
                }
            }
            // gates[b, t] += h_prev[b, t] W_r for every sequence b at once.
            matmul_strided(
                &mut p.gates[t * g4..],
                t_len * g4,
                m_strided(&p.h_prev[t * h..], p.sequences, h, t_len * h),
                m(&w.lstm_wr, h, g4),
                true,
            );
            for b in 0..p.sequences {
                let row = b * t_len + t;
                let gates = &mut p.gates[row * g4..(row + 1) * g4];
                let (i, rest) = gates.split_at_mut(h);
                let (f, rest) = rest.split_at_mut(h);
                let (g, o) = rest.split_at_mut(h);
                let at = row * h..(row + 1) * h;
                let c_prev = &p.c_prev[at.clone()];
                let tanh_cell = &mut p.tanh_cell[at.clone()];
                let hs = &mut p.hs[at];
                let state = b * h..(b + 1) * h;
                let (hid, cel) = (&mut hidden[state.clone()], &mut cell[state]);
                lstm_cell(i, f, g, o, c_prev, tanh_cell, hs, hid, cel);
            }
        }

        p.xc = vec![0.0; n * d];
        matmul(&mut p.xc, m(&p.hs, n, h), m(&w.bottleneck_w, h, d), false);
        mat::add_bias(&mut p.xc, &w.bottleneck_b);
        p.column_sums = vec![0.0; d];
        mat::add_column_sums(&mut p.column_sums, &p.xc);
    }

    /// Whitening, the affine, the group softmax and both heads for one part.
    fn forward_heads(&self, p: &mut Part, whitening: &[f32]) {
        let Dims { h, d, j, .. } = self.dims;
        let w = &self.params;
        let n = p.rows;
        p.u = vec![0.0; n * d];
        matmul(&mut p.u, m(&p.xc, n, d), m(whitening, d, d), false);
        p.z = p.u.clone();
        for row in p.z.chunks_exact_mut(d) {
            for ((z, g), b) in row.iter_mut().zip(&w.gamma).zip(&w.beta) {
                *z = *z * g + b;
            }
        }
        p.head_in = p.z.clone();
        for row in p.head_in.chunks_exact_mut(d) {
            for &(offset, len) in &self.groups {
                softmax_in_place(&mut row[offset..offset + len]);
            }
        }
        debug_assert!(self.groups.iter().all(|&(o, l)| o + l <= j));
        let a = Action::COUNT;
        (p.q1, p.q2, p.logits) = head_forward(&w.policy, &p.head_in, n, d, h, a);
        (p.v1, p.v2, p.value) = head_forward(&w.value, &p.head_in, n, d, h, 1);
    }

    /// The backward pass: the gradients of a loss whose gradients with respect to the logits
    /// (`[rows, 6]`), the values (`[rows]`) and the predicted concepts (`[rows, j]`, empty for
    /// base) are given.
    pub fn backward(
        &self,
        tape: &mut Tape,
        d_logits: &[f32],
        d_value: &[f32],
        d_predicted: &[f32],
    ) -> Params {
        let Dims { d, j, .. } = self.dims;
        let rows: usize = tape.parts.iter().map(|p| p.rows).sum();
        assert_eq!(d_logits.len(), rows * Action::COUNT, "logit gradients");
        assert_eq!(d_value.len(), rows, "value gradients");
        assert_eq!(d_predicted.len(), rows * j, "concept gradients");
        let mut r0 = 0;
        for p in &mut tape.parts {
            let r1 = r0 + p.rows;
            p.d_logits = d_logits[r0 * Action::COUNT..r1 * Action::COUNT].to_vec();
            p.d_value = d_value[r0..r1].to_vec();
            p.d_predicted = d_predicted[r0 * j..r1 * j].to_vec();
            p.grads = self.params.zeros_like();
            r0 = r1;
        }
        let whitening = tape.whitening.clone();
        for_parts(&mut tape.parts, |p| self.backward_heads(p, &whitening));

        // IterNorm's whitening matrix and covariance, backwards (iternorm.rs `batch_statistics`).
        let mut d_w = vec![0.0f32; d * d];
        let mut d_u_sums = vec![0.0f32; d];
        let mut xc_sums = vec![0.0f32; d];
        for p in &tape.parts {
            d_w.iter_mut()
                .zip(&p.d_whitening)
                .for_each(|(a, b)| *a += b);
            d_u_sums
                .iter_mut()
                .zip(&p.d_u_sums)
                .for_each(|(a, b)| *a += b);
            xc_sums
                .iter_mut()
                .zip(&p.column_sums)
                .for_each(|(a, b)| *a += b);
        }
        let trace = tape.trace;
        let root = trace.sqrt();
        // W = P_T / sqrt(tr)
        let mut d_p: Vec<f32> = d_w.iter().map(|g| g / root).collect();
        let mut d_trace = -0.5
            * d_w
                .iter()
                .zip(&tape.p_last)
                .map(|(g, p)| g * p)
                .sum::<f32>()
            / (trace * root);
        let mut d_sigma_n = vec![0.0f32; d * d];
        for [p_k, p2, p3] in tape.newton.iter().rev() {
            // P_(k+1) = 1.5 P_k - 0.5 (P_k^2 P_k) Sigma_N
            let d_m: Vec<f32> = square(m(&d_p, d, d), m(&tape.sigma_n, d, d).t(), d)
                .into_iter()
                .map(|x| -0.5 * x)
                .collect();
            let from_sigma = square(m(p3, d, d).t(), m(&d_p, d, d), d);
            d_sigma_n
                .iter_mut()
                .zip(&from_sigma)
                .for_each(|(a, b)| *a -= 0.5 * b);
            let mut next: Vec<f32> = d_p.iter().map(|g| 1.5 * g).collect();
            let d_p2 = square(m(&d_m, d, d), m(p_k, d, d).t(), d);
            matmul(&mut next, m(p2, d, d).t(), m(&d_m, d, d), true);
            matmul(&mut next, m(&d_p2, d, d), m(p_k, d, d).t(), true);
            matmul(&mut next, m(p_k, d, d).t(), m(&d_p2, d, d), true);
            d_p = next;
        }
        // Sigma_N = Sigma / tr, tr = trace(Sigma)
        d_trace -= d_sigma_n
            .iter()
            .zip(&tape.sigma)
            .map(|(g, s)| g * s)
            .sum::<f32>()
            / (trace * trace);
        let mut d_sigma: Vec<f32> = d_sigma_n.iter().map(|g| g / trace).collect();
        (0..d).for_each(|i| d_sigma[i * (d + 1)] += d_trace);
        // Sigma = Xc^T Xc / n + eps I: dXc += Xc S with S = (dSigma + dSigma^T) / n.
        let mut s = vec![0.0f32; d * d];
        for r in 0..d {
            for c in 0..d {
                s[r * d + c] = (d_sigma[r * d + c] + d_sigma[c * d + r]) / rows as f32;
            }
        }
        // Xc = x - mean(x): dx = dXc - mean(dXc), and sum(dXc) = sum(du) W^T + sum(Xc) S.
        let mut mean_grad = vec![0.0f32; d];
        matmul(
            &mut mean_grad,
            m(&d_u_sums, 1, d),
            m(&whitening, d, d).t(),
            false,
        );
        matmul(&mut mean_grad, m(&xc_sums, 1, d), m(&s, d, d), true);
        mean_grad.iter_mut().for_each(|g| *g /= rows as f32);

        for_parts(&mut tape.parts, |p| {
            self.backward_features(p, &s, &mean_grad)
        });
        let mut grads = std::mem::take(&mut tape.parts[0].grads);
        for p in &tape.parts[1..] {
            grads.add(&p.grads);
        }
        grads
    }

    /// The heads, the group softmax, the affine and the whitening product, backwards, for one
    /// part: leaves dL/dXc (from `u = Xc W` only) in `d_xc`, this part's share of dL/dW in
    /// `d_whitening` and the column sums of dL/du in `d_u_sums`.
    fn backward_heads(&self, p: &mut Part, whitening: &[f32]) {
        let Dims { h, d, j, .. } = self.dims;
        let n = p.rows;
        let mut d_in = vec![0.0f32; n * d];
        let a = Action::COUNT;
        let w = &self.params;
        let g = &mut p.grads;
        head_backward(
            &w.policy,
            &mut g.policy,
            &p.head_in,
            &p.q1,
            &p.q2,
            &p.d_logits,
            &mut d_in,
            n,
            d,
            h,
            a,
        );
        head_backward(
            &w.value,
            &mut g.value,
            &p.head_in,
            &p.v1,
            &p.v2,
            &p.d_value,
            &mut d_in,
            n,
            d,
            h,
            1,
        );
        // The group softmax: dx = s (ds - sum(ds s)) within each group.
        for (r, row) in d_in.chunks_exact_mut(d).enumerate() {
            let s = &p.head_in[r * d..(r + 1) * d];
            for (x, dp) in row[..j].iter_mut().zip(&p.d_predicted[r * j..(r + 1) * j]) {
                *x += dp;
            }
            for &(offset, len) in &self.groups {
                let (ds, s) = (&mut row[offset..offset + len], &s[offset..offset + len]);
                let dot: f32 = ds.iter().zip(s).map(|(a, b)| a * b).sum();
                ds.iter_mut().zip(s).for_each(|(x, s)| *x = s * (*x - dot));
            }
        }
        // z = u gamma + beta
        let d_z = d_in;
        for (row, u) in d_z.chunks_exact(d).zip(p.u.chunks_exact(d)) {
            for c in 0..d {
                g.gamma[c] += row[c] * u[c];
                g.beta[c] += row[c];
            }
        }
        let mut d_u = d_z;
        for row in d_u.chunks_exact_mut(d) {
            row.iter_mut().zip(&w.gamma).for_each(|(x, g)| *x *= g);
        }
        p.d_u_sums = vec![0.0; d];
        mat::add_column_sums(&mut p.d_u_sums, &d_u);
        // u = Xc W
        p.d_whitening = vec![0.0; d * d];
        matmul(&mut p.d_whitening, m(&p.xc, n, d).t(), m(&d_u, n, d), false);
        p.d_xc = vec![0.0; n * d];
        matmul(&mut p.d_xc, m(&d_u, n, d), m(whitening, d, d).t(), false);
    }

    /// The covariance and centring terms, the bottleneck, the LSTM (through time) and the two FC
    /// layers, backwards, for one part.
    fn backward_features(&self, p: &mut Part, s: &[f32], mean_grad: &[f32]) {
        let Dims { obs, h, d, .. } = self.dims;
        let n = p.rows;
        let t_len = n / p.sequences;
        let w = &self.params;
        let g = &mut p.grads;
        let mut d_y = std::mem::take(&mut p.d_xc);
        matmul(&mut d_y, m(&p.xc, n, d), m(s, d, d), true);
        for row in d_y.chunks_exact_mut(d) {
            row.iter_mut().zip(mean_grad).for_each(|(x, m)| *x -= m);
        }
        matmul(&mut g.bottleneck_w, m(&p.hs, n, h).t(), m(&d_y, n, d), true);
        mat::add_column_sums(&mut g.bottleneck_b, &d_y);
        let mut d_hs = vec![0.0f32; n * h];
        matmul(
            &mut d_hs,
            m(&d_y, n, d),
            m(&w.bottleneck_w, h, d).t(),
            false,
        );

        // Through time; the gate activations in `gates` become the gates' pre-activation gradients.
        let g4 = 4 * h;
        let mut d_hidden = vec![0.0f32; p.sequences * h];
        let mut d_cell = vec![0.0f32; p.sequences * h];
        let mut d_h_prev = vec![0.0f32; p.sequences * h];
        for t in (0..t_len).rev() {
            for b in 0..p.sequences {
                let row = b * t_len + t;
                let keep = 1.0 - p.starts[row];
                let gates = &mut p.gates[row * g4..(row + 1) * g4];
                let (gi, rest) = gates.split_at_mut(h);
                let (gf, rest) = rest.split_at_mut(h);
                let (gg, go) = rest.split_at_mut(h);
                let at = row * h..(row + 1) * h;
                let (tc, c_prev, d_out) =
                    (&p.tanh_cell[at.clone()], &p.c_prev[at.clone()], &d_hs[at]);
                let state = b * h..(b + 1) * h;
                let (dh_carry, dc_carry) = (&d_hidden[state.clone()], &mut d_cell[state]);
                for x in 0..h {
                    let (iv, fv, gv, ov) = (gi[x], gf[x], gg[x], go[x]);
                    let dh = d_out[x] + dh_carry[x];
                    let dc = dc_carry[x] + dh * ov * (1.0 - tc[x] * tc[x]);
                    gi[x] = dc * gv * iv * (1.0 - iv);
                    gf[x] = dc * c_prev[x] * fv * (1.0 - fv);
                    gg[x] = dc * iv * (1.0 - gv * gv);
                    go[x] = dh * tc[x] * ov * (1.0 - ov);
                    dc_carry[x] = dc * fv * keep;
                }
            }
            matmul(
                &mut d_h_prev,
                m_strided(&p.gates[t * g4..], p.sequences, g4, t_len * g4),
                m(&w.lstm_wr, h, g4).t(),
                false,
            );
            for b in 0..p.sequences {
                let keep = 1.0 - p.starts[b * t_len + t];
                let state = b * h..(b + 1) * h;
                d_hidden[state.clone()]
                    .iter_mut()
                    .zip(&d_h_prev[state])
                    .for_each(|(x, y)| *x = y * keep);
            }
        }
        let d_gates = &p.gates;
        matmul(
            &mut g.lstm_wr,
            m(&p.h_prev, n, h).t(),
            m(d_gates, n, g4),
            true,
        );
        matmul(&mut g.lstm_wi, m(&p.a2, n, h).t(), m(d_gates, n, g4), true);
        mat::add_column_sums(&mut g.lstm_bi, d_gates);
        let mut d_a2 = vec![0.0f32; n * h];
        matmul(
            &mut d_a2,
            m(d_gates, n, g4),
            m(&w.lstm_wi, h, g4).t(),
            false,
        );
        mat::relu_backward(&mut d_a2, &p.a2);
        matmul(&mut g.fc2_w, m(&p.a1, n, h).t(), m(&d_a2, n, h), true);
        mat::add_column_sums(&mut g.fc2_b, &d_a2);
        let mut d_a1 = vec![0.0f32; n * h];
        matmul(&mut d_a1, m(&d_a2, n, h), m(&w.fc2_w, h, h).t(), false);
        mat::relu_backward(&mut d_a1, &p.a1);
        matmul(&mut g.fc1_w, m(&p.obs, n, obs).t(), m(&d_a1, n, h), true);
        mat::add_column_sums(&mut g.fc1_b, &d_a1);
    }
}

/// One LSTM step for one row, in place: the gate pre-activations become their activations, and
/// the new cell state, its tanh and the output are written out. Every slice has the hidden width.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn lstm_cell(
    i: &mut [f32],
    f: &mut [f32],
    g: &mut [f32],
    o: &mut [f32],
    c_prev: &[f32],
    tanh_cell: &mut [f32],
    hs: &mut [f32],
    hidden: &mut [f32],
    cell: &mut [f32],
) {
    let h = i.len();
    // Equal lengths up front let the compiler drop the bounds checks and vectorise the loop.
    let (f, g, o, c_prev) = (&mut f[..h], &mut g[..h], &mut o[..h], &c_prev[..h]);
    let (tanh_cell, hs, hidden, cell) = (
        &mut tanh_cell[..h],
        &mut hs[..h],
        &mut hidden[..h],
        &mut cell[..h],
    );
    for x in 0..h {
        let iv = mat::sigmoid(i[x]);
        let fv = mat::sigmoid(f[x]);
        let gv = mat::tanh(g[x]);
        let ov = mat::sigmoid(o[x]);
        i[x] = iv;
        f[x] = fv;
        g[x] = gv;
        o[x] = ov;
        let c = fv * c_prev[x] + iv * gv;
        let tc = mat::tanh(c);
        tanh_cell[x] = tc;
        cell[x] = c;
        hidden[x] = ov * tc;
        hs[x] = ov * tc;
    }
}

/// Softmax of a small slice, in place.
fn softmax_in_place(x: &mut [f32]) {
    let max = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0;
    for v in x.iter_mut() {
        *v = mat::exp(*v - max);
        sum += *v;
    }
    x.iter_mut().for_each(|v| *v /= sum);
}

/// FC, ReLU, FC, ReLU, linear: the two hidden activations and the output.
fn head_forward(
    w: &HeadParams,
    x: &[f32],
    n: usize,
    d: usize,
    h: usize,
    out: usize,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut q1 = vec![0.0; n * h];
    matmul(&mut q1, m(x, n, d), m(&w.w1, d, h), false);
    mat::add_bias(&mut q1, &w.b1);
    mat::relu(&mut q1);
    let mut q2 = vec![0.0; n * h];
    matmul(&mut q2, m(&q1, n, h), m(&w.w2, h, h), false);
    mat::add_bias(&mut q2, &w.b2);
    mat::relu(&mut q2);
    let mut y = vec![0.0; n * out];
    matmul(&mut y, m(&q2, n, h), m(&w.w3, h, out), false);
    mat::add_bias(&mut y, &w.b3);
    (q1, q2, y)
}

/// A head backwards: adds its parameter gradients to `g` and dL/dx to `d_x`.
#[allow(clippy::too_many_arguments)]
fn head_backward(
    w: &HeadParams,
    g: &mut HeadParams,
    x: &[f32],
    q1: &[f32],
    q2: &[f32],
    d_y: &[f32],
    d_x: &mut [f32],
    n: usize,
    d: usize,
    h: usize,
    out: usize,
) {
    matmul(&mut g.w3, m(q2, n, h).t(), m(d_y, n, out), true);
    mat::add_column_sums(&mut g.b3, d_y);
    let mut d_q2 = vec![0.0f32; n * h];
    matmul(&mut d_q2, m(d_y, n, out), m(&w.w3, h, out).t(), false);
    mat::relu_backward(&mut d_q2, q2);
    matmul(&mut g.w2, m(q1, n, h).t(), m(&d_q2, n, h), true);
    mat::add_column_sums(&mut g.b2, &d_q2);
    let mut d_q1 = vec![0.0f32; n * h];
    matmul(&mut d_q1, m(&d_q2, n, h), m(&w.w2, h, h).t(), false);
    mat::relu_backward(&mut d_q1, q1);
    matmul(&mut g.w1, m(x, n, d).t(), m(&d_q1, n, h), true);
    mat::add_column_sums(&mut g.b1, &d_q1);
    matmul(d_x, m(&d_q1, n, h), m(&w.w1, d, h).t(), true);
}

/// Moves IterNorm's running statistics of `policy` (on its autodiff device) towards a training
/// batch's `mean` and `whitening`, as the burn forward pass does.
pub fn update_running_statistics(policy: &ConceptPolicy, mean: &[f32], whitening: &[f32]) {
    let norm = &policy.net.norm;
    let device = norm.gamma.val().device();
    let d = mean.len();
    let mo = norm.momentum;
    let rm = norm.running_mean.value_sync().to_device(&device);
    let rw = norm.running_whitening.value_sync().to_device(&device);
    let mean = Tensor::<1>::from_data(TensorData::new(mean.to_vec(), [d]), &device);
    let w = Tensor::<2>::from_data(TensorData::new(whitening.to_vec(), [d, d]), &device);
    norm.running_mean
        .update(rm.mul_scalar(1.0 - mo).add(mean.mul_scalar(mo)).detach());
    norm.running_whitening
        .update(rw.mul_scalar(1.0 - mo).add(w.mul_scalar(mo)).detach());
}

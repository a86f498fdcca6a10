//! The concept policy model (paper Section 4, appendix D; game.md section 8).
//!
//! observation -> FC 128, ReLU -> FC 128, ReLU -> LSTM 128 -> [concept layer c: 128 -> j |
//! residual layer r: 128 -> k] -> IterNorm over the j + k concatenation -> group-wise softmax on
//! each discrete concept group -> intervention (replace any concept nodes by given values) ->
//! policy head FC 128, ReLU, FC 128, ReLU, linear to the 6 action logits; value head of the same
//! shape to 1 value. The concept and residual layers are held as one `128 -> j + k` matrix, which
//! is the same function as the two side by side.
//!
//! Variants: `hard` (all five concepts, k = 0), `soft` (Range, Strategy, Target, with the paper's
//! residual k), `base` (no concepts, k = 128), and any concept subset for the ablations. The
//! concept layout is the simulator's [`ConceptSchema`]; nothing here knows it otherwise.

use crate::iternorm::IterNorm;
use crate::lstm::{FusedLstm, LstmState};
use burn::module::Module;
use burn::nn::{Initializer, Linear};
use burn::tensor::activation::{relu, softmax};
use burn::tensor::{Device, Tensor};
use intervene_sim::Named;
use intervene_sim::{
    Action, Concept, ConceptKind, ConceptSchema, ObservationFrame, Teams, OBS_PER_AGENT,
};
use serde::{Deserialize, Serialize};

/// The model's shape, saved beside every checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// `hard`, `soft`, `base`, or `custom` for an ablation's subset.
    pub variant: String,
    /// Floats per observation.
    pub obs_len: usize,
    /// Number of opponents the concepts are about.
    pub n_opponents: usize,
    /// Concepts in the concept layer (canonical order).
    pub concepts: Vec<Concept>,
    /// Residual width k.
    pub residual: usize,
    /// Width of the FC layers, the LSTM and the heads.
    pub hidden: usize,
    /// IterNorm's Newton-Schulz iterations T.
    pub iternorm_iterations: usize,
    /// IterNorm's running-statistics momentum.
    pub iternorm_momentum: f64,
    /// IterNorm's covariance regulariser.
    pub iternorm_eps: f64,
    /// The frame of the observations the model reads (game.md section 6); checkpoints from before
    /// the option read the egocentric frame.
    #[serde(default)]
    pub observation_frame: ObservationFrame,
}

/// The three models of the paper.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[derive(strum::VariantArray, strum::IntoStaticStr)]
#[strum(serialize_all = "snake_case")]
pub enum Variant {
    /// All five concepts, no residual.
    Hard,
    /// Range, Strategy, Target, and a residual.
    Soft,
    /// No concepts, a residual of 128.
    Base,
}

intervene_sim::named!(Variant, "model");

/// The soft model's residual k: the paper's 23, 52, 78 for 2v2, 3v3, 5v5 (bottlenecks of 32, 64,
/// 96); for other sizes the bottleneck of the nearest smaller paper size, and at least 16.
pub fn soft_residual(n_opponents: usize) -> usize {
    let bottleneck = match n_opponents {
        0..=2 => 32,
        3 | 4 => 64,
        _ => 96,
    };
    let j = 3 * n_opponents + 3;
    bottleneck.max(j + 16) - j
}

impl ModelConfig {
    /// The variants a model description may name (`custom` is an ablation's concept subset).
    pub const VARIANTS: [&'static str; 4] = ["hard", "soft", "base", "custom"];
    /// Widest FC / LSTM / head layer accepted (the paper's models use 128).
    pub const MAX_HIDDEN: usize = 1024;
    /// Most opponents accepted.
    pub const MAX_OPPONENTS: usize = 16;
    /// Longest observation accepted: 32 agents of [`OBS_PER_AGENT`] floats.
    pub const MAX_OBS_LEN: usize = OBS_PER_AGENT * 32;
    /// Widest residual accepted.
    pub const MAX_RESIDUAL: usize = 1024;
    /// Most IterNorm iterations accepted.
    pub const MAX_ITERNORM_ITERATIONS: usize = 10;

    /// One of the paper's variants for `n_opponents` opponents and observations of `obs_len`.
    pub fn variant(variant: Variant, obs_len: usize, n_opponents: usize) -> Self {
        let (concepts, residual) = match variant {
            Variant::Hard => (Concept::HARD.to_vec(), 0),
            Variant::Soft => (Concept::SOFT.to_vec(), soft_residual(n_opponents)),
            Variant::Base => (Vec::new(), 128),
        };
        Self {
            variant: variant.name().into(),
            ..Self::custom(&concepts, residual, obs_len, n_opponents)
        }
    }

    /// A model with any concept subset and residual (ablations).
    pub fn custom(
        concepts: &[Concept],
        residual: usize,
        obs_len: usize,
        n_opponents: usize,
    ) -> Self {
        let mut concepts = concepts.to_vec();
        concepts.sort();
        concepts.dedup();
        Self {
            variant: "custom".into(),
            obs_len,
            n_opponents,
            concepts,
            residual,
            hidden: 128,
            iternorm_iterations: 2,
            iternorm_momentum: 0.1,
            iternorm_eps: 1e-5,
            observation_frame: ObservationFrame::Egocentric,
        }
    }

    /// The same model reading observations in `frame`.
    pub fn with_frame(mut self, frame: ObservationFrame) -> Self {
        self.observation_frame = frame;
        self
    }

    /// The team sizes the model plays: its opponents, and the defenders the rest of its
    /// observation describes (a validated config always has at least one).
    pub fn teams(&self) -> Teams {
        Teams {
            defenders: self.obs_len / OBS_PER_AGENT - self.n_opponents,
            attackers: self.n_opponents,
        }
    }

    /// The concept layout.
    pub fn schema(&self) -> ConceptSchema {
        ConceptSchema::new(self.n_opponents, &self.concepts)
    }

    /// Checks the shape makes a model, before anything is allocated: every dimension is bounded
    /// (see [`ModelConfig::MAX_HIDDEN`] and its neighbours), so a corrupt `model.json` is refused
    /// rather than asking for terabytes. Errors name the field.
    pub fn validate(&self) -> Result<(), String> {
        if !Self::VARIANTS.contains(&self.variant.as_str()) {
            return Err(format!(
                "`variant` is `{}`; expected one of {}",
                self.variant,
                Self::VARIANTS.join(", ")
            ));
        }
        let bounded = |field: &str, value: usize, max: usize| {
            if value == 0 || value > max {
                Err(format!("`{field}` is {value}; it must be in 1..={max}"))
            } else {
                Ok(())
            }
        };
        bounded("hidden", self.hidden, Self::MAX_HIDDEN)?;
        bounded("n_opponents", self.n_opponents, Self::MAX_OPPONENTS)?;
        bounded("obs_len", self.obs_len, Self::MAX_OBS_LEN)?;
        bounded(
            "iternorm_iterations",
            self.iternorm_iterations,
            Self::MAX_ITERNORM_ITERATIONS,
        )?;
        if self.residual > Self::MAX_RESIDUAL {
            return Err(format!(
                "`residual` is {}; it must be in 0..={}",
                self.residual,
                Self::MAX_RESIDUAL
            ));
        }
        if self.obs_len % OBS_PER_AGENT != 0 || self.obs_len / OBS_PER_AGENT <= self.n_opponents {
            return Err(format!(
                "`obs_len` is {}; it must be {OBS_PER_AGENT} per agent, with at least one \
                 defender beside the {} opponents (`n_opponents`)",
                self.obs_len, self.n_opponents
            ));
        }
        if !(0.0..=1.0).contains(&self.iternorm_momentum) {
            return Err(format!(
                "`iternorm_momentum` is {}; it must be in [0, 1]",
                self.iternorm_momentum
            ));
        }
        if !(self.iternorm_eps.is_finite() && self.iternorm_eps > 0.0) {
            return Err(format!(
                "`iternorm_eps` is {}; it must be finite and > 0",
                self.iternorm_eps
            ));
        }
        let j = self.schema().len();
        if j + self.residual == 0 {
            return Err("the bottleneck is empty: give `concepts` or a `residual`".into());
        }
        Ok(())
    }

    /// A freshly initialised network on `device`.
    pub fn init(&self, device: &Device) -> PolicyNet {
        let (h, j, k) = (self.hidden, self.schema().len(), self.residual);
        let relu_gain = std::f64::consts::SQRT_2;
        PolicyNet {
            fc1: linear(self.obs_len, h, relu_gain, device),
            fc2: linear(h, h, relu_gain, device),
            lstm: FusedLstm::new(h, h, device),
            bottleneck: linear(h, j + k, 1.0, device),
            norm: IterNorm::new(
                j + k,
                self.iternorm_iterations,
                self.iternorm_momentum,
                self.iternorm_eps,
                device,
            ),
            policy: Head::new(j + k, h, Action::COUNT, 0.01, device),
            value: Head::new(j + k, h, 1, 1.0, device),
        }
    }
}

/// A linear layer with orthogonal weights of `gain` and a zero bias (MAPPO / CleanRL init).
fn linear(d_in: usize, d_out: usize, gain: f64, device: &Device) -> Linear {
    Linear {
        weight: Initializer::Orthogonal { gain }.init([d_in, d_out], device),
        bias: Some(Initializer::Zeros.init([d_out], device)),
    }
}

/// FC, ReLU, FC, ReLU, linear.
#[derive(Module, Debug)]
pub struct Head {
    pub(crate) l1: Linear,
    pub(crate) l2: Linear,
    pub(crate) out: Linear,
}

impl Head {
    fn new(d_in: usize, hidden: usize, d_out: usize, out_gain: f64, device: &Device) -> Self {
        let g = std::f64::consts::SQRT_2;
        Self {
            l1: linear(d_in, hidden, g, device),
            l2: linear(hidden, hidden, g, device),
            out: linear(hidden, d_out, out_gain, device),
        }
    }

    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.out
            .forward(relu(self.l2.forward(relu(self.l1.forward(x)))))
    }
}

/// The network's parameters (a burn module); [`ConceptPolicy`] pairs it with its layout.
#[derive(Module, Debug)]
pub struct PolicyNet {
    pub(crate) fc1: Linear,
    pub(crate) fc2: Linear,
    pub(crate) lstm: FusedLstm,
    pub(crate) bottleneck: Linear,
    pub(crate) norm: IterNorm,
    pub(crate) policy: Head,
    pub(crate) value: Head,
}

/// Where each concept's nodes sit, and how they are normalised.
#[derive(Clone, Debug, PartialEq)]
struct Span {
    offset: usize,
    width: usize,
    /// Softmax group size for a discrete concept; 0 for a continuous one.
    group: usize,
}

/// An intervention: for every row, which concept nodes to replace (`mask` = 1) and by what.
#[derive(Clone, Debug)]
pub struct Intervention {
    /// `[rows, j]`, 1 where the value is forced.
    pub mask: Tensor<2>,
    /// `[rows, j]`, the forced values (ignored where `mask` is 0).
    pub values: Tensor<2>,
}

/// The model's state halfway through a forward pass ([`ConceptPolicy::encode`]).
#[derive(Clone, Debug)]
pub struct Encoded {
    /// `[rows, j + k]` the bottleneck after IterNorm.
    z: Tensor<2>,
    /// `[rows, j]` predicted concepts (after the group softmax); `None` for base.
    pub predicted: Option<Tensor<2>>,
    /// The recurrent state after the last step.
    pub state: LstmState,
}

impl Encoded {
    /// Row `row` repeated `times` times: the same halfway point for several interventions (a
    /// what-if preview runs the heads once for each).
    pub fn repeat_row(&self, row: usize, times: usize) -> Encoded {
        let rep = |t: &Tensor<2>| Tensor::cat(vec![t.clone().narrow(0, row, 1); times], 0);
        Encoded {
            z: rep(&self.z),
            predicted: self.predicted.as_ref().map(rep),
            state: LstmState {
                hidden: rep(&self.state.hidden),
                cell: rep(&self.state.cell),
            },
        }
    }
}

/// What one forward pass gives a trainer or a viewer.
#[derive(Clone, Debug)]
pub struct Output {
    /// `[rows, 6]` action logits (rows are `batch * seq`, batch-major).
    pub logits: Tensor<2>,
    /// `[rows, 1]` value estimates.
    pub value: Tensor<2>,
    /// `[rows, j]` predicted concepts (after IterNorm and the group softmax); `None` for base.
    pub concepts: Option<Tensor<2>>,
    /// `[rows, j]` concepts as applied to the heads (after the intervention).
    pub applied: Option<Tensor<2>>,
    /// The recurrent state after the last step.
    pub state: LstmState,
}

/// A concept policy: parameters plus the concept layout they were built for.
#[derive(Clone, Debug)]
pub struct ConceptPolicy {
    /// The parameters.
    pub net: PolicyNet,
    /// The shape.
    pub config: ModelConfig,
    schema: ConceptSchema,
    spans: Vec<Span>,
}

impl ConceptPolicy {
    /// Wraps parameters built from `config`.
    pub fn new(config: ModelConfig, net: PolicyNet) -> Self {
        let schema = config.schema();
        let spans = config
            .concepts
            .iter()
            .map(|&c| {
                let groups: Vec<_> = schema.groups_of(c).collect();
                let offset = groups[0].offset;
                let width = groups.iter().map(|g| g.len).sum();
                let group = if c.kind() == ConceptKind::Discrete {
                    groups[0].len
                } else {
                    0
                };
                Span {
                    offset,
                    width,
                    group,
                }
            })
            .collect();
        Self {
            net,
            config,
            schema,
            spans,
        }
    }

    /// A freshly initialised policy.
    pub fn init(config: ModelConfig, device: &Device) -> Self {
        let net = config.init(device);
        Self::new(config, net)
    }

    /// The concept layout (j nodes).
    pub fn schema(&self) -> &ConceptSchema {
        &self.schema
    }

    /// Concept nodes j.
    pub fn n_concepts(&self) -> usize {
        self.schema.len()
    }

    /// The same policy for inference: parameters off the autodiff graph, IterNorm on its running
    /// statistics.
    pub fn valid(&self) -> Self {
        Self {
            net: self.net.valid(),
            ..self.clone()
        }
    }

    /// A fresh recurrent state for `batch` rows.
    pub fn initial_state(&self, batch: usize, device: &Device) -> LstmState {
        LstmState::zeros(batch, self.config.hidden, device)
    }

    /// Runs `seq` steps for `batch` agents.
    ///
    /// # Shapes
    /// - obs: `[batch, seq, obs_len]`
    /// - starts: `[batch, seq]`, 1 where an episode starts (the state is zeroed before that step)
    /// - intervention: `[batch * seq, j]` each, rows batch-major
    pub fn forward(
        &self,
        obs: Tensor<3>,
        starts: Tensor<2>,
        state: LstmState,
        intervention: Option<&Intervention>,
    ) -> Output {
        self.heads(self.encode(obs, starts, state), intervention)
    }

    /// The first half of [`ConceptPolicy::forward`]: features, LSTM, bottleneck, IterNorm and the
    /// group softmax, up to the predicted concepts. An oracle that corrects only mispredicted
    /// concepts reads them here before choosing its intervention.
    pub fn encode(&self, obs: Tensor<3>, starts: Tensor<2>, state: LstmState) -> Encoded {
        let [batch, seq, _] = obs.dims();
        let rows = batch * seq;
        let n = &self.net;
        let x = relu(n.fc2.forward(relu(n.fc1.forward(obs))));
        let (x, state) = n.lstm.forward(x, starts, state);
        let z = n
            .norm
            .forward(n.bottleneck.forward(x.reshape([rows, self.config.hidden])));
        let j = self.n_concepts();
        let predicted = (j > 0).then(|| self.group_softmax(z.clone().narrow(1, 0, j)));
        Encoded {
            z,
            predicted,
            state,
        }
    }

    /// The second half of [`ConceptPolicy::forward`]: the intervention, then the policy and value
    /// heads.
    pub fn heads(&self, encoded: Encoded, intervention: Option<&Intervention>) -> Output {
        let Encoded {
            z,
            predicted,
            state,
        } = encoded;
        let n = &self.net;
        let j = self.n_concepts();
        let (concepts, applied, head_in) = match predicted {
            None => (None, None, z),
            Some(predicted) => {
                let applied = match intervention {
                    Some(iv) => predicted
                        .clone()
                        .mul(iv.mask.clone().neg().add_scalar(1.0))
                        .add(iv.values.clone().mul(iv.mask.clone())),
                    None => predicted.clone(),
                };
                let head_in = if self.config.residual > 0 {
                    Tensor::cat(
                        vec![applied.clone(), z.narrow(1, j, self.config.residual)],
                        1,
                    )
                } else {
                    applied.clone()
                };
                (Some(predicted), Some(applied), head_in)
            }
        };
        Output {
            logits: n.policy.forward(head_in.clone()),
            value: n.value.forward(head_in),
            concepts,
            applied,
            state,
        }
    }

    /// Softmax within each discrete group; continuous nodes pass through.
    fn group_softmax(&self, c: Tensor<2>) -> Tensor<2> {
        let rows = c.dims()[0];
        let parts: Vec<Tensor<2>> = self
            .spans
            .iter()
            .map(|s| {
                let part = c.clone().narrow(1, s.offset, s.width);
                if s.group == 0 {
                    part
                } else {
                    softmax(part.reshape([rows, s.width / s.group, s.group]), 2)
                        .reshape([rows, s.width])
                }
            })
            .collect();
        Tensor::cat(parts, 1)
    }

    /// The discrete groups' `(offset, len)` and the continuous nodes' offsets, for the losses.
    pub fn loss_layout(&self) -> (Vec<(usize, usize)>, Vec<usize>) {
        let mut discrete = Vec::new();
        let mut continuous = Vec::new();
        for g in &self.schema.groups {
            match g.kind {
                ConceptKind::Discrete => discrete.push((g.offset, g.len)),
                ConceptKind::Continuous => continuous.push(g.offset),
            }
        }
        (discrete, continuous)
    }
}

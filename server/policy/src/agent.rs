//! A policy playing the defenders of one [`Env`]: it keeps each defender's recurrent state,
//! builds the observation batch (in the frame the model was trained on), applies an intervention
//! (operator overrides and the oracle), and reports everything a viewer needs for the step (action
//! distribution, value, predicted, applied and oracle concepts).
//!
//! The oracle (paper Section 6) reads the model's predicted concepts before it intervenes: in its
//! default, corrective mode it replaces only mispredicted groups ([`ConceptSchema::oracle_mask`]).
//! With a [`Budget`] (beyond the paper: the reproduction study's intervention-budget curves) it may
//! look at no more than k groups per defender and step, chosen without seeing the truth: the k the
//! model is least sure of, or k at random.

use crate::lstm::LstmState;
use crate::model::{ConceptPolicy, Encoded, Intervention};
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Tensor, TensorData};
use intervene_sim::rng::{derive_seed, Rng};
use intervene_sim::{
    Action, Concept, ConceptKind, ConceptSchema, Env, OracleMode, OracleTolerance, Outcome,
};
use std::collections::BTreeMap;

/// How actions are drawn from the policy's distribution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sampling {
    /// Sample from the distribution (the paper's stochastic policy).
    Sample,
    /// Take the most likely action.
    Greedy,
}

/// Node-level overrides for every defender: `mask[d * j + i]` forces node i of defender d to
/// `values[d * j + i]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct NodeOverrides {
    /// 1 where a node is forced, per defender, `[n_defenders * j]`.
    pub mask: Vec<f32>,
    /// The forced values, `[n_defenders * j]`.
    pub values: Vec<f32>,
}

impl NodeOverrides {
    /// No node forced.
    pub fn none(n_defenders: usize, j: usize) -> Self {
        Self {
            mask: vec![0.0; n_defenders * j],
            values: vec![0.0; n_defenders * j],
        }
    }

    /// Whether any node is forced.
    pub fn any(&self) -> bool {
        self.mask.iter().any(|&m| m != 0.0)
    }
}

/// The oracle: which concept groups it may set to the truth, and how (paper Section 6).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Oracle {
    /// The concepts it watches (empty: no oracle).
    pub concepts: Vec<Concept>,
    /// Correct mispredicted groups only (the paper's protocol), or overwrite every group.
    pub mode: OracleMode,
    /// When a continuous concept counts as mispredicted.
    pub tolerance: OracleTolerance,
    /// At most this many groups per defender and step (none: every watched group).
    pub budget: Option<Budget>,
    /// Where given, `[rows * j]`: the only nodes it may touch (a blame correction's defender,
    /// group and steps); none: every node of its concepts.
    pub only: Option<Vec<bool>>,
}

/// An oracle's budget: it looks at no more than `k` of the watched groups of each defender at
/// each step, picked without seeing the truth, and intervenes on those (in its mode: corrective
/// replaces the ones that are wrong).
#[derive(Clone, Debug, PartialEq)]
pub struct Budget {
    /// Groups per defender and step.
    pub k: usize,
    /// How the `k` are picked.
    pub pick: BudgetPick,
    /// A continuous concept's predicted error, as the probability that a group of it is
    /// mispredicted (outside [`OracleTolerance`]). The model has no error head, so this is the
    /// concept's miss rate measured on calibration episodes; concepts missing count as 1.
    pub continuous_miss: BTreeMap<Concept, f64>,
}

/// How a [`Budget`] picks its groups.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BudgetPick {
    /// The groups most likely to be wrong: a discrete group's 1 - max probability (its argmax
    /// is wrong with this probability when the model is calibrated), a continuous group's
    /// [`Budget::continuous_miss`]; ties go to the earlier group.
    Uncertainty,
    /// Uniformly at random, from a hash of the step's predictions (repeatable given the
    /// episode's seed).
    Random,
    /// The suggestion rule: the group's uncertainty (as [`BudgetPick::Uncertainty`] scores it)
    /// times how far forcing it could move the defender's action distribution (the largest
    /// total variation distance, over the group's options, from the plain distribution of the
    /// same state: [`PolicyAgent::group_shifts`]). Only what the model itself knows.
    Suggestion,
}

/// Options a continuous group is tried at, evenly spaced over its bounds (the dashboard's
/// preview uses as many).
pub const CONTINUOUS_OPTIONS: usize = 9;

/// The options [`PolicyAgent::group_shifts`] forces a group to, as `(node, value)` patterns of
/// one row: each choice of a discrete group (one-hot), [`CONTINUOUS_OPTIONS`] values evenly
/// spaced over a continuous group's bounds.
pub fn group_options(g: &intervene_sim::ConceptGroup) -> Vec<Vec<(usize, f32)>> {
    match (g.kind, g.bounds) {
        (ConceptKind::Continuous, Some([lo, hi])) => (0..CONTINUOUS_OPTIONS)
            .map(|i| {
                let x = lo + (hi - lo) * i as f32 / (CONTINUOUS_OPTIONS - 1) as f32;
                vec![(g.offset, x)]
            })
            .collect(),
        _ => (0..g.len)
            .map(|k| {
                (0..g.len)
                    .map(|i| (g.offset + i, (i == k) as u8 as f32))
                    .collect()
            })
            .collect(),
    }
}

impl Budget {
    /// The watched groups (indices into `schema.groups`) it picks for one defender's row.
    /// `shifts`, where given, is the row's [`PolicyAgent::group_shifts`], one per group.
    fn pick(
        &self,
        schema: &ConceptSchema,
        watched: &[usize],
        predicted: &[f32],
        shifts: Option<&[f64]>,
    ) -> Vec<usize> {
        let uncertainty = |g: &intervene_sim::ConceptGroup| {
            crate::suggest::group_uncertainty(g, predicted, &self.continuous_miss)
        };
        let mut scored: Vec<(f64, usize)> = watched
            .iter()
            .map(|&gi| {
                let g = &schema.groups[gi];
                let score = match self.pick {
                    BudgetPick::Uncertainty => uncertainty(g),
                    BudgetPick::Suggestion => uncertainty(g) * shifts.map_or(1.0, |s| s[gi]),
                    BudgetPick::Random => {
                        let bits = predicted
                            .iter()
                            .fold(gi as u64, |h, x| derive_seed(h, x.to_bits() as u64));
                        (bits >> 11) as f64 / (1u64 << 53) as f64
                    }
                };
                (score, gi)
            })
            .collect();
        // Highest score first; a stable sort keeps the earlier group on ties.
        scored.sort_by(|a, b| b.0.total_cmp(&a.0));
        scored.into_iter().take(self.k).map(|(_, gi)| gi).collect()
    }
}

impl Oracle {
    /// An oracle on `concepts` in `mode`.
    pub fn new(concepts: &[Concept], mode: OracleMode) -> Self {
        Self {
            concepts: concepts.to_vec(),
            mode,
            tolerance: OracleTolerance::default(),
            budget: None,
            only: None,
        }
    }

    /// The same oracle with a budget.
    pub fn with_budget(mut self, budget: Budget) -> Self {
        self.budget = Some(budget);
        self
    }

    /// Whether it would ever touch a concept of `schema`.
    pub fn acts_on(&self, schema: &ConceptSchema) -> bool {
        self.concepts.iter().any(|c| schema.concepts.contains(c))
    }

    /// Lays the oracle's corrections for `nd` rows under `overrides` (operator overrides win on
    /// the nodes they force): `predicted`, `oracle` and `valid` are `[nd * j]` in `schema`'s
    /// layout. Where `valid` is 0 (a tagged agent's constant, which the model is not trained to
    /// predict) there is no true value to restore, and the oracle leaves the node alone. With a
    /// budget, it considers only the groups the budget picks among the watched ones that are not
    /// operator-forced and carry a true value.
    pub fn apply(
        &self,
        schema: &ConceptSchema,
        predicted: &[f32],
        oracle: &[f32],
        valid: &[f32],
        overrides: &mut NodeOverrides,
    ) {
        self.apply_with_shifts(schema, predicted, oracle, valid, None, overrides)
    }

    /// [`Oracle::apply`], with each row's [`PolicyAgent::group_shifts`] (`[rows * groups]`) for a
    /// budget that picks by [`BudgetPick::Suggestion`].
    pub fn apply_with_shifts(
        &self,
        schema: &ConceptSchema,
        predicted: &[f32],
        oracle: &[f32],
        valid: &[f32],
        shifts: Option<&[f64]>,
        overrides: &mut NodeOverrides,
    ) {
        let j = schema.len();
        let groups = schema.groups.len();
        let mut row = vec![0.0f32; j];
        for d in 0..predicted.len() / j.max(1) {
            let span = d * j..(d + 1) * j;
            schema.oracle_mask(
                self.mode,
                &self.concepts,
                self.tolerance,
                &predicted[span.clone()],
                &oracle[span.clone()],
                &mut row,
            );
            if let Some(budget) = &self.budget {
                let at = |i: usize| d * j + i;
                let watched: Vec<usize> = (0..schema.groups.len())
                    .filter(|&gi| {
                        let g = &schema.groups[gi];
                        self.concepts.contains(&g.concept)
                            && valid[at(g.offset)] != 0.0
                            && overrides.mask[at(g.offset)] == 0.0
                            && self.only.as_ref().is_none_or(|o| o[at(g.offset)])
                    })
                    .collect();
                let row_shifts = shifts.map(|s| &s[d * groups..(d + 1) * groups]);
                let picked = budget.pick(schema, &watched, &predicted[span.clone()], row_shifts);
                for (gi, g) in schema.groups.iter().enumerate() {
                    if !picked.contains(&gi) {
                        row[g.offset..g.offset + g.len].fill(0.0);
                    }
                }
            }
            for (i, &m) in span.zip(&row) {
                if m != 0.0
                    && valid[i] != 0.0
                    && overrides.mask[i] == 0.0
                    && self.only.as_ref().is_none_or(|o| o[i])
                {
                    overrides.mask[i] = 1.0;
                    overrides.values[i] = oracle[i];
                }
            }
        }
    }
}

/// What the policy did for one step, per defender (row-major, defender by defender).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct AgentStep {
    /// The actions taken.
    pub actions: Vec<Action>,
    /// Action probabilities, `[n_defenders * 6]`.
    pub probs: Vec<f32>,
    /// Value estimates (in the trainer's normalised units), `[n_defenders]`.
    pub values: Vec<f32>,
    /// Predicted concepts, `[n_defenders * j]`.
    pub predicted: Vec<f32>,
    /// Concepts as applied to the heads (after overrides), `[n_defenders * j]`.
    pub applied: Vec<f32>,
    /// The oracle's concepts in the model's layout, `[n_defenders * j]`.
    pub oracle: Vec<f32>,
    /// 1 where the oracle's concept carries information, 0 where it is a tagged agent's constant
    /// (left out of concept errors), `[n_defenders * j]`.
    pub valid: Vec<f32>,
    /// 1 where a node was forced this step, by an operator override or the oracle: the mask the
    /// policy's intervention applied, `[n_defenders * j]`.
    pub forced: Vec<f32>,
    /// Where anything was forced: the action probabilities the same state gives without any
    /// intervention (one more pass through the heads), `[n_defenders * 6]`; empty otherwise.
    pub probs_plain: Vec<f32>,
}

/// A [`PolicyAgent`]'s recurrent state on the host: all that resuming it exactly at a step needs
/// (rewind and blame keep one per recorded step).
#[derive(Clone, Debug, PartialEq)]
pub struct AgentSnapshot {
    rows: usize,
    hidden: Vec<f32>,
    cell: Vec<f32>,
    episode_start: bool,
}

impl AgentSnapshot {
    /// Defender rows it holds.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Bytes it holds (its own size and its buffers).
    pub fn bytes(&self) -> usize {
        std::mem::size_of::<Self>() + (self.hidden.capacity() + self.cell.capacity()) * 4
    }
}

/// A policy playing one env's defenders.
#[derive(Clone, Debug)]
pub struct PolicyAgent {
    policy: ConceptPolicy,
    device: Device,
    n_defenders: usize,
    state: LstmState,
    episode_start: bool,
    /// The last step's halfway point and the nodes forced in it, for what-if previews.
    last: Option<(Encoded, NodeOverrides)>,
}

impl PolicyAgent {
    /// The policy (put in inference mode) for `n_defenders` defenders.
    pub fn new(policy: &ConceptPolicy, n_defenders: usize, device: &Device) -> Self {
        let policy = policy.valid();
        let state = policy.initial_state(n_defenders, device);
        Self {
            policy,
            device: device.clone(),
            n_defenders,
            state,
            episode_start: true,
            last: None,
        }
    }

    /// What-if: the action probabilities defender row `row` would have had at the last step with
    /// each of `options` forced on top of what was forced then (`(node, value)` pairs of the
    /// row), from the same state: the heads run once for all options, nothing is re-encoded and
    /// the agent's state does not change. `None` before the first step.
    pub fn preview(&self, row: usize, options: &[Vec<(usize, f32)>]) -> Option<Vec<Vec<f32>>> {
        let (encoded, forced) = self.last.as_ref()?;
        let j = self.policy.schema().len();
        let k = options.len();
        if k == 0 || row >= self.n_defenders {
            return Some(Vec::new());
        }
        let mut mask = Vec::with_capacity(k * j);
        let mut values = Vec::with_capacity(k * j);
        for option in options {
            let (mut m, mut v) = if forced.mask.is_empty() {
                (vec![0.0; j], vec![0.0; j])
            } else {
                (
                    forced.mask[row * j..(row + 1) * j].to_vec(),
                    forced.values[row * j..(row + 1) * j].to_vec(),
                )
            };
            for &(i, x) in option {
                m[i] = 1.0;
                v[i] = x;
            }
            mask.extend(m);
            values.extend(v);
        }
        let intervention = (j > 0).then(|| Intervention {
            mask: Tensor::from_data(TensorData::new(mask, [k, j]), &self.device),
            values: Tensor::from_data(TensorData::new(values, [k, j]), &self.device),
        });
        let out = self
            .policy
            .heads(encoded.repeat_row(row, k), intervention.as_ref());
        let probs: Vec<f32> = probabilities(out.logits);
        Some(
            probs
                .chunks_exact(Action::COUNT)
                .map(<[f32]>::to_vec)
                .collect(),
        )
    }

    /// The last step again without any intervention: the heads run once more on that step's
    /// halfway point (nothing is re-encoded, the recurrent state does not change), and the
    /// actions are drawn from `rng`. `step` is what [`PolicyAgent::act_with_oracle`] returned for
    /// it (its predictions, the oracle's values and validity are kept). A fork's plain twin
    /// starts from this, with `rng` in the state the intervened step drew from, so both twins
    /// use the same draws. Returns `step` unchanged before the first step.
    pub fn without_intervention(
        &mut self,
        step: &AgentStep,
        sampling: Sampling,
        rng: &mut Rng,
    ) -> AgentStep {
        self.redo_last(step, None, None, sampling, rng)
    }

    /// The last step again under other operator overrides and oracle: the heads run once more on
    /// that step's halfway point (nothing is re-encoded, the recurrent state does not change), the
    /// oracle sees the step's own predictions, and the actions are drawn from `rng`. With `rng` in
    /// the state the step drew from, this is what [`PolicyAgent::act_with_oracle`] would have
    /// returned under them, so a change made while paused applies to the step on screen. `step`
    /// is what the agent returned for it; returned unchanged before the first step.
    pub fn redo_last(
        &mut self,
        step: &AgentStep,
        overrides: Option<&NodeOverrides>,
        oracle: Option<&Oracle>,
        sampling: Sampling,
        rng: &mut Rng,
    ) -> AgentStep {
        let Some((encoded, _)) = self.last.clone() else {
            return step.clone();
        };
        let rows = self.n_defenders;
        let j = self.policy.schema().len();
        let combined = self.combine(
            &encoded,
            overrides,
            oracle,
            &step.predicted,
            &step.oracle,
            &step.valid,
        );
        let intervention = self.intervention(combined.as_ref());
        let probs_plain: Vec<f32> = match &intervention {
            Some(_) => probabilities(self.policy.heads(encoded.clone(), None).logits),
            None => Vec::new(),
        };
        let out = self.policy.heads(encoded.clone(), intervention.as_ref());
        let probs: Vec<f32> = probabilities(out.logits);
        let values: Vec<f32> = out.value.into_data().try_to_vec().expect("f32 values");
        let applied: Vec<f32> = out.applied.map_or_else(Vec::new, |t| {
            t.into_data().try_to_vec::<f32>().expect("f32 concepts")
        });
        let forced = combined
            .as_ref()
            .map_or_else(|| vec![0.0; rows * j], |c| c.mask.clone());
        self.last = Some((
            encoded,
            combined.unwrap_or_else(|| NodeOverrides::none(rows, j)),
        ));
        let actions = probs
            .chunks_exact(Action::COUNT)
            .map(|p| Action::from_index(choose(p, sampling, rng)))
            .collect();
        AgentStep {
            actions,
            probs,
            values,
            predicted: step.predicted.clone(),
            applied,
            oracle: step.oracle.clone(),
            valid: step.valid.clone(),
            forced,
            probs_plain,
        }
    }

    /// The nodes forced on all rows: the operator's overrides, with the oracle's corrections of
    /// `predicted` (against `truth`, where `valid`) laid under them; `predicted` is empty where
    /// the oracle does not act (a model without concepts, or no oracle).
    fn combine(
        &self,
        encoded: &Encoded,
        overrides: Option<&NodeOverrides>,
        oracle: Option<&Oracle>,
        predicted: &[f32],
        truth: &[f32],
        valid: &[f32],
    ) -> Option<NodeOverrides> {
        let schema = self.policy.schema();
        let (rows, j) = (self.n_defenders, schema.len());
        match oracle.filter(|o| j > 0 && o.acts_on(schema) && !predicted.is_empty()) {
            Some(o) => {
                let mut combined = overrides
                    .cloned()
                    .unwrap_or_else(|| NodeOverrides::none(rows, j));
                let suggests = o
                    .budget
                    .as_ref()
                    .is_some_and(|b| b.pick == BudgetPick::Suggestion);
                let shifts = suggests.then(|| self.group_shifts(encoded));
                o.apply_with_shifts(
                    schema,
                    predicted,
                    truth,
                    valid,
                    shifts.as_deref(),
                    &mut combined,
                );
                Some(combined)
            }
            None => overrides.cloned(),
        }
    }

    /// [`PolicyAgent::group_shifts`] at the last step (the suggestion rule's movement term, which
    /// the dashboard shows); `None` before the first step.
    pub fn last_group_shifts(&self) -> Option<Vec<f64>> {
        self.last
            .as_ref()
            .map(|(encoded, _)| self.group_shifts(encoded))
    }

    /// Per row and concept group (`[rows * groups]`), how far forcing the group could move the
    /// row's action distribution at the step `encoded` is the halfway point of: the largest total
    /// variation distance from the plain distribution over the group's options (each choice of a
    /// discrete group, [`CONTINUOUS_OPTIONS`] values over a continuous one's bounds). The heads
    /// run once for the plain rows and once per row for all its options; nothing is re-encoded.
    pub fn group_shifts(&self, encoded: &Encoded) -> Vec<f64> {
        let schema = self.policy.schema();
        let (rows, j, groups) = (self.n_defenders, schema.len(), schema.groups.len());
        let mut out = vec![0.0f64; rows * groups];
        if j == 0 || groups == 0 {
            return out;
        }
        let plain = probabilities(self.policy.heads(encoded.clone(), None).logits);
        // Every option of every group, as node patterns of one row.
        let mut owner = Vec::new();
        let mut mask = Vec::new();
        let mut values = Vec::new();
        for (gi, g) in schema.groups.iter().enumerate() {
            for o in group_options(g) {
                let (mut m, mut v) = (vec![0.0f32; j], vec![0.0f32; j]);
                for (i, x) in o {
                    m[i] = 1.0;
                    v[i] = x;
                }
                mask.extend(m);
                values.extend(v);
                owner.push(gi);
            }
        }
        let k = owner.len();
        let intervention = Intervention {
            mask: Tensor::from_data(TensorData::new(mask, [k, j]), &self.device),
            values: Tensor::from_data(TensorData::new(values, [k, j]), &self.device),
        };
        let a = Action::COUNT;
        for r in 0..rows {
            let out_r = self
                .policy
                .heads(encoded.repeat_row(r, k), Some(&intervention));
            let p = probabilities(out_r.logits);
            let base = &plain[r * a..(r + 1) * a];
            for (o, &gi) in owner.iter().enumerate() {
                let tv = 0.5
                    * p[o * a..(o + 1) * a]
                        .iter()
                        .zip(base)
                        .map(|(x, y)| (x - y).abs() as f64)
                        .sum::<f64>();
                let cell = &mut out[r * groups + gi];
                *cell = cell.max(tv);
            }
        }
        out
    }

    /// The intervention tensors of `combined`, where it forces anything.
    fn intervention(&self, combined: Option<&NodeOverrides>) -> Option<Intervention> {
        let (rows, j) = (self.n_defenders, self.policy.schema().len());
        combined.filter(|o| o.any() && j > 0).map(|o| Intervention {
            mask: Tensor::from_data(TensorData::new(o.mask.clone(), [rows, j]), &self.device),
            values: Tensor::from_data(TensorData::new(o.values.clone(), [rows, j]), &self.device),
        })
    }

    /// The policy.
    pub fn policy(&self) -> &ConceptPolicy {
        &self.policy
    }

    /// Forgets the recurrent state: the next step is the first of an episode.
    pub fn reset(&mut self) {
        self.episode_start = true;
    }

    /// Its recurrent state, copied to the host.
    pub fn snapshot(&self) -> AgentSnapshot {
        let read =
            |t: &Tensor<2>| -> Vec<f32> { t.clone().into_data().try_to_vec().expect("f32 state") };
        AgentSnapshot {
            rows: self.n_defenders,
            hidden: read(&self.state.hidden),
            cell: read(&self.state.cell),
            episode_start: self.episode_start,
        }
    }

    /// Puts back a state [`PolicyAgent::snapshot`] took (of an agent with as many rows); the
    /// next step continues from it. What-if previews of the step before are forgotten.
    pub fn restore(&mut self, snap: &AgentSnapshot) {
        assert_eq!(snap.rows, self.n_defenders, "a snapshot of another agent");
        let hidden = snap.hidden.len() / snap.rows.max(1);
        let put = |v: &[f32]| {
            Tensor::<2>::from_data(
                TensorData::new(v.to_vec(), [snap.rows, hidden]),
                &self.device,
            )
        };
        self.state = LstmState {
            hidden: put(&snap.hidden),
            cell: put(&snap.cell),
        };
        self.episode_start = snap.episode_start;
        self.last = None;
    }

    /// Puts a one-env snapshot into lane `e` (rows `e * nd ..`) for each `(e, snapshot)`, the
    /// other lanes unchanged: how a batch of branches starts each at its own step.
    pub fn restore_lanes(&mut self, lanes: &[(usize, &AgentSnapshot)]) {
        if lanes.is_empty() {
            return;
        }
        let nd = lanes[0].1.rows;
        let rows = self.n_defenders;
        let mut hidden: Vec<f32> = self
            .state
            .hidden
            .clone()
            .into_data()
            .try_to_vec()
            .expect("f32");
        let mut cell: Vec<f32> = self
            .state
            .cell
            .clone()
            .into_data()
            .try_to_vec()
            .expect("f32");
        let width = hidden.len() / rows.max(1);
        for &(e, snap) in lanes {
            assert_eq!(snap.rows, nd, "snapshots of one team size");
            assert!((e + 1) * nd <= rows, "lane {e} out of {rows} rows");
            let span = e * nd * width..(e + 1) * nd * width;
            hidden[span.clone()].copy_from_slice(&snap.hidden);
            cell[span].copy_from_slice(&snap.cell);
        }
        let put =
            |v: Vec<f32>| Tensor::<2>::from_data(TensorData::new(v, [rows, width]), &self.device);
        self.state = LstmState {
            hidden: put(hidden),
            cell: put(cell),
        };
        self.last = None;
    }

    /// Chooses the defenders' actions for the current state of `env`, under operator overrides.
    pub fn act(
        &mut self,
        env: &Env,
        overrides: Option<&NodeOverrides>,
        sampling: Sampling,
        rng: &mut Rng,
    ) -> AgentStep {
        self.act_with_oracle(env, overrides, None, sampling, rng)
    }

    /// Chooses the defenders' actions for the current state of `env`, under operator overrides
    /// and the oracle (the oracle sees the predictions first; operator overrides win on the nodes
    /// both touch).
    pub fn act_with_oracle(
        &mut self,
        env: &Env,
        overrides: Option<&NodeOverrides>,
        oracle: Option<&Oracle>,
        sampling: Sampling,
        rng: &mut Rng,
    ) -> AgentStep {
        let start = self.episode_start;
        self.episode_start = false;
        self.act_lanes(
            &[env],
            &[start],
            overrides,
            oracle,
            sampling,
            std::slice::from_mut(rng),
        )
        .pop()
        .expect("one lane")
    }

    /// One step for several envs at once, one forward pass for all their defenders: lane `e` is
    /// `envs[e]`, its defenders rows `e * nd ..`, its actions drawn from `rngs[e]`, and
    /// `starts[e]` says its episode begins (its recurrent state is reset). The agent must have
    /// been made for `envs.len() * nd` defenders; `overrides`, when given, covers all those rows.
    /// Lanes do not affect each other (the model runs in inference mode).
    pub fn act_lanes(
        &mut self,
        envs: &[&Env],
        starts: &[bool],
        overrides: Option<&NodeOverrides>,
        oracle: Option<&Oracle>,
        sampling: Sampling,
        rngs: &mut [Rng],
    ) -> Vec<AgentStep> {
        let rows = self.n_defenders;
        let lanes = envs.len();
        assert!(
            lanes > 0 && rows % lanes == 0,
            "{rows} rows for {lanes} envs"
        );
        let nd = rows / lanes;
        let obs_len = envs[0].observation_len();
        let schema = self.policy.schema();
        let j = schema.len();
        let mut obs = vec![0.0f32; rows * obs_len];
        let mut full = vec![0.0f32; envs[0].concept_len()];
        let mut truth = vec![0.0f32; rows * j];
        let mut valid = vec![0.0f32; rows * j];
        let mut full_valid = vec![0.0f32; envs[0].concept_len()];
        let mut start_rows = vec![0.0f32; rows];
        for (e, env) in envs.iter().enumerate() {
            for d in 0..nd {
                let r = e * nd + d;
                env.write_concept_mask(d, &mut full_valid);
                schema.select(&full_valid, &mut valid[r * j..(r + 1) * j]);
                env.write_observation_in(
                    self.policy.config.observation_frame,
                    d,
                    &mut obs[r * obs_len..(r + 1) * obs_len],
                );
                env.write_concepts(d, &mut full);
                schema.select(&full, &mut truth[r * j..(r + 1) * j]);
                start_rows[r] = starts[e] as u8 as f32;
            }
        }
        let obs = Tensor::<3>::from_data(TensorData::new(obs, [rows, 1, obs_len]), &self.device);
        let starts = Tensor::<2>::from_data(TensorData::new(start_rows, [rows, 1]), &self.device);
        let encoded = self.policy.encode(obs, starts, self.state.clone());
        let predicted = match (
            oracle.filter(|o| j > 0 && o.acts_on(schema)),
            &encoded.predicted,
        ) {
            (Some(_), Some(pred)) => pred.clone().into_data().try_to_vec().expect("f32 concepts"),
            _ => Vec::new(),
        };
        let combined = self.combine(&encoded, overrides, oracle, &predicted, &truth, &valid);
        let intervention = self.intervention(combined.as_ref());
        let probs_plain: Vec<f32> = match &intervention {
            Some(_) => probabilities(self.policy.heads(encoded.clone(), None).logits),
            None => Vec::new(),
        };
        self.last = Some((
            encoded.clone(),
            combined
                .clone()
                .unwrap_or_else(|| NodeOverrides::none(rows, j)),
        ));
        let out = self.policy.heads(encoded, intervention.as_ref());
        self.state = out.state;
        let probs: Vec<f32> = probabilities(out.logits);
        let values: Vec<f32> = out.value.into_data().try_to_vec().expect("f32 values");
        let read = |t: Option<Tensor<2>>| {
            t.map_or_else(Vec::new, |t| {
                t.into_data().try_to_vec::<f32>().expect("f32 concepts")
            })
        };
        let (predicted, applied) = (read(out.concepts), read(out.applied));
        let forced = combined.map_or_else(|| vec![0.0; rows * j], |c| c.mask);
        let k = Action::COUNT;
        // One lane's slice of a per-row vector of width `w`.
        let lane = |v: &[f32], e: usize, w: usize| -> Vec<f32> {
            if v.is_empty() {
                Vec::new()
            } else {
                v[e * nd * w..(e + 1) * nd * w].to_vec()
            }
        };
        (0..lanes)
            .map(|e| {
                let probs = lane(&probs, e, k);
                let actions = probs
                    .chunks_exact(k)
                    .map(|p| Action::from_index(choose(p, sampling, &mut rngs[e])))
                    .collect();
                AgentStep {
                    actions,
                    probs,
                    values: lane(&values, e, 1),
                    predicted: lane(&predicted, e, j),
                    applied: lane(&applied, e, j),
                    oracle: lane(&truth, e, j),
                    valid: lane(&valid, e, j),
                    forced: lane(&forced, e, j),
                    probs_plain: lane(&probs_plain, e, k),
                }
            })
            .collect()
    }
}

/// Plays many episodes on `lanes` envs at once with one agent, a forward pass for all of them per
/// step (evaluation's fast path): episode `k` starts from `env.reset(seeds[k])` and draws its
/// actions from the same stream as [`PolicyAgent::play_episode_with_oracle`] would, so it plays
/// the same game whatever the number of lanes (up to the rounding of the batched products).
/// `overrides`, for one env's defenders, applies to every lane at every step; `on_step(k, env,
/// step)` sees each step of episode `k`. Returns the outcomes in seed order.
#[allow(clippy::too_many_arguments)]
pub fn play_episodes(
    policy: &ConceptPolicy,
    env: &Env,
    lanes: usize,
    seeds: &[u64],
    sampling: Sampling,
    oracle: Option<&Oracle>,
    overrides: Option<&NodeOverrides>,
    device: &Device,
    mut on_step: impl FnMut(usize, &Env, &AgentStep),
) -> Vec<Outcome> {
    let lanes = lanes.clamp(1, seeds.len().max(1));
    let nd = env.teams().defenders;
    let mut agent = PolicyAgent::new(policy, lanes * nd, device);
    let mut outcomes: Vec<Option<Outcome>> = vec![None; seeds.len()];
    // Each lane: its env, the episode it plays, its action stream, whether it just started.
    let mut envs: Vec<Env> = (0..lanes).map(|_| env.clone()).collect();
    let mut episode: Vec<Option<usize>> = vec![None; lanes];
    let mut rngs: Vec<Rng> = (0..lanes).map(|_| Rng::new(0)).collect();
    let mut starts = vec![true; lanes];
    let mut next = 0usize;
    let start = |e: usize, k: usize, envs: &mut Vec<Env>, rngs: &mut Vec<Rng>| {
        envs[e].reset(seeds[k]);
        rngs[e] = Rng::new(derive_seed(seeds[k], 7));
    };
    for e in 0..lanes {
        if next < seeds.len() {
            start(e, next, &mut envs, &mut rngs);
            episode[e] = Some(next);
            next += 1;
        }
    }
    let rows_overrides = overrides.map(|o| {
        let mut all = NodeOverrides::none(0, 0);
        for _ in 0..lanes {
            all.mask.extend_from_slice(&o.mask);
            all.values.extend_from_slice(&o.values);
        }
        all
    });
    while episode.iter().any(Option::is_some) {
        // Lanes without an episode left keep stepping a finished env's last state; their steps
        // are ignored (a fixed batch keeps one shape for the whole evaluation).
        let refs: Vec<&Env> = envs.iter().collect();
        let steps = agent.act_lanes(
            &refs,
            &starts,
            rows_overrides.as_ref(),
            oracle,
            sampling,
            &mut rngs,
        );
        starts.fill(false);
        for (e, step) in steps.iter().enumerate() {
            let Some(k) = episode[e] else { continue };
            on_step(k, &envs[e], step);
            if let Some(outcome) = envs[e].step(&step.actions) {
                outcomes[k] = Some(outcome);
                episode[e] = None;
                if next < seeds.len() {
                    start(e, next, &mut envs, &mut rngs);
                    episode[e] = Some(next);
                    starts[e] = true;
                    next += 1;
                }
            }
        }
    }
    outcomes
        .into_iter()
        .map(|o| o.expect("every episode ends"))
        .collect()
}

impl PolicyAgent {
    /// Plays one whole episode from `env.reset(seed)`. Each step the policy acts under the
    /// overrides `overrides(env)` returns, drawing actions from a stream derived from `seed` (the
    /// same for every caller, so that an intervened and a plain arm differ only by the
    /// intervention); `on_step` sees the state the policy acted on and what it did.
    pub fn play_episode(
        &mut self,
        env: &mut Env,
        seed: u64,
        sampling: Sampling,
        overrides: impl FnMut(&Env) -> Option<NodeOverrides>,
        on_step: impl FnMut(&Env, &AgentStep),
    ) -> Outcome {
        self.play_episode_with_oracle(env, seed, sampling, None, overrides, on_step)
    }

    /// [`PolicyAgent::play_episode`] with the oracle watching too.
    pub fn play_episode_with_oracle(
        &mut self,
        env: &mut Env,
        seed: u64,
        sampling: Sampling,
        oracle: Option<&Oracle>,
        mut overrides: impl FnMut(&Env) -> Option<NodeOverrides>,
        mut on_step: impl FnMut(&Env, &AgentStep),
    ) -> Outcome {
        env.reset(seed);
        self.reset();
        let mut rng = Rng::new(intervene_sim::rng::derive_seed(seed, 7));
        loop {
            let o = overrides(env);
            let step = self.act_with_oracle(env, o.as_ref(), oracle, sampling, &mut rng);
            on_step(env, &step);
            if let Some(outcome) = env.step(&step.actions) {
                return outcome;
            }
        }
    }
}

/// Action probabilities from a forward pass's logits, `[rows * 6]`.
fn probabilities(logits: Tensor<2>) -> Vec<f32> {
    softmax(logits, 1)
        .into_data()
        .try_to_vec()
        .expect("f32 probabilities")
}

/// Draws an index from probabilities `p` (or takes the largest).
pub fn choose(p: &[f32], sampling: Sampling, rng: &mut Rng) -> usize {
    match sampling {
        Sampling::Greedy => crate::loss::argmax(p),
        Sampling::Sample => {
            let u = rng.unit() * p.iter().sum::<f32>();
            let mut acc = 0.0;
            for (i, &x) in p.iter().enumerate() {
                acc += x;
                if u < acc {
                    return i;
                }
            }
            p.len() - 1
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_oracle_fills_in_under_operator_overrides() {
        // Two defenders, 1 opponent, Strategy only (3 nodes).
        let schema = ConceptSchema::new(1, &[Concept::Strategy]);
        let truth = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        // Defender 1 predicts right (wrong), defender 2 predicts right (correct).
        let pred = [0.2, 0.7, 0.1, 0.2, 0.7, 0.1];
        let oracle = Oracle::new(&[Concept::Strategy], OracleMode::Corrective);
        let valid = [1.0; 6];
        let mut o = NodeOverrides::none(2, 3);
        oracle.apply(&schema, &pred, &truth, &valid, &mut o);
        assert_eq!(o.mask, [1.0, 1.0, 1.0, 0.0, 0.0, 0.0]);
        assert_eq!(o.values, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        // An operator's override wins where both touch.
        let mut o = NodeOverrides::none(2, 3);
        o.mask[..3].fill(1.0);
        o.values[..3].copy_from_slice(&[0.0, 0.0, 1.0]);
        oracle.apply(&schema, &pred, &truth, &valid, &mut o);
        assert_eq!(o.values[..3], [0.0, 0.0, 1.0]);
        // Overwrite mode forces the correct defender too.
        let mut o = NodeOverrides::none(2, 3);
        let overwrite = Oracle::new(&[Concept::Strategy], OracleMode::Overwrite);
        overwrite.apply(&schema, &pred, &truth, &valid, &mut o);
        assert_eq!(o.mask, [1.0; 6]);
        assert_eq!(o.values[3..], [0.0, 1.0, 0.0]);
        // A tagged defender's constants (valid 0) are left alone, even in overwrite mode.
        let mut o = NodeOverrides::none(2, 3);
        overwrite.apply(
            &schema,
            &pred,
            &truth,
            &[1.0, 1.0, 1.0, 0.0, 0.0, 0.0],
            &mut o,
        );
        assert_eq!(o.mask, [1.0, 1.0, 1.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn a_budget_looks_at_the_least_certain_groups_only() {
        // 1 defender, 2 opponents, Range (2 groups of 2) and Position (2 continuous groups).
        let schema = ConceptSchema::new(2, &[Concept::Range, Concept::Position]);
        // Range 1: sure and wrong; Range 2: unsure and wrong; Positions both off by 0.5.
        let pred = [0.95, 0.05, 0.45, 0.55, 0.0, 0.0];
        let truth = [0.0, 1.0, 1.0, 0.0, 0.5, 0.5];
        let valid = [1.0; 6];
        let all = [Concept::Range, Concept::Position];
        let budget = |k, pick, miss: f64| Budget {
            k,
            pick,
            continuous_miss: [(Concept::Position, miss)].into_iter().collect(),
        };
        let forced = |oracle: &Oracle| {
            let mut o = NodeOverrides::none(1, 6);
            oracle.apply(&schema, &pred, &truth, &valid, &mut o);
            o.mask
        };
        let oracle = |b| Oracle::new(&all, OracleMode::Corrective).with_budget(b);
        // Uncertainty: Range 2 (1 - 0.55 = 0.45) beats Range 1 (0.05); Position's measured miss
        // rate 0.3 ranks between them.
        let b1 = budget(1, BudgetPick::Uncertainty, 0.3);
        assert_eq!(forced(&oracle(b1)), [0.0, 0.0, 1.0, 1.0, 0.0, 0.0]);
        let b2 = budget(2, BudgetPick::Uncertainty, 0.3);
        assert_eq!(forced(&oracle(b2)), [0.0, 0.0, 1.0, 1.0, 1.0, 0.0]);
        let b3 = budget(3, BudgetPick::Uncertainty, 0.9);
        assert_eq!(forced(&oracle(b3)), [0.0, 0.0, 1.0, 1.0, 1.0, 1.0]);
        // Budget 0 does nothing; a budget as large as the groups is the unbudgeted oracle.
        assert!(forced(&oracle(budget(0, BudgetPick::Random, 0.3)))
            .iter()
            .all(|&m| m == 0.0));
        let unbudgeted = forced(&Oracle::new(&all, OracleMode::Corrective));
        assert_eq!(
            forced(&oracle(budget(4, BudgetPick::Random, 0.3))),
            unbudgeted
        );
        // The suggestion rule weighs each group's uncertainty by how far forcing it moves the
        // actions: Range 1 (0.05) that would move them by 0.9 beats Range 2 (0.45 x 0.05) and
        // the Positions (0.3 x 0.1); without shifts it is the uncertainty alone.
        let shifts = [0.9, 0.05, 0.1, 0.1];
        let mut o = NodeOverrides::none(1, 6);
        oracle(budget(1, BudgetPick::Suggestion, 0.3)).apply_with_shifts(
            &schema,
            &pred,
            &truth,
            &valid,
            Some(&shifts),
            &mut o,
        );
        assert_eq!(o.mask, [1.0, 1.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(
            forced(&oracle(budget(1, BudgetPick::Suggestion, 0.3))),
            forced(&oracle(budget(1, BudgetPick::Uncertainty, 0.3)))
        );
        // Random picks exactly k groups' worth, repeatably.
        let r = forced(&oracle(budget(2, BudgetPick::Random, 0.3)));
        assert_eq!(r, forced(&oracle(budget(2, BudgetPick::Random, 0.3))));
        let picked_groups = [r[0], r[2], r[4], r[5]]
            .iter()
            .filter(|&&m| m != 0.0)
            .count();
        assert_eq!(picked_groups, 2, "{r:?}");
    }
}
